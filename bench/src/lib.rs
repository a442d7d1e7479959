//! kairos-bench: `kairos bench`, the measured transport floor of the loop and the same loop
//! over Unix domain sockets, beside the real kairos loop in its modes, all measured in one run
//! on the machine printed with them.
//!
//! - [`floor`]: two raw iceoryx2 hops between three processes with the loop's payloads, no
//!   kairos logic, event-driven (WaitSet) and busy-polled.
//! - [`uds`]: the same three-process loop over Unix stream sockets, serializing and copying.
//! - [`procs`]: one measured loop as three re-executed processes, each run under its own
//!   `RunScope`, with a hard timeout, every child reaped and every file removed.
//! - [`measure`]: what the parent and the roles share: the loop's spec, the roles' reports,
//!   the actuator's meter and the stop flag.
//! - `role`: the hidden `--role` entry of one role process.
//! - [`codec`]: the socket loop's serializer.
//! - [`modes`]: the real three-process loop (`kairos demo`) per loop mode.
//!
//! The loop modes (`modes` in the JSON), each a real `kairos demo` ([`modes`]), are reported
//! through [`bench_json`], [`table_header`] and [`percentiles_row`] in the floors' format.

pub mod codec;
pub mod floor;
pub mod measure;
pub mod modes;
pub mod procs;
mod role;
pub mod timer;
pub mod uds;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, ValueEnum};
use kairos_link::stats::Percentiles;
use serde_json::{json, Map, Value};

pub use measure::{LoopSpec, RoleReport};
pub use procs::{LoopResult, Spawn};

const DEFAULTS: &str = "\
Each transport (floor event, floor spin, uds) runs twice, as three processes each time:
  at the loop's interval:  --samples 1000 --interval-ms 50      (50 s, the count of a 50 s periodic loop)
  dense, to quote p99.9:   --dense-samples 100000 --dense-interval-ms 1   (100 s; p99.9 needs >= 10^5)
  about 7.5 min in all, then the loop modes (periodic, paper, predictive, prewake,
  prewake-paper, prewake-pin at 50 ms; prewake-1ms, prewake-1ms-b10 at 1 ms: 50 s each). --quick: 100 samples at 20 ms and 5000 at 1 ms,
  modes 3 s each, well under a minute.
  --dense-samples 0 skips the dense runs; explicit flags override --quick.
Latency: the sensor's CLOCK_MONOTONIC timestamp written into the sample just before it is
sent (iceoryx2 chunks are loaned ahead; uds stamps before it serializes) -> the actuator's
just after it receives the forwarded command (two hops), in µs; the --warmup samples sent
first are not counted. p99.9 is n/a below 10^5 samples. `floor.<kind>.latency_us` in the JSON is the run
at the loop's interval, `floor.<kind>.dense.latency_us` the dense run.";

/// `kairos bench`: the transport floors (iceoryx2 event-driven and busy-polled) and the same
/// loop over Unix sockets, with the machine they ran on.
#[derive(Debug, Clone, Args)]
#[command(after_long_help = DEFAULTS)]
pub struct BenchArgs {
    /// A short run (under a minute): 100 samples at 20 ms and 5000 at 1 ms per transport.
    #[arg(long)]
    pub quick: bool,
    /// 2: the network's floor between two hosts on this machine (a plain zenoh ping-pong on a
    /// veth pair, --samples pings every --interval-ms) against the loop across them (`kairos
    /// demo --hosts 2`: the predictive trigger and periodic); needs root.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=2))]
    pub hosts: u32,
    /// Print one JSON object: machine, floor {event, spin}, uds, modes.
    #[arg(long)]
    pub json: bool,
    /// Samples counted per transport at --interval-ms [default: 1000; --quick 100].
    #[arg(long, value_parser = parse_samples)]
    pub samples: Option<u64>,
    /// Interval between samples, ms [default: 50, the loop's period; --quick 20].
    #[arg(long, value_parser = parse_ms)]
    pub interval_ms: Option<f64>,
    /// Samples per transport of the dense run, which quotes p99.9 [default: 100000; --quick 5000; 0 skips].
    #[arg(long)]
    pub dense_samples: Option<u64>,
    /// Interval of the dense run, ms [default: 1].
    #[arg(long, value_parser = parse_ms)]
    pub dense_interval_ms: Option<f64>,
    /// Samples sent first in every run and not counted (first page faults and connections).
    #[arg(long, default_value_t = 10)]
    pub warmup: u64,
    /// Plant (= wall) seconds each loop mode runs: periodic, paper, predictive, prewake,
    /// prewake-paper, prewake-pin, prewake-1ms, prewake-1ms-b10, periodic-rt, paper-rt,
    /// prewake-rt, prewake-1ms-rt, each a real `kairos demo` at speed 1: 0 (skip the modes) or
    /// in [0.1, 3600] (default 50, --quick 3).
    #[arg(long, allow_negative_numbers = true, value_parser = parse_mode_seconds)]
    pub mode_seconds: Option<f64>,
    /// Which transports to measure (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "event,spin,uds")]
    pub transports: Vec<Transport>,
    /// Which loop modes to run (comma-separated) [default: all: periodic, paper, predictive,
    /// prewake, prewake-paper, prewake-pin, prewake-1ms, prewake-1ms-b10, periodic-rt,
    /// paper-rt, prewake-rt, prewake-1ms-rt (the `-rt` ones skipped where SCHED_FIFO is refused)].
    #[arg(long, value_delimiter = ',', value_parser = parse_mode)]
    pub modes: Vec<String>,
    /// The role this process plays in one measured loop (internal: set by `kairos bench`).
    #[arg(long, hide = true)]
    pub role: Option<Part>,
    /// The role's transport (internal).
    #[arg(long, hide = true)]
    pub transport: Option<Transport>,
    /// The role's run id (internal).
    #[arg(long, hide = true)]
    pub run_id: Option<String>,
    /// The role's root path (internal).
    #[arg(long, hide = true)]
    pub root: Option<PathBuf>,
}

impl Default for BenchArgs {
    fn default() -> Self {
        BenchArgs {
            quick: false,
            hosts: 1,
            json: false,
            samples: None,
            interval_ms: None,
            dense_samples: None,
            dense_interval_ms: None,
            warmup: 10,
            mode_seconds: None,
            transports: vec![Transport::Event, Transport::Spin, Transport::Uds],
            modes: Vec::new(),
            role: None,
            transport: None,
            run_id: None,
            root: None,
        }
    }
}

fn parse_mode(s: &str) -> Result<String, String> {
    if modes::MODES.iter().any(|m| m.name == s) {
        Ok(s.to_string())
    } else {
        let names: Vec<&str> = modes::MODES.iter().map(|m| m.name).collect();
        Err(format!("unknown mode {s:?} (one of {})", names.join(", ")))
    }
}

fn parse_ms(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("'{s}' is not a number"))?;
    if v.is_finite() && v > 0.0 && v <= 60_000.0 {
        Ok(v)
    } else {
        Err(format!("must be in (0, 60000] ms, got {s}"))
    }
}

/// The longest loop mode `--mode-seconds` may ask for, s (an hour per mode).
pub const MAX_MODE_SECONDS: f64 = 3600.0;

/// The shortest, s: a mode needs a few of the 50 ms loop's samples to measure.
pub const MIN_MODE_SECONDS: f64 = 0.1;

fn parse_mode_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("'{s}' is not a number"))?;
    if v == 0.0 || (MIN_MODE_SECONDS..=MAX_MODE_SECONDS).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "must be 0 (skip the loop modes) or in [{MIN_MODE_SECONDS}, {MAX_MODE_SECONDS}] s, got {s}"
        ))
    }
}

fn parse_samples(s: &str) -> Result<u64, String> {
    match s.parse::<u64>() {
        Ok(v) if v >= 1 => Ok(v),
        _ => Err(format!("must be a whole number ≥ 1, got {s}")),
    }
}

/// How the samples travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// iceoryx2, publish + notify, receivers asleep in a WaitSet.
    Event,
    /// iceoryx2, publish only, receivers busy-polling.
    Spin,
    /// Unix stream sockets, serialized and copied, receivers asleep in read().
    Uds,
}

impl Transport {
    /// Its flag value.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Event => "event",
            Transport::Spin => "spin",
            Transport::Uds => "uds",
        }
    }
    /// Its row label.
    pub fn label(self) -> &'static str {
        match self {
            Transport::Event => "floor event (iceoryx2)",
            Transport::Spin => "floor spin (iceoryx2)",
            Transport::Uds => "uds (stream, copied)",
        }
    }
}

/// A process of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Part {
    /// Publishes samples at absolute deadlines.
    Sensor,
    /// Forwards each sample as a command.
    Controller,
    /// Receives the commands and measures.
    Actuator,
}

impl Part {
    /// Its flag value.
    pub fn name(self) -> &'static str {
        match self {
            Part::Sensor => "sensor",
            Part::Controller => "controller",
            Part::Actuator => "actuator",
        }
    }
}

/// What `kairos bench` measures.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The run at the loop's interval.
    pub main: LoopSpec,
    /// The dense run (p99.9), if any.
    pub dense: Option<LoopSpec>,
    /// The transports, in order.
    pub transports: Vec<Transport>,
}

impl Plan {
    /// The plan the flags ask for (see `kairos bench --help`).
    pub fn from_args(a: &BenchArgs) -> Plan {
        let (samples, interval_ms, dense_samples) = if a.quick {
            (100, 20.0, 5_000)
        } else {
            (1_000, 50.0, 100_000)
        };
        let main = LoopSpec {
            samples: a.samples.unwrap_or(samples),
            warmup: a.warmup,
            interval_ms: a.interval_ms.unwrap_or(interval_ms),
        };
        let dense = LoopSpec {
            samples: a.dense_samples.unwrap_or(dense_samples),
            warmup: a.warmup,
            interval_ms: a.dense_interval_ms.unwrap_or(1.0),
        };
        let mut transports = Vec::new();
        for &t in &a.transports {
            if !transports.contains(&t) {
                transports.push(t);
            }
        }
        Plan {
            main,
            dense: (dense.samples > 0).then_some(dense),
            transports,
        }
    }

    /// Roughly how long it takes, s.
    pub fn estimate_s(&self) -> f64 {
        let per = self.main.expected().as_secs_f64() + self.dense.map_or(0.0, |d| d.expected().as_secs_f64());
        // The timer floor: the same runs at two priorities.
        (per + 0.5) * self.transports.len() as f64 + 2.0 * per
    }

    /// The timer floor's runs (interval ms, wake-ups): at the loop's interval and the dense one.
    pub fn timer_specs(&self) -> Vec<(f64, u64)> {
        std::iter::once(&self.main)
            .chain(&self.dense)
            .map(|s| (s.interval_ms, s.samples))
            .collect()
    }
}

/// One transport's runs.
#[derive(Debug, Clone)]
pub struct Floor {
    /// The transport.
    pub transport: Transport,
    /// At the loop's interval.
    pub main: LoopResult,
    /// Dense.
    pub dense: Option<LoopResult>,
}

impl Floor {
    /// `{latency_us, interval_ms, samples, …, dense: {…}}`.
    pub fn json(&self) -> Value {
        let mut v = self.main.json();
        if let Some(d) = &self.dense {
            v["dense"] = d.json();
        }
        v
    }

    /// Its table rows.
    pub fn rows(&self) -> Vec<String> {
        std::iter::once(&self.main)
            .chain(&self.dense)
            .map(|r| {
                percentiles_row(
                    self.transport.label(),
                    Some(r.spec.interval_ms),
                    &r.latency,
                    Some(r.cpu_s()),
                )
            })
            .collect()
    }
}

/// Every transport's runs.
#[derive(Debug, Clone, Default)]
pub struct Floors {
    /// In the plan's order.
    pub runs: Vec<Floor>,
    /// The timer floor (bench/src/timer.rs), measured first.
    pub timer: Option<timer::TimerFloors>,
}

impl Floors {
    /// One transport's runs.
    pub fn get(&self, t: Transport) -> Option<&Floor> {
        self.runs.iter().find(|f| f.transport == t)
    }

    /// `{event: {latency_us, …}, spin: {…}}` (those measured).
    pub fn floor_json(&self) -> Value {
        let mut m = Map::new();
        for t in [Transport::Event, Transport::Spin] {
            if let Some(f) = self.get(t) {
                m.insert(t.name().into(), f.json());
            }
        }
        if let Some(t) = &self.timer {
            m.insert("timer".into(), t.json());
        }
        Value::Object(m)
    }

    /// `{latency_us, …}` of the socket loop (null when not measured).
    pub fn uds_json(&self) -> Value {
        self.get(Transport::Uds).map_or(Value::Null, Floor::json)
    }

    /// The table rows, in the plan's order.
    pub fn rows(&self) -> Vec<String> {
        let timer = self.timer.iter().flat_map(timer::TimerFloors::rows);
        timer.chain(self.runs.iter().flat_map(Floor::rows)).collect()
    }

    /// Files any run left behind after its cleanup (should be none).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        self.runs
            .iter()
            .flat_map(|f| std::iter::once(&f.main).chain(&f.dense))
            .flat_map(|r| r.leftovers.iter().cloned())
            .collect()
    }
}

/// Run the plan: for each transport, the run at the loop's interval, then the dense run.
/// With `progress`, one line per run goes to stderr before it starts.
pub fn run_floors(plan: &Plan, spawn: &Spawn, progress: bool) -> Result<Floors> {
    let mut floors = Floors::default();
    for &t in &plan.transports {
        let mut one = |spec: &LoopSpec| {
            if progress {
                eprintln!(
                    "kairos bench: {}, {} samples at {} (~{:.0} s)",
                    t.label(),
                    spec.samples,
                    fmt_interval(spec.interval_ms),
                    spec.expected().as_secs_f64()
                );
            }
            procs::run_loop(t, spec, spawn)
        };
        let main = one(&plan.main)?;
        let dense = plan.dense.as_ref().map(&mut one).transpose()?;
        floors.runs.push(Floor {
            transport: t,
            main,
            dense,
        });
    }
    Ok(floors)
}

/// The machine: `{cpu, cores, kernel, load_1m}` (CPU model from /proc/cpuinfo, the CPUs this
/// process may use, the kernel release as `uname -r` prints it, the 1-minute load average
/// when asked).
pub fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                let (k, v) = l.split_once(':')?;
                matches!(k.trim(), "model name" | "Model" | "Hardware" | "cpu model").then(|| v.trim().to_string())
            })
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| {
            let o = std::process::Command::new("uname").arg("-r").output().ok()?;
            Some(String::from_utf8_lossy(&o.stdout).trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    // How busy the machine was (1-minute load average): spinning receivers share the cores.
    let load_1m = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok());
    json!({"cpu": cpu, "cores": cores, "kernel": kernel, "load_1m": load_1m})
}

/// One line naming the machine, for above the table.
pub fn machine_line(m: &Value) -> String {
    let load = m["load_1m"]
        .as_f64()
        .map_or(String::new(), |l| format!(", load {l:.2}"));
    format!(
        "machine: {}, {} cores, kernel {}{load}",
        m["cpu"].as_str().unwrap_or("unknown"),
        m["cores"],
        m["kernel"].as_str().unwrap_or("unknown")
    )
}

fn fmt_interval(ms: f64) -> String {
    if ms.fract() == 0.0 {
        format!("{ms:.0} ms")
    } else {
        format!("{ms} ms")
    }
}

const ROW_WIDTHS: (usize, usize, usize, usize) = (24, 9, 8, 9);

/// The table's header, matching [`percentiles_row`].
pub fn table_header() -> String {
    let (w, wi, wc, wv) = ROW_WIDTHS;
    format!(
        "{:<w$} {:>wi$} {:>wc$} {:>wv$} {:>wv$} {:>wv$} {:>wv$} {:>wv$} {:>wc$}",
        "µs", "interval", "count", "p50", "p90", "p99", "p99.9", "max", "cpu s"
    )
}

/// One table row: label, interval, count, p50, p90, p99, p99.9 ("n/a" below 10⁵ values),
/// max (µs) and the CPU time of the run's processes.
pub fn percentiles_row(label: &str, interval_ms: Option<f64>, p: &Percentiles, cpu_s: Option<f64>) -> String {
    let (w, wi, wc, wv) = ROW_WIDTHS;
    let us = |v: f64| format!("{v:.1}");
    format!(
        "{label:<w$} {:>wi$} {:>wc$} {:>wv$} {:>wv$} {:>wv$} {:>wv$} {:>wv$} {:>wc$}",
        interval_ms.map_or("-".into(), fmt_interval),
        p.count,
        us(p.p50),
        us(p.p90),
        us(p.p99),
        p.p999.map_or("n/a".into(), us),
        us(p.max),
        cpu_s.map_or("-".into(), |c| format!("{c:.2}")),
    )
}

/// Fewest samples a target is judged from. A ratio of runs with fewer samples (`--quick`'s 3 s
/// modes take 7 self-triggered samples) is reported with its count but neither met nor missed:
/// a p99 of fewer than 100 values is not a 99th percentile but the maximum.
pub const MIN_JUDGED_SAMPLES: u64 = 100;

/// The issue's targets, as ratios of figures measured in this run: each `{value, target,
/// at_most, count, judged, met}` (absent when what it compares was not measured). `count` is
/// the fewest samples among the runs compared; below [`MIN_JUDGED_SAMPLES`] `judged` is false
/// and `met` null. Percentiles are the runs at the loop's interval; CPU is per process over the
/// mode's wall time.
pub fn targets(floors: &Floors, modes: &Map<String, Value>) -> Value {
    let lat = |m: &str, q: &str| modes.get(m).and_then(|v| v["latency_us"][q].as_f64());
    let n_mode = |m: &str| modes.get(m).and_then(|v| v["latency_us"]["count"].as_u64());
    let floor = |t: Transport, q: &str| {
        floors.get(t).map(|f| match q {
            "p50" => f.main.latency.p50,
            _ => f.main.latency.p99,
        })
    };
    let n_floor = |t: Transport| floors.get(t).map(|f| f.main.latency.count);
    let fewest = |a: Option<u64>, b: Option<u64>| a.zip(b).map(|(a, b)| a.min(b));
    let cpu_share = |m: &str, role: &str| {
        let v = modes.get(m)?;
        Some(v["cpu_s"][role].as_f64()? / v["duration_s"].as_f64()?.max(1e-9))
    };
    let mut out = Map::new();
    let mut put = |key: String, value: Option<f64>, count: Option<u64>, target: f64, at_most: bool| {
        put_target(&mut out, key, value.zip(count), target, at_most)
    };
    for m in ["periodic", "paper", "predictive"] {
        let n = fewest(n_mode(m), n_floor(Transport::Event));
        let r50 = lat(m, "p50").zip(floor(Transport::Event, "p50")).map(|(a, b)| a / b);
        let r99 = lat(m, "p99").zip(floor(Transport::Event, "p99")).map(|(a, b)| a / b);
        put(format!("{m}_p50_over_event_floor"), r50, n, 1.5, true);
        put(format!("{m}_p99_over_event_floor"), r99, n, 2.0, true);
    }
    for m in ["prewake", "prewake-pin"] {
        let r = lat(m, "p50").zip(floor(Transport::Spin, "p50")).map(|(a, b)| a / b);
        put(
            format!("{m}_p50_over_spin_floor"),
            r,
            fewest(n_mode(m), n_floor(Transport::Spin)),
            1.5,
            true,
        );
        let gain = lat("periodic", "p50").zip(lat(m, "p50")).map(|(a, b)| a / b);
        put(
            format!("periodic_p50_over_{m}_p50"),
            gain,
            fewest(n_mode("periodic"), n_mode(m)),
            10.0,
            false,
        );
        for role in ["controller", "actuator"] {
            put(
                format!("{m}_{role}_cpu_share"),
                cpu_share(m, role),
                n_mode(m),
                0.03,
                true,
            );
        }
    }
    for m in ["paper", "predictive"] {
        let r = modes
            .get(m)
            .zip(modes.get("periodic"))
            .and_then(|(a, b)| Some(a["cpu_s"]["sensor"].as_f64()? / b["cpu_s"]["sensor"].as_f64()?));
        let n = fewest(n_mode(m), n_mode("periodic"));
        put(format!("{m}_sensor_cpu_over_periodic"), r, n, 0.2, true);
    }
    for q in ["p50", "p99"] {
        let best = ["prewake", "prewake-pin", "periodic"]
            .iter()
            .filter_map(|m| Some((lat(m, q)?, n_mode(m)?)))
            .fold(None, |a: Option<(f64, u64)>, v| {
                Some(a.map_or(v, |a| if v.0 < a.0 { v } else { a }))
            });
        let r = best.zip(floor(Transport::Uds, q)).map(|((a, _), b)| a / b);
        let n = fewest(best.map(|b| b.1), n_floor(Transport::Uds));
        put(format!("best_kairos_{q}_over_uds"), r, n, 1.0, true);
    }
    tail_targets(floors, modes, &mut out);
    if let Some(t) = &floors.timer {
        timer_targets(t, modes, &mut out);
    }
    Value::Object(out)
}

/// Against the timer floor at the same interval and the mode's priority (normal, or SCHED_FIFO
/// for the `-rt` modes): the sensor's wake jitter p99 ≤ 1.5× the floor's p99 (the periodic
/// modes, whose sensor sleeps to the floor's interval); the pre-woken loop's max ≤ 2× the
/// floor's max, and its p99.9 ≤ 2× the floor's where both have 10⁵ values; and the event-driven
/// loop's p50 with `--rt` ≤ 0.6× its p50 without.
fn timer_targets(t: &timer::TimerFloors, modes: &Map<String, Value>, out: &mut Map<String, Value>) {
    let floor = |m: &str| {
        let prio = match modes::is_rt(m) {
            true => timer::Priority::Fifo(timer::RT_PRIO),
            false => timer::Priority::Normal,
        };
        t.at(prio, modes::interval_ms(m))
    };
    let q = |v: &Value, k: &str| v[k].as_f64().zip(v["count"].as_u64());
    let ratio = |a: Option<(f64, u64)>, b: Option<(f64, u64)>| a.zip(b).map(|((a, n), (b, k))| (a / b, n.min(k)));
    for m in ["periodic", "paper"] {
        let (Some(rt), Some(normal)) = (modes.get(&format!("{m}-rt")), modes.get(m)) else {
            continue;
        };
        let r = ratio(q(&rt["latency_us"], "p50"), q(&normal["latency_us"], "p50"));
        put_target(out, format!("{m}-rt_p50_over_{m}_p50"), r, 0.6, true);
    }
    for m in [
        "periodic",
        "prewake",
        "prewake-pin",
        "prewake-1ms",
        "prewake-1ms-b10",
        "periodic-rt",
        "prewake-rt",
        "prewake-1ms-rt",
    ] {
        let (Some(v), Some(f)) = (modes.get(m), floor(m)) else {
            continue;
        };
        let fl = serde_json::to_value(f.latency).unwrap_or_default();
        let jitter = ratio(q(&v["wake_jitter_us"], "p99"), q(&fl, "p99"));
        put_target(
            out,
            format!("{m}_wake_jitter_p99_over_timer_floor_p99"),
            jitter,
            1.5,
            true,
        );
        if m.starts_with("prewake") {
            let max = ratio(q(&v["latency_us"], "max"), q(&fl, "max"));
            put_target(out, format!("{m}_max_over_timer_floor_max"), max, 2.0, true);
            let p999 = ratio(q(&v["latency_us"], "p999"), q(&fl, "p999"));
            put_target(out, format!("{m}_p999_over_timer_floor_p999"), p999, 2.0, true);
        }
    }
}

/// The pre-woken loop's tail (the issue of tails, docs/tails.md), against the floors measured
/// at the same interval (none when the floors ran at another): p99 ≤ 2× the busy-poll floor's
/// p99; the largest latency of the pre-woken cycles (the first cycle, awaited without a
/// deadline, is left out as the floors leave out their warm-up) ≤ the event floor's p99; and
/// ≤ 3 % of a core for the controller and the actuator (the 1 ms modes; the 50 ms ones have
/// theirs above).
fn tail_targets(floors: &Floors, modes: &Map<String, Value>, out: &mut Map<String, Value>) {
    let at = |t: Transport, interval_ms: f64| {
        let f = floors.get(t)?;
        std::iter::once(&f.main)
            .chain(&f.dense)
            .find(|r| (r.spec.interval_ms - interval_ms).abs() < 1e-9)
    };
    for m in [
        "prewake",
        "prewake-pin",
        "prewake-1ms",
        "prewake-1ms-b10",
        "prewake-rt",
        "prewake-1ms-rt",
    ] {
        let Some(v) = modes.get(m) else { continue };
        let n = v["latency_us"]["count"].as_u64();
        let interval = modes::interval_ms(m);
        let (spin, event) = (at(Transport::Spin, interval), at(Transport::Event, interval));
        let p99 = v["latency_us"]["p99"].as_f64();
        let prewoken_max = ["caught", "late", "fell_back"]
            .iter()
            .filter_map(|k| v["tail"][k]["latency_us"]["max"].as_f64())
            .fold(None, |a: Option<f64>, x| Some(a.map_or(x, |a| a.max(x))));
        let fewest = |r: Option<&procs::LoopResult>| n.zip(r.map(|r| r.latency.count)).map(|(a, b)| a.min(b));
        let ratio = |a: Option<f64>, r: Option<&procs::LoopResult>| a.zip(r.map(|r| r.latency.p99)).map(|(a, b)| a / b);
        put_target(
            out,
            format!("{m}_p99_over_spin_floor_p99"),
            ratio(p99, spin).zip(fewest(spin)),
            2.0,
            true,
        );
        put_target(
            out,
            format!("{m}_prewoken_max_over_event_floor_p99"),
            ratio(prewoken_max, event).zip(fewest(event)),
            1.0,
            true,
        );
        if m.contains("1ms") {
            for role in ["controller", "actuator"] {
                let share = v["cpu_s"][role]
                    .as_f64()
                    .zip(v["duration_s"].as_f64())
                    .map(|(c, d)| c / d.max(1e-9));
                put_target(out, format!("{m}_{role}_cpu_share"), share.zip(n), 0.03, true);
            }
        }
    }
}

/// Record target `key`: a finite ratio from `count` samples against `target` (an upper bound
/// when `at_most`); below [`MIN_JUDGED_SAMPLES`] it is recorded but not judged.
fn put_target(out: &mut Map<String, Value>, key: String, value: Option<(f64, u64)>, target: f64, at_most: bool) {
    if let Some((v, n)) = value.filter(|(v, _)| v.is_finite()) {
        let judged = n >= MIN_JUDGED_SAMPLES;
        let met = judged.then_some(if at_most { v <= target } else { v >= target });
        out.insert(
            key,
            json!({"value": v, "target": target, "at_most": at_most, "count": n, "judged": judged, "met": met}),
        );
    }
}

/// A target's verdict as printed: met, MISSED, or not judged with its count.
fn verdict(v: &Value) -> String {
    match v["met"].as_bool() {
        Some(true) => "met".into(),
        Some(false) => "MISSED".into(),
        None => format!(
            "not judged ({} samples < {MIN_JUDGED_SAMPLES})",
            v["count"].as_u64().map_or("?".into(), |n| n.to_string())
        ),
    }
}

/// The `kairos bench --json` object: `machine`, `floor` {`event`, `spin`}, `uds`, `modes`
/// (as given; empty until the loop modes are measured), and the `settings` of the run.
pub fn bench_json(machine: Value, plan: &Plan, floors: &Floors, modes: Map<String, Value>) -> Value {
    json!({
        "machine": machine,
        "floor": floors.floor_json(),
        "uds": floors.uds_json(),
        "targets": targets(floors, &modes),
        "modes": Value::Object(modes),
        "settings": {
            "samples": plan.main.samples,
            "interval_ms": plan.main.interval_ms,
            "dense_samples": plan.dense.map_or(0, |d| d.samples),
            "dense_interval_ms": plan.dense.map(|d| d.interval_ms),
            "warmup": plan.main.warmup,
            "latency": "sensor publish -> actuator receive, two hops, CLOCK_MONOTONIC, µs",
        },
    })
}

/// The loop modes a `kairos bench` run measures, and for how long.
struct ModeRuns {
    /// The modes asked for (all by default), in [`modes::MODES`] order.
    chosen: Vec<&'static modes::Mode>,
    /// Plant (= wall) seconds per mode.
    t_end: f64,
    /// Whether they run: they need the `kairos` binary (its `demo`), so the crate's own test
    /// binary skips them, as does `--mode-seconds 0`.
    run: bool,
}

impl ModeRuns {
    fn from_args(args: &BenchArgs, spawn: &Spawn) -> ModeRuns {
        let is_kairos = spawn.exe.file_stem().is_some_and(|s| s == "kairos");
        let t_end = args.mode_seconds.unwrap_or(if args.quick { 3.0 } else { 50.0 });
        let chosen = modes::MODES
            .iter()
            .filter(|m| args.modes.is_empty() || args.modes.iter().any(|n| n == m.name))
            .collect();
        ModeRuns {
            chosen,
            t_end,
            run: is_kairos && t_end > 0.0,
        }
    }

    /// Roughly how long they take, s.
    fn estimate_s(&self) -> f64 {
        if self.run {
            self.chosen.len() as f64 * (self.t_end + 1.0)
        } else {
            0.0
        }
    }

    /// Run each mode as a real `kairos demo`: `{mode name: its JSON}` (empty when they do not
    /// run). With `progress`, one line per mode goes to stderr before it starts.
    fn measure(&self, spawn: &Spawn, progress: bool, rt_refused: Option<&str>) -> Result<Map<String, Value>> {
        let mut out = Map::new();
        if !self.run {
            return Ok(out);
        }
        let t_end = self.t_end;
        for (i, mode) in self.chosen.iter().enumerate() {
            if let (true, Some(why)) = (modes::is_rt(mode.name), rt_refused) {
                out.insert(mode.name.into(), json!({"skipped": why}));
                continue;
            }
            if progress {
                eprintln!("kairos bench: loop mode {} ({t_end} s)", mode.name);
            }
            let v = modes::run_mode(&spawn.exe, mode, t_end, &format!("m{i}"))?;
            out.insert(mode.name.into(), v);
        }
        Ok(out)
    }
}

/// Before anything runs: the runs' roots fit their socket paths under $TMPDIR or /tmp
/// ([`procs::run_root`]); otherwise the error names TMPDIR. A role (`--role`) is given its root.
pub fn check_roots(args: &BenchArgs) -> Result<()> {
    if args.role.is_none() {
        procs::run_root(&procs::longest_run_id(), 0)?;
        procs::run_root(modes::LONGEST_RUN_ID, 3)?;
    }
    Ok(())
}

/// `kairos bench` (and, with the hidden `--role`, one process of a measured loop).
pub fn cmd_bench(args: BenchArgs) -> Result<ExitCode> {
    if let Some(part) = args.role {
        return role::role_main(&args, part);
    }
    let plan = Plan::from_args(&args);
    let spawn = Spawn::current()?;
    let m = machine();
    let progress = !args.json || std::io::stderr().is_terminal();
    let mode_runs = ModeRuns::from_args(&args, &spawn);
    if progress {
        eprintln!(
            "kairos bench: about {:.0} s; {}",
            plan.estimate_s() + mode_runs.estimate_s(),
            machine_line(&m)
        );
    }
    // The timer floor first, on a machine nothing of the bench loads yet.
    let timer = timer::TimerFloors::measure(&plan.timer_specs(), plan.main.warmup, progress);
    let mut floors = run_floors(&plan, &spawn, progress)?;
    floors.timer = Some(timer);
    let rt_refused = floors.timer.as_ref().and_then(|t| t.rt.as_ref().err()).cloned();
    let modes = mode_runs.measure(&spawn, progress, rt_refused.as_deref())?;
    let left = floors.leftovers();
    if !left.is_empty() {
        eprintln!(
            "kairos bench: warning: {} files left after cleanup: {left:?}",
            left.len()
        );
    }
    if args.json {
        let mut v = bench_json(m, &plan, &floors, modes);
        if let (Some(o), Some(c)) = (v.as_object_mut(), REPORT_CONFIG.get()) {
            o.insert("config".into(), c.clone());
        }
        println!("{}", serde_json::to_string(&v)?);
    } else {
        print_table(&m, &floors, &modes);
    }
    Ok(ExitCode::SUCCESS)
}

/// The human-readable result: the machine, a row per floor run and per loop mode, and the
/// targets.
fn print_table(m: &Value, floors: &Floors, modes: &Map<String, Value>) {
    println!("kairos bench: sensor → controller → actuator, first publish → final receive");
    println!("{}", machine_line(m));
    println!("{}", table_header());
    for r in floors.rows() {
        println!("{r}");
    }
    for (name, v) in modes {
        let p: Percentiles = serde_json::from_value(v["latency_us"].clone()).unwrap_or_default();
        let cpu = &v["cpu_s"];
        let c = |k: &str| cpu[k].as_f64().map_or("-".to_string(), |v| format!("{v:.4}"));
        println!(
            "{}   cpu s: sensor {} controller {} actuator {}",
            percentiles_row(&format!("loop {name}"), None, &p, None),
            c("sensor"),
            c("controller"),
            c("actuator")
        );
    }
    let t = targets(floors, modes);
    if let Some(t) = t.as_object().filter(|t| !t.is_empty()) {
        println!("targets (ratios within this run):");
        for (k, v) in t {
            println!(
                "  {k:<44} {:>9.4}  {} {}  {}",
                v["value"].as_f64().unwrap_or(f64::NAN),
                if v["at_most"] == true { "<=" } else { ">=" },
                v["target"],
                verdict(v)
            );
        }
    }
}

/// The run's effective configuration, which the JSON report carries (`kairos bench --json`;
/// the binary's src/runfile.rs sets it).
static REPORT_CONFIG: std::sync::OnceLock<serde_json::Value> = std::sync::OnceLock::new();

/// Set the configuration the JSON report carries.
pub fn set_report_config(config: serde_json::Value) {
    let _ = REPORT_CONFIG.set(config);
}

#[cfg(test)]
mod tests {
    use super::{
        check_roots, modes, parse_mode_seconds, procs, targets, verdict, BenchArgs, Floors, MIN_JUDGED_SAMPLES,
    };
    use serde_json::{json, Map, Value};

    /// A loop mode's JSON as `targets` reads it.
    fn mode(samples: u64, sensor_cpu_s: f64) -> Value {
        json!({"latency_us": {"count": samples, "p50": 100.0, "p99": 200.0},
               "cpu_s": {"sensor": sensor_cpu_s, "controller": 0.01, "actuator": 0.01},
               "duration_s": 3.0})
    }

    #[test]
    fn a_target_from_too_few_samples_is_not_judged_and_says_its_count() {
        // --quick: 3 s modes, the paper trigger takes 7 samples there.
        let mut modes = Map::new();
        modes.insert("periodic".into(), mode(60, 0.1));
        modes.insert("paper".into(), mode(7, 0.05));
        let t = targets(&Floors::default(), &modes);
        let r = &t["paper_sensor_cpu_over_periodic"];
        assert_eq!(r["count"], 7, "{r}");
        assert_eq!(r["judged"], false, "{r}");
        assert!(r["met"].is_null(), "{r}");
        assert!((r["value"].as_f64().unwrap() - 0.5).abs() < 1e-12, "{r}");
        assert_eq!(verdict(r), format!("not judged (7 samples < {MIN_JUDGED_SAMPLES})"));
    }

    #[test]
    fn a_target_from_enough_samples_is_met_or_missed() {
        let mut modes = Map::new();
        modes.insert("periodic".into(), mode(1000, 0.1));
        modes.insert("paper".into(), mode(104, 0.05));
        modes.insert("predictive".into(), mode(120, 0.01));
        let t = targets(&Floors::default(), &modes);
        let paper = &t["paper_sensor_cpu_over_periodic"];
        assert_eq!(
            (paper["count"].as_u64(), paper["judged"].as_bool()),
            (Some(104), Some(true))
        );
        assert_eq!(paper["met"], false, "0.5 > 0.2: {paper}");
        assert_eq!(verdict(paper), "MISSED");
        let pred = &t["predictive_sensor_cpu_over_periodic"];
        assert_eq!(pred["met"], true, "0.1 <= 0.2: {pred}");
        assert_eq!(verdict(pred), "met");
    }

    #[test]
    fn the_tail_targets_take_each_modes_interval_and_cpu() {
        assert_eq!(modes::interval_ms("prewake"), 50.0);
        assert_eq!(modes::interval_ms("prewake-1ms"), 1.0);
        assert_eq!(modes::interval_ms("prewake-1ms-b10"), 1.0);
        let mut m = Map::new();
        let mut v = mode(10_000, 0.5);
        v["cpu_s"] = json!({"sensor": 0.5, "controller": 0.4, "actuator": 0.2});
        v["duration_s"] = json!(10.0);
        m.insert("prewake-1ms".into(), v);
        let t = targets(&Floors::default(), &m);
        let c = &t["prewake-1ms_controller_cpu_share"];
        assert!((c["value"].as_f64().unwrap() - 0.04).abs() < 1e-12, "{c}");
        assert_eq!(c["met"], false, "{c}");
        assert_eq!(t["prewake-1ms_actuator_cpu_share"]["met"], true);
        // No floor at the mode's interval measured: no ratio to it.
        assert!(t.get("prewake-1ms_p99_over_spin_floor_p99").is_none(), "{t}");
        assert!(t.get("prewake-1ms_prewoken_max_over_event_floor_p99").is_none(), "{t}");
    }

    #[test]
    fn the_roots_are_checked_up_front_and_a_modes_demo_fits_under_tmp() {
        let tmp = [std::path::PathBuf::from("/tmp")];
        assert!(procs::run_root_in(&tmp, modes::LONGEST_RUN_ID, 3).is_ok());
        // Under the test's own TMPDIR (or /tmp, the fallback) the check passes.
        assert!(check_roots(&BenchArgs::default()).is_ok());
    }

    #[test]
    fn mode_seconds_is_zero_or_in_its_range() {
        for ok in ["0", "0.1", "3", "50", "3600"] {
            assert!(parse_mode_seconds(ok).is_ok(), "{ok}");
        }
        for bad in ["-1", "nan", "inf", "-inf", "0.05", "3600.5", "1e9", "x", ""] {
            let e = parse_mode_seconds(bad).expect_err(bad);
            assert!(bad.is_empty() || bad == "x" || e.contains("[0.1, 3600]"), "{bad}: {e}");
        }
    }

    #[test]
    fn timer_targets_are_ratios_to_the_floor_at_the_same_interval_and_count_the_fewest() {
        use crate::timer::{TimerFloors, TimerRun};
        use kairos_link::stats::Percentiles;
        let p = |count: u64, p99: f64, max: f64| Percentiles {
            count,
            p50: p99 / 2.0,
            p90: p99 * 0.9,
            p99,
            p999: None,
            max,
        };
        let floors = Floors {
            runs: Vec::new(),
            timer: Some(TimerFloors {
                normal: vec![
                    TimerRun {
                        interval_ms: 50.0,
                        latency: p(1000, 100.0, 1000.0),
                    },
                    TimerRun {
                        interval_ms: 1.0,
                        latency: p(100_000, 80.0, 4000.0),
                    },
                ],
                rt: Err("refused".into()),
            }),
        };
        let mut modes = Map::new();
        modes.insert(
            "periodic".into(),
            json!({"wake_jitter_us": {"count": 900, "p99": 120.0}, "latency_us": {"count": 900, "max": 9.0}}),
        );
        modes.insert(
            "prewake-1ms".into(),
            json!({"wake_jitter_us": {"count": 50_000, "p99": 200.0}, "latency_us": {"count": 50_000, "max": 6000.0}}),
        );
        let t = targets(&floors, &modes);
        let j = &t["periodic_wake_jitter_p99_over_timer_floor_p99"];
        assert_eq!(j["value"], 1.2, "{t}");
        assert_eq!(j["count"], 900);
        assert_eq!(j["met"], true);
        // The 1 ms mode against the 1 ms floor, not the 50 ms one.
        let j = &t["prewake-1ms_wake_jitter_p99_over_timer_floor_p99"];
        assert_eq!(j["value"], 2.5, "{t}");
        assert_eq!(j["met"], false);
        let m = &t["prewake-1ms_max_over_timer_floor_max"];
        assert_eq!(m["value"], 1.5, "{t}");
        assert_eq!(m["count"], 50_000);
        // No p99.9 on either side: no target, rather than a ratio of nothing.
        assert!(t.get("prewake-1ms_p999_over_timer_floor_p999").is_none(), "{t}");
        // periodic is not pre-woken: no max target.
        assert!(t.get("periodic_max_over_timer_floor_max").is_none(), "{t}");
    }
}
