//! The latency tail's anatomy: every applied command's latency, by how the two waits of its
//! cycle ended — the controller's for the sample (carried in `Command::wait`) and the
//! actuator's for the command. A cycle's kind is the worse of the two ([`Catch`] order:
//! event < caught < late < fell back). With the overruns (commands later than the next
//! sample's instant) and the deadline misses (later than it plus the margin: the actuator
//! went safe) it says where a run's p99 and max come from (docs/tails.md).

use kairos_link::payload::Command;
use kairos_link::prewake::Catch;
use kairos_link::stats::{DurationHistogram, Percentiles};
use serde::{Deserialize, Serialize};

/// One kind's share of the cycles.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KindTail {
    /// Cycles of this kind.
    pub count: u64,
    /// Of all cycles recorded.
    pub share: f64,
    /// Their latency (sensor publish → actuator apply); null when none.
    pub latency_us: Option<Percentiles>,
    /// Histogram buckets (value ns, count), for `kairos plot` (`demo --out`'s
    /// latency_kinds.csv; not in the printed report).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub buckets: Vec<(u64, u64)>,
}

/// How many waits of one process ended each way.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Waits {
    /// Not pre-woken (blocked on the event).
    pub event: u64,
    /// Caught by the spin.
    pub caught: u64,
    /// The message was there when the process woke.
    pub late: u64,
    /// The spin ran out; blocked on the event.
    pub fell_back: u64,
}

impl TailReport {
    /// The kinds with their names, in [`Catch`] order.
    pub fn kinds(&self) -> [(&'static str, &KindTail); 4] {
        [
            ("event", &self.event),
            ("caught", &self.caught),
            ("late", &self.late),
            ("fell_back", &self.fell_back),
        ]
    }

    /// The same without the histogram buckets (the printed report).
    pub fn without_buckets(mut self) -> TailReport {
        for k in [&mut self.event, &mut self.caught, &mut self.late, &mut self.fell_back] {
            k.buckets.clear();
        }
        self
    }
}

impl Waits {
    fn add(&mut self, c: Catch) {
        *match c {
            Catch::Event => &mut self.event,
            Catch::Caught => &mut self.caught,
            Catch::Late => &mut self.late,
            Catch::FellBack => &mut self.fell_back,
        } += 1;
    }
}

/// The `tail` object of the actuator's report (and the demo's).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TailReport {
    /// Commands applied and recorded (realtime).
    pub cycles: u64,
    /// The cycles by kind.
    pub event: KindTail,
    /// Both waits caught by their spins.
    pub caught: KindTail,
    /// A wake-up came after its message (neither fell back).
    pub late: KindTail,
    /// A spin ran out.
    pub fell_back: KindTail,
    /// The controller's waits for the samples answered.
    pub controller: Waits,
    /// The actuator's waits for the commands applied.
    pub actuator: Waits,
    /// Commands applied after t_{k+1}: the next sample was due before this one's answer.
    pub overruns: u64,
    /// Commands not there by t_{k+1} + the margin (the actuator went safe: `safe_events`
    /// with why "deadline").
    pub deadline_misses: u64,
}

/// One cycle as `demo --out`'s cycles.csv has it: its stamps (CLOCK_MONOTONIC, ns, as
/// `perf record -k CLOCK_MONOTONIC` and tracefs's mono clock give them) and its two waits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRow {
    /// The sample's k.
    pub seq: u64,
    /// The sensor published the sample.
    pub t_sample_ns: u64,
    /// The controller published the command.
    pub t_command_ns: u64,
    /// The actuator applied it.
    pub t_apply_ns: u64,
    /// How the controller's wait for the sample ended.
    pub controller: Catch,
    /// How the actuator's wait for the command ended.
    pub actuator: Catch,
}

/// cycles.csv's header.
pub const CYCLES_HEADER: &str = "seq,t_sample_ns,t_command_ns,t_apply_ns,latency_us,controller,actuator,kind\n";

/// One line of cycles.csv.
pub fn cycle_line(r: &CycleRow) -> String {
    format!(
        "{},{},{},{},{:.3},{},{},{}\n",
        r.seq,
        r.t_sample_ns,
        r.t_command_ns,
        r.t_apply_ns,
        r.t_apply_ns.saturating_sub(r.t_sample_ns) as f64 / 1e3,
        r.controller.name(),
        r.actuator.name(),
        r.controller.max(r.actuator).name()
    )
}

/// What the actuator records per cycle.
#[derive(Debug, Clone, Default)]
pub struct Tail {
    kinds: [DurationHistogram; 4],
    controller: Waits,
    actuator: Waits,
    overruns: u64,
    /// Every cycle (`demo --out`), when kept.
    rows: Option<Vec<CycleRow>>,
}

impl Tail {
    /// Keep every cycle's row too (for cycles.csv).
    pub fn with_rows() -> Tail {
        Tail {
            rows: Some(Vec::new()),
            ..Tail::default()
        }
    }

    /// Command `c` applied at `t_apply_ns` after the actuator's own wait ended `actuator`;
    /// `overrun`: after the next sample's instant.
    pub fn record(&mut self, c: &Command, actuator: Catch, t_apply_ns: u64, overrun: bool) {
        let controller = Catch::from_code(c.wait);
        self.controller.add(controller);
        self.actuator.add(actuator);
        let latency = t_apply_ns.saturating_sub(c.t_sample_pub_ns);
        self.kinds[controller.max(actuator) as usize].record_ns(latency);
        self.overruns += overrun as u64;
        if let Some(rows) = &mut self.rows {
            rows.push(CycleRow {
                seq: c.seq,
                t_sample_ns: c.t_sample_pub_ns,
                t_command_ns: c.t_pub_ns,
                t_apply_ns,
                controller,
                actuator,
            });
        }
    }

    /// The rows kept so far (none without [`Tail::with_rows`]).
    pub fn rows(&self) -> &[CycleRow] {
        self.rows.as_deref().unwrap_or(&[])
    }

    /// Cycles recorded.
    pub fn cycles(&self) -> u64 {
        self.kinds.iter().map(DurationHistogram::count).sum()
    }

    /// The report, with the deadline misses counted elsewhere (the safe events).
    pub fn report(&self, deadline_misses: u64) -> TailReport {
        let n = self.cycles();
        let kind = |c: Catch| {
            let h = &self.kinds[c as usize];
            KindTail {
                count: h.count(),
                share: if n == 0 { 0.0 } else { h.count() as f64 / n as f64 },
                latency_us: h.summary(),
                buckets: h.buckets(),
            }
        };
        TailReport {
            cycles: n,
            event: kind(Catch::Event),
            caught: kind(Catch::Caught),
            late: kind(Catch::Late),
            fell_back: kind(Catch::FellBack),
            controller: self.controller,
            actuator: self.actuator,
            overruns: self.overruns,
            deadline_misses,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(seq: u64, wait: Catch) -> Command {
        Command {
            seq,
            step: 0,
            interval_steps: 50,
            next_t_s: 0.05,
            u: [0.0; kairos_core::MAX_M],
            m: 1,
            refusal: 0,
            t_sample_pub_ns: 1_000_000,
            t_pub_ns: 1_010_000,
            wait: wait.code(),
            flags: 0,
        }
    }

    #[test]
    fn a_cycle_is_the_worse_of_its_two_waits_and_every_count_adds_up() {
        let mut t = Tail::with_rows();
        let at = |us: u64| 1_000_000 + us * 1000;
        t.record(&command(0, Catch::Caught), Catch::Caught, at(20), false);
        t.record(&command(1, Catch::Caught), Catch::Late, at(300), false);
        t.record(&command(2, Catch::FellBack), Catch::Caught, at(900), true);
        t.record(&command(3, Catch::Event), Catch::Event, at(250), false);
        assert_eq!(t.rows().len(), 4);
        assert_eq!(
            cycle_line(&t.rows()[2]),
            "2,1000000,1010000,1900000,900.000,fell_back,caught,fell_back\n"
        );
        assert_eq!(
            CYCLES_HEADER.split(',').count(),
            cycle_line(&t.rows()[0]).split(',').count()
        );
        let r = t.report(2);
        assert_eq!(r.cycles, 4);
        assert_eq!(
            (r.event.count, r.caught.count, r.late.count, r.fell_back.count),
            (1, 1, 1, 1)
        );
        assert_eq!(r.controller.caught, 2);
        assert_eq!(r.actuator.caught, 2);
        assert_eq!(r.actuator.late, 1);
        assert_eq!(r.controller.fell_back, 1);
        assert_eq!(r.overruns, 1);
        assert_eq!(r.deadline_misses, 2);
        let fb = r.fell_back.latency_us.expect("one value");
        assert!((fb.max - 900.0).abs() < 1.0, "{fb:?}");
        assert!(r.late.buckets.iter().map(|b| b.1).sum::<u64>() == 1);
        assert!((r.caught.share - 0.25).abs() < 1e-12);
    }

    #[test]
    fn an_unknown_wire_code_is_an_event_wait() {
        assert_eq!(Catch::from_code(7), Catch::Event);
        for c in Catch::ALL {
            assert_eq!(Catch::from_code(c.code()), c);
        }
    }
}
