//! `kairos bench` in a small quick run: real processes (this crate's `kairos-bench` binary,
//! re-executed for each role), every sample counted, sane percentiles, nothing left behind.
//! Every child runs under the loop's hard timeout (start-up + run + margin, ~30 s here).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use kairos_bench::{bench_json, machine, run_floors, BenchArgs, Floors, Plan, Spawn, Transport};
use serde_json::{Map, Value};

fn spawn() -> Spawn {
    Spawn::new(env!("CARGO_BIN_EXE_kairos-bench"))
}

fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

fn quick_plan(samples: u64) -> Plan {
    Plan::from_args(&BenchArgs {
        quick: true,
        samples: Some(samples),
        interval_ms: Some(1.0),
        dense_samples: Some(0),
        ..BenchArgs::default()
    })
}

#[test]
fn floors_and_uds_count_every_sample_and_leave_nothing() {
    let plan = quick_plan(200);
    assert_eq!(plan.transports, [Transport::Event, Transport::Spin, Transport::Uds]);
    let floors: Floors = run_floors(&plan, &spawn(), false).expect("quick bench runs");
    assert_eq!(floors.runs.len(), 3);
    for f in &floors.runs {
        assert!(f.dense.is_none());
        let r = &f.main;
        let what = f.transport.name();
        let total = r.spec.samples + r.spec.warmup;
        // Nothing lost, nothing reordered: every sample sent reached the actuator.
        assert_eq!(r.sensor.sent, total, "{what}: sensor sent");
        assert_eq!(r.controller.received, total, "{what}: controller received");
        assert_eq!(r.controller.sent, total, "{what}: controller forwarded");
        assert_eq!(r.actuator.received, total, "{what}: actuator received");
        assert_eq!(r.actuator.out_of_order, 0, "{what}: out of order");
        // The warm-up is sent but not counted.
        assert_eq!(r.latency.count, 200, "{what}: latency count");
        let p = r.latency;
        assert!(
            p.p50 > 0.0 && p.p50 <= p.p90 && p.p90 <= p.p99 && p.p99 <= p.max,
            "{what}: {p:?}"
        );
        assert!(p.p999.is_none(), "{what}: p99.9 quoted from {} values", p.count);
        // Every file of the run is gone.
        assert!(r.leftovers.is_empty(), "{what}: left {:?}", r.leftovers);
        assert!(
            shm_files(&r.prefix).is_empty(),
            "{what}: /dev/shm still has {:?}",
            shm_files(&r.prefix)
        );
        assert!(!Path::new(&std::env::temp_dir().join(format!("kairos-bench-{}", r.run_id))).exists());
        if f.transport != Transport::Uds {
            assert!(r.removed > 0, "{what}: iceoryx2 left no files to remove?");
        }
    }
    // Busy-polling is below the event-driven floor on an idle machine, but on 2 cores a
    // concurrent build takes the spinners' time slices (p50 ~1 ms), so only report it.
    let (e, s) = (&floors.runs[0].main.latency, &floors.runs[1].main.latency);
    eprintln!(
        "p50: event {:.1} µs, spin {:.1} µs, uds {:.1} µs",
        e.p50, s.p50, floors.runs[2].main.latency.p50
    );

    let v = bench_json(machine(), &plan, &floors, Map::new());
    assert!(v["machine"]["cpu"].is_string() && v["machine"]["cores"].as_u64().unwrap() >= 1);
    assert!(v["machine"]["kernel"].is_string());
    for lat in [
        &v["floor"]["event"]["latency_us"],
        &v["floor"]["spin"]["latency_us"],
        &v["uds"]["latency_us"],
    ] {
        for k in ["count", "p50", "p90", "p99", "max"] {
            assert!(lat[k].is_number(), "{k} in {lat}");
        }
        assert!(lat["p999"].is_null());
    }
    assert_eq!(v["modes"], Value::Object(Map::new()));
}

#[test]
fn cli_json_has_the_spec_keys() {
    let out = Command::new(env!("CARGO_BIN_EXE_kairos-bench"))
        .args([
            "bench",
            "--json",
            "--samples",
            "50",
            "--interval-ms",
            "1",
            "--dense-samples",
            "0",
        ])
        .args(["--transports", "event,uds"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    assert_eq!(v["floor"]["event"]["latency_us"]["count"], 50);
    assert!(v["floor"].get("spin").is_none());
    assert_eq!(v["uds"]["latency_us"]["count"], 50);
    assert_eq!(v["floor"]["event"]["messages"]["command"]["received"], 60);
    assert!(v["modes"].as_object().unwrap().is_empty());
}

#[test]
fn bad_flags_and_failed_roles_are_errors() {
    let out = Command::new(env!("CARGO_BIN_EXE_kairos-bench"))
        .args(["--interval-ms", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    // A binary that is no kairos: every role fails at once and the run says so (instead of
    // waiting for its hard timeout).
    let plan = quick_plan(10);
    let e = run_floors(&plan, &Spawn::new("/bin/false"), false).unwrap_err();
    assert!(format!("{e:#}").contains("exited with"), "{e:#}");
}

#[test]
fn hung_roles_are_killed_at_the_hard_timeout() {
    // Roles that never report: the run kills them at its hard timeout and says so.
    let hang = Spawn {
        exe: "/bin/sh".into(),
        args: vec!["-c".into(), "exec sleep 600".into(), "sh".into()],
        timeout: Some(Duration::from_millis(500)),
    };
    let t0 = Instant::now();
    let e = run_floors(&quick_plan(10), &hang, false).unwrap_err();
    assert!(format!("{e:#}").contains("hard timeout"), "{e:#}");
    assert!(t0.elapsed() < Duration::from_secs(10), "took {:?}", t0.elapsed());
}
