//! `demo --out DIR`: the three-process loop writes the traces `sim --out` writes (trace.csv,
//! samples.csv, report.json and the periodic baseline's periodic_*), and with the virtual
//! clock they are the very same bytes. Each demo has its own run id and root, a hard
//! timeout, and leaves nothing behind (tests/common).

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

/// The files of `sim --out` (the baseline's too).
const FILES: [&str; 6] = [
    "trace.csv",
    "samples.csv",
    "report.json",
    "periodic_trace.csv",
    "periodic_samples.csv",
    "periodic_report.json",
];

/// A fresh directory of this test's own.
fn temp(tag: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("kairos-demo-out-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    p
}

/// `kairos sim --out DIR FLAGS`.
fn sim_out(dir: &Path, flags: &[&str]) {
    let mut args = vec!["sim", "--out", dir.to_str().unwrap()];
    args.extend_from_slice(flags);
    let out = common::kairos(&args, Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// `kairos demo --out DIR FLAGS` under a fresh run id and root; its report.
fn demo_out(tag: &str, dir: &Path, flags: &[&str]) -> serde_json::Value {
    let mut args = vec!["--out", dir.to_str().unwrap()];
    args.extend_from_slice(flags);
    common::demo(tag, &args, Duration::from_secs(90))
}

fn read(dir: &Path, f: &str) -> String {
    std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

#[test]
fn a_virtual_demo_writes_the_very_traces_sim_writes() {
    for (tag, flags) in [
        ("paper", vec!["--t-end", "5"]),
        (
            "guard",
            vec![
                "--t-end",
                "5",
                "--critic",
                "pi",
                "--trigger",
                "guarded",
                "--noise",
                "0.01",
                "--push",
                "2:0.5,0",
            ],
        ),
        ("event", vec!["--t-end", "3", "--critic", "pi", "--trigger", "event"]),
        (
            "irl",
            vec![
                "--t-end",
                "5",
                "--critic",
                "irl",
                "--trigger",
                "predictive",
                "--world",
                "pendulum:mass*1.2",
            ],
        ),
    ] {
        let (s, d) = (temp(&format!("s{tag}")), temp(&format!("d{tag}")));
        sim_out(&s, &flags);
        let mut demo_flags = vec!["--clock", "virtual"];
        demo_flags.extend_from_slice(&flags);
        let v = demo_out(&format!("o{tag}"), &d, &demo_flags);
        assert_eq!(v["matches_sim"], true, "{tag}: {v}");
        // The last role to leave still cleans up after itself (keeping only the trace files,
        // which the demo takes): the demo's cleanup finds nothing else, as without --out.
        assert_eq!(v["shm_files_removed"], 0, "{tag}");
        assert_eq!(v["baseline"]["shm_files_removed"], 0, "{tag}");
        for f in FILES {
            assert!(read(&s, f) == read(&d, f), "{tag}: {f} differs from sim --out's");
        }
        // The demo's own files are there too.
        for f in ["demo.json", "latency_st.csv", "latency_pe.csv"] {
            assert!(d.join(f).is_file(), "{tag}: no {f}");
        }
        let rows = read(&d, "trace.csv").lines().count();
        assert!(rows > 100, "{tag}: a row every 10 ms, got {rows} lines");
        let _ = std::fs::remove_dir_all(&s);
        let _ = std::fs::remove_dir_all(&d);
    }
}

#[test]
fn a_realtime_demo_writes_traces_that_plot_draws_like_a_simulated_run() {
    let d = temp("rt");
    let v = demo_out("ort", &d, &["--t-end", "3", "--speed", "3"]);
    let samples = read(&d, "samples.csv");
    assert_eq!(samples.lines().next(), Some("t_s,x1,x2,u1,interval_s,w1,w2,w3"));
    assert_eq!(
        (samples.lines().count() - 1) as u64,
        v["samples"].as_u64().unwrap(),
        "one row per sample"
    );
    let trace = read(&d, "trace.csv");
    assert_eq!(trace.lines().next(), Some("t_s,x1,x2,u1"));
    let last_t: f64 = trace
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((last_t - 3.0).abs() < 1e-9, "the trace reaches t_end: {last_t}");
    let report: serde_json::Value = serde_json::from_str(&read(&d, "report.json")).unwrap();
    assert_eq!(report["samples"], v["samples"]);
    assert_eq!(report["cost"], v["cost"]);
    assert_eq!(report["trigger"], "paper");
    let base: serde_json::Value = serde_json::from_str(&read(&d, "periodic_report.json")).unwrap();
    assert_eq!(base["trigger"], "periodic");
    assert_eq!(base["samples"], v["baseline"]["samples"]);
    // Each applied command's cycle, all awaited on the event without --prewake.
    for (file, run) in [("cycles.csv", &v), ("periodic_cycles.csv", &v["baseline"])] {
        let cycles = read(&d, file);
        let mut lines = cycles.lines();
        assert_eq!(
            lines.next(),
            Some("seq,t_sample_ns,t_command_ns,t_apply_ns,latency_us,controller,actuator,kind")
        );
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len() as u64, run["commands_applied"].as_u64().unwrap(), "{file}");
        assert!(rows.iter().all(|r| r.ends_with(",event,event,event")), "{file}");
    }
    let out = common::kairos(&["plot", d.to_str().unwrap(), "--json"], Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let figs = common::json(&out)["figures"].clone();
    assert_eq!(
        figs,
        serde_json::json!(["weights", "states", "control", "samples", "intervals", "latency"])
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// With --prewake, cycles.csv and latency_kinds.csv give the tail's anatomy cycle by cycle
/// and bin by bin, each agreeing with the report's counts; `kairos plot` stacks the kinds.
#[test]
fn a_prewake_demo_writes_its_cycles_and_plot_stacks_their_kinds() {
    let d = temp("pw");
    let v = demo_out(
        "opw",
        &d,
        &["--t-end", "3", "--speed", "2", "--prewake", "--no-baseline"],
    );
    let t = &v["tail"];
    let kinds = ["event", "caught", "late", "fell_back"];
    let cycles = read(&d, "cycles.csv");
    let rows: Vec<Vec<&str>> = cycles.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len() as u64, t["cycles"].as_u64().unwrap());
    for k in kinds {
        let n = rows.iter().filter(|r| r[7] == k).count() as u64;
        assert_eq!(n, t[k]["count"].as_u64().unwrap(), "{k}: {t}");
        // The cycle's kind is the worse of its two waits.
        for r in rows.iter().filter(|r| r[7] == k) {
            let rank = |s: &str| kinds.iter().position(|x| *x == s).unwrap();
            assert_eq!(rank(r[5]).max(rank(r[6])), rank(k), "{r:?}");
        }
    }
    // Stamps in order, latency = apply − sample.
    for r in &rows {
        let ns = |i: usize| r[i].parse::<u64>().unwrap();
        assert!(ns(1) <= ns(2) && ns(2) <= ns(3), "{r:?}");
        let us: f64 = r[4].parse().unwrap();
        assert!((us - (ns(3) - ns(1)) as f64 / 1e3).abs() < 0.01, "{r:?}");
    }
    let hist = read(&d, "latency_kinds.csv");
    assert_eq!(hist.lines().next(), Some("latency_ns,event,caught,late,fell_back"));
    for (i, k) in kinds.iter().enumerate() {
        let sum: u64 = hist
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(i + 1).unwrap().parse::<u64>().unwrap())
            .sum();
        assert_eq!(sum, t[k]["count"].as_u64().unwrap(), "{k}");
    }
    let out = common::kairos(&["plot", d.to_str().unwrap(), "--json"], Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let figs = common::json(&out)["figures"].clone();
    assert!(
        figs.as_array().unwrap().contains(&serde_json::json!("latency_kinds")),
        "{figs}"
    );
    assert!(d.join("latency_kinds.png").is_file() && d.join("latency_kinds.svg").is_file());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_demo_without_baseline_writes_no_periodic_traces() {
    let d = temp("nobase");
    demo_out("onb", &d, &["--clock", "virtual", "--t-end", "2", "--no-baseline"]);
    assert!(d.join("trace.csv").is_file() && d.join("samples.csv").is_file());
    assert!(!d.join("periodic_samples.csv").exists());
    let _ = std::fs::remove_dir_all(&d);
}
