//! `kairos bench --hosts 2`: what the loop across two hosts costs over the network itself.
//! First the floor — a plain zenoh ping-pong between the two namespaces, a sample's size out
//! and a command's back, no iceoryx2 and no roles (tunnel/src/ping.rs) — then `kairos
//! demo --hosts 2` with the predictive trigger and its periodic baseline, over the same kind
//! of veth pair. The target is a ratio within the run: the loop's p50 at most 1.5× the
//! floor's (docs/hosts.md, "Latency").

use std::process::{ExitCode, Stdio};

use anyhow::{bail, Context, Result};
use kairos_link::hosts::Endpoints;
use kairos_link::stats::{DurationHistogram, Percentiles};
use serde_json::{json, Value};

use super::hosts::Hosts;
use super::netns::{self, ADDR_B};
use super::spawn::{supervised_command, Output};
use crate::error::user_msg;
use crate::options::default_root;

const FLOOR_PORT: u16 = 7600;
/// The target: the loop's median over the floor's.
const TARGET: f64 = 1.5;

/// `kairos net-floor`: one side of the floor.
pub fn net_floor(
    side: &str,
    endpoint: &str,
    count: u64,
    warmup: u64,
    interval_ms: f64,
    seconds: f64,
) -> Result<ExitCode> {
    kairos_link::os::handle_termination();
    let ep = match side {
        "pong" => Endpoints {
            listen: vec![endpoint.into()],
            connect: vec![],
        },
        "ping" => Endpoints {
            listen: vec![],
            connect: vec![endpoint.into()],
        },
        o => return Err(user_msg(format!("--side: '{o}' must be ping or pong"))),
    };
    ep.validate().map_err(user_msg)?;
    if !(interval_ms.is_finite() && (0.1..=1000.0).contains(&interval_ms)) {
        return Err(user_msg(format!(
            "--interval-ms: must be in [0.1, 1000], got {}",
            kairos_core::error::shown(interval_ms)
        )));
    }
    let err = |e: kairos_link::LinkError| anyhow::anyhow!("{e}");
    let out = match side {
        "pong" => {
            json!({"served": crate::net::pong(&ep, kairos_link::clock::secs(seconds.clamp(1.0, 3600.0))).map_err(err)?})
        }
        _ => {
            let interval = kairos_link::clock::secs(interval_ms * 1e-3);
            let (rtts, missing) = crate::net::ping(&ep, count, warmup, interval).map_err(err)?;
            let mut h = DurationHistogram::default();
            rtts.iter().for_each(|r| h.record_ns(*r));
            json!({"rtt_us": h.summary(), "missing": missing})
        }
    };
    println!("{out}");
    Ok(ExitCode::SUCCESS)
}

/// The floor: pong on host b, ping on host a, `count` pings every `interval_ms`.
fn floor(hosts: &Hosts, count: u64, interval_ms: f64) -> Result<Value> {
    let exe = std::env::current_exe().context("cannot find the kairos executable")?;
    let ep = format!("tcp/{ADDR_B}:{FLOOR_PORT}");
    let place = hosts.placement();
    let side = |s: &str, h: usize| -> Result<std::process::Child> {
        let mut c = supervised_command(&exe);
        c.args([
            "net-floor",
            "--side",
            s,
            "--endpoint",
            &ep,
            "--count",
            &count.to_string(),
        ])
        .args(["--interval-ms", &interval_ms.to_string(), "--seconds", "600"]);
        netns::enter(&mut c, &place.netns[h], &place.shm[h])?;
        c.stdout(Stdio::piped()).stderr(Stdio::piped());
        Ok(c.spawn()?)
    };
    let mut pong = side("pong", 1)?;
    let mut pong_out = Output::read(&mut pong);
    let mut ping = match side("ping", 0) {
        Ok(p) => p,
        Err(e) => {
            let _ = pong.kill();
            let _ = pong.wait();
            return Err(e);
        }
    };
    let mut ping_out = Output::read(&mut ping);
    let status = ping.wait()?;
    // SAFETY: signalling our own child.
    unsafe { libc::kill(pong.id() as i32, libc::SIGTERM) };
    let _ = pong.wait();
    let _ = pong_out.take();
    let (out, err) = ping_out.take();
    if !status.success() {
        bail!("the floor's ping failed: {}", err.trim());
    }
    serde_json::from_str(out.trim()).with_context(|| format!("the floor's ping printed {out:?}"))
}

/// `kairos demo --hosts 2 --json` with the predictive trigger (and its periodic baseline).
fn two_host_demo(root: &std::path::Path, id: &str) -> Result<Value> {
    let exe = std::env::current_exe().context("cannot find the kairos executable")?;
    let mut c = supervised_command(&exe);
    c.args([
        "demo",
        "--hosts",
        "2",
        "--json",
        "--critic",
        "pi",
        "--trigger",
        "predictive",
    ])
    .args(["--run-id", id])
    .arg("--root")
    .arg(root)
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let out = c.output()?;
    if !out.status.success() {
        bail!("demo --hosts 2 failed: {}", String::from_utf8_lossy(&out.stderr).trim());
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

fn p(v: &Value) -> Option<Percentiles> {
    serde_json::from_value(v.clone()).ok()
}

/// `kairos bench --hosts 2`.
pub fn run(args: &kairos_bench::BenchArgs) -> Result<ExitCode> {
    crate::net::require("--hosts 2")?;
    netns::check_rights()?;
    let count = args.samples.unwrap_or(if args.quick { 200 } else { 2000 });
    let interval_ms = args.interval_ms.unwrap_or(5.0);
    let id = format!("bh{}", std::process::id());
    let root = default_root();
    kairos_link::root::check_root(&root).map_err(crate::options::link_err)?;
    super::supervisor::catch_signals();
    let floor = {
        let hosts = Hosts::create(&root, &id)?;
        floor(&hosts, count, interval_ms)?
    };
    if let Some(sig) = super::supervisor::interrupted() {
        return Ok(ExitCode::from((128 + sig) as u8));
    }
    let demo = two_host_demo(&root, &format!("{id}d"))?;
    let f50 = p(&floor["rtt_us"]).map_or(f64::NAN, |f| f.p50);
    let side = |r: &Value| {
        let l50 = p(&r["latency_us"]).map_or(f64::NAN, |l| l.p50);
        json!({
            "trigger": r["trigger"],
            "samples": r["samples"],
            "latency_us": r["latency_us"],
            "network": {"messages": r["network"]["messages"], "bytes": r["network"]["bytes"],
                        "wire_bytes": r["network"]["wire_bytes"], "lost": r["network"]["lost"],
                        "latency_us": r["network"]["latency_us"]},
            "ratio_p50": l50 / f50,
            "met": l50 / f50 <= TARGET,
            "lost": r["lost"],
        })
    };
    let (st, pe) = (side(&demo), side(&demo["baseline"]));
    let report = json!({
        "machine": kairos_bench::machine(),
        "floor": {"what": "zenoh ping-pong, 1400 B out, 96 B back, on the veth pair",
                  "count": count, "interval_ms": interval_ms, "rtt_us": floor["rtt_us"], "missing": floor["missing"]},
        "self_triggered": st,
        "periodic": pe,
        "target": format!("loop p50 <= {TARGET}x the floor's p50"),
    });
    if args.json {
        println!("{report}");
    } else {
        print_text(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_text(r: &Value) {
    println!("{}", kairos_bench::machine_line(&r["machine"]));
    let f = &r["floor"];
    println!(
        "floor (zenoh ping-pong on the veth pair, n = {}): p50 {:.1} µs, p99 {:.1} µs, {} missing",
        f["rtt_us"]["count"],
        f["rtt_us"]["p50"].as_f64().unwrap_or(f64::NAN),
        f["rtt_us"]["p99"].as_f64().unwrap_or(f64::NAN),
        f["missing"]
    );
    for k in ["self_triggered", "periodic"] {
        let s = &r[k];
        println!(
            "{:<10} loop p50 {:.1} µs (n = {}), p99 {:.1} µs; {:.2}x the floor ({}); network: {} messages, {} bytes, its share p50 {:.1} µs",
            s["trigger"].as_str().unwrap_or("?"),
            s["latency_us"]["p50"].as_f64().unwrap_or(f64::NAN),
            s["latency_us"]["count"],
            s["latency_us"]["p99"].as_f64().unwrap_or(f64::NAN),
            s["ratio_p50"].as_f64().unwrap_or(f64::NAN),
            if s["met"] == true { "target <= 1.5x met" } else { "target <= 1.5x MISSED" },
            s["network"]["messages"],
            s["network"]["bytes"],
            s["network"]["latency_us"]["p50"].as_f64().unwrap_or(f64::NAN),
        );
    }
}
