//! End-to-end tests of the three-process loop (`kairos demo`). Each test has its own run id
//! (iceoryx2 prefix) and root path, a hard timeout that kills its process group, and checks
//! that no file of the run is left in /dev/shm or its root.

mod common;

use std::time::Duration;

use common::{json, kairos, root, run_id};
use serde_json::Value;

fn demo(tag: &str, extra: &[&str], timeout_s: u64) -> Value {
    common::demo(tag, extra, Duration::from_secs(timeout_s))
}

fn sim(args: &[&str]) -> Value {
    let mut a = vec!["sim", "--json"];
    a.extend_from_slice(args);
    let out = kairos(&a, Duration::from_secs(60));
    assert!(out.status.success());
    json(&out)
}

fn assert_counts(r: &Value) {
    let samples = r["samples"].as_u64().unwrap();
    for svc in ["sample", "command", "schedule"] {
        let m = &r["messages"][svc];
        assert_eq!(m["sent"], m["received"], "{svc}: sent != received in {r}");
        assert_eq!(m["sent"].as_u64().unwrap(), samples, "{svc} count != samples");
    }
    assert_eq!(r["lost"], false);
    assert!(r["errors"].as_array().unwrap().is_empty(), "errors: {}", r["errors"]);
}

#[test]
fn virtual_clock_demo_is_the_simulator_distributed() {
    let r = demo("virt", &["--clock", "virtual"], 120);
    assert_eq!(r["trigger"], "paper");
    assert_counts(&r);
    assert_eq!(
        r["sensor_wakeups"], r["samples"],
        "a self-triggered sensor wakes once per sample"
    );
    let s = sim(&[]);
    assert_eq!(r["samples"], s["samples"]);
    assert_eq!(
        r["trajectory_hash"], s["trajectory_hash"],
        "virtual demo must be bit-identical to sim"
    );
    assert_eq!(r["cost"], s["cost"]);
    let b = &r["baseline"];
    assert_eq!(b["samples"], 1000);
    assert_counts(b);
    assert_eq!(b["trajectory_hash"], sim(&["--trigger", "periodic"])["trajectory_hash"]);
    // Virtual time has no wake jitter, and without --prewake there is no pre-wake report.
    for run in [&r, b] {
        assert!(run["wake_jitter_us"].is_null(), "{}", run["wake_jitter_us"]);
        assert!(run["prewake"].is_null(), "{}", run["prewake"]);
        assert!(run["tail"].is_null(), "virtual time has no tail: {}", run["tail"]);
        assert!(
            run["cpu_s"]["sensor"].as_f64().is_some_and(|c| c >= 0.0),
            "{}",
            run["cpu_s"]
        );
    }
}

#[test]
fn predictive_and_event_run_through_the_same_path() {
    for trig in ["predictive", "event"] {
        let r = demo(
            trig,
            &[
                "--clock",
                "virtual",
                "--trigger",
                trig,
                "--critic",
                "pi",
                "--t-end",
                "20",
            ],
            120,
        );
        assert_eq!(r["trigger"], trig);
        assert_counts(&r);
        let s = sim(&["--trigger", trig, "--critic", "pi", "--t-end", "20"]);
        assert_eq!(
            r["trajectory_hash"], s["trajectory_hash"],
            "{trig}: virtual demo != sim"
        );
        let wake = r["sensor_wakeups"].as_u64().unwrap();
        let samples = r["samples"].as_u64().unwrap();
        if trig == "event" {
            // The event-triggered sensor looks every 1 ms: that is the cost self-triggering avoids.
            assert!(
                wake >= 10 * samples,
                "event sensor woke {wake} times for {samples} samples"
            );
        } else {
            assert_eq!(wake, samples);
        }
    }
}

#[test]
fn realtime_short_run_counts_latency_and_leaves_nothing() {
    let r = demo("rt", &["--t-end", "3", "--speed", "6"], 120);
    assert_counts(&r);
    let applied = r["commands_applied"].as_u64().unwrap();
    assert_eq!(r["latency_us"]["count"].as_u64().unwrap(), applied);
    assert_eq!(applied, r["samples"].as_u64().unwrap());
    assert!(r["latency_us"]["p50"].as_f64().unwrap() > 0.0);
    assert!(r["latency_us"]["p50"].as_f64() <= r["latency_us"]["max"].as_f64());
    let b = &r["baseline"];
    assert_counts(b);
    assert_eq!(b["samples"], 60);
    assert_eq!(b["latency_us"]["count"], b["commands_applied"]);
    // Realtime: the sensor's wake-ups are measured against their deadlines.
    assert!(
        r["wake_jitter_us"]["count"].as_u64().is_some_and(|n| n >= applied),
        "{}",
        r["wake_jitter_us"]
    );
    assert!(r["prewake"].is_null(), "{}", r["prewake"]);
}

/// Schedule-aware wake-up: every party sleeps to just before its message is due and spins
/// for it; the controller computes each critic update before its sample arrives.
#[test]
fn prewake_run_accounts_for_every_wait_and_prepares_every_update() {
    // Speed 2: a wall interval of 25 ms or more, so a loaded CI machine does not make the
    // sensor fall back to its heartbeat (a sample at an unscheduled instant).
    let r = demo("pw", &["--t-end", "3", "--speed", "2", "--prewake", "--pin"], 120);
    // The layout --pin documents, for the CPUs of this process's affinity mask (what --pin
    // reads; a cgroup quota does not count).
    let cpus = kairos_link::clock::allowed_cpus().len();
    let l = &r["layout"];
    let cpu = |role: &str| l[role].as_str().unwrap().split(',').next().unwrap().to_string();
    match cpus {
        _ if l.to_string().contains("refused") => eprintln!("pinning refused here: {l}"),
        1 => assert!(l["sensor"].as_str().unwrap().starts_with("unpinned"), "{l}"),
        2 => {
            assert_eq!(cpu("sensor"), cpu("controller"), "{l}");
            assert_ne!(cpu("controller"), cpu("actuator"), "{l}");
        }
        _ => {
            assert_ne!(cpu("sensor"), cpu("controller"), "{l}");
            assert_ne!(cpu("controller"), cpu("actuator"), "{l}");
            assert_ne!(cpu("sensor"), cpu("actuator"), "{l}");
        }
    }
    for run in [&r, &r["baseline"]] {
        assert_counts(run);
        let samples = run["samples"].as_u64().unwrap();
        assert_eq!(run["commands_applied"].as_u64().unwrap(), samples);
        // Every update after the first sample was computed ahead, bit-identical (core tests).
        assert_eq!(run["critic_prepared"].as_u64().unwrap(), samples - 1, "{run}");
        for role in ["sensor", "controller", "actuator"] {
            let p = &run["prewake"][role];
            let (waits, hits, late, misses) = (
                p["waits"].as_u64().unwrap(),
                p["hits"].as_u64().unwrap(),
                p["late_wakes"].as_u64().unwrap(),
                p["misses"].as_u64().unwrap(),
            );
            // One pre-wake per scheduled message after the first, each ending one way. The
            // sensor's are its own deadlines; a consumer skips one when two messages come in
            // one drain or it is in its safe state (a host stall), so it may wait fewer times.
            if role == "sensor" {
                assert_eq!(waits, samples - 1, "{role}: {p}");
            } else {
                assert!(waits < samples && waits * 10 >= (samples - 1) * 9, "{role}: {p}");
            }
            assert_eq!(hits + late + misses, waits, "{role}: {p}");
            let m = p["margin_us"].as_f64().unwrap();
            assert!(m > 0.0 && m <= 1000.0, "{role}: margin {m} µs");
        }
        // The sensor cannot miss its own clock.
        assert_eq!(run["prewake"]["sensor"]["misses"], 0);
        assert_tail(run);
    }
}

/// The tail's anatomy (actuator/src/tail.rs) accounts for every applied command once, by the
/// worse of its two waits, and agrees with each consumer's own pre-wake counts.
fn assert_tail(run: &Value) {
    let t = &run["tail"];
    let n = |v: &Value| v.as_u64().unwrap_or_else(|| panic!("not a count: {v} in {t}"));
    let cycles = n(&t["cycles"]);
    assert_eq!(cycles, n(&run["commands_applied"]), "{t}");
    let kinds = ["event", "caught", "late", "fell_back"];
    let count = |k: &str| n(&t[k]["count"]);
    assert_eq!(kinds.iter().map(|k| count(k)).sum::<u64>(), cycles, "{t}");
    for role in ["controller", "actuator"] {
        let w = &t[role];
        assert_eq!(kinds.iter().map(|k| n(&w[k])).sum::<u64>(), cycles, "{role}: {t}");
        // Every message a spin caught was answered (nothing was lost: assert_counts).
        assert_eq!(n(&w["caught"]), n(&run["prewake"][role]["hits"]), "{role}: {t}");
        assert!(n(&w["fell_back"]) <= n(&run["prewake"][role]["misses"]), "{role}: {t}");
        // Only the first message is awaited without a deadline.
        assert!(n(&w["event"]) <= 1, "{role}: {t}");
    }
    // A cycle is caught only when both waits were; it fell back when either did.
    let (c, a) = (&t["controller"], &t["actuator"]);
    assert!(count("caught") <= n(&c["caught"]).min(n(&a["caught"])), "{t}");
    let fb = count("fell_back");
    assert!(fb >= n(&c["fell_back"]).max(n(&a["fell_back"])), "{t}");
    assert!(fb <= n(&c["fell_back"]) + n(&a["fell_back"]), "{t}");
    for k in kinds {
        let l = &t[k]["latency_us"];
        assert_eq!(l.is_null(), count(k) == 0, "{k}: {t}");
        if !l.is_null() {
            assert_eq!(n(&l["count"]), count(k), "{k}: {t}");
            assert!(l["max"].as_f64().unwrap() <= run["latency_us"]["max"].as_f64().unwrap() + 1.0);
        }
        assert!(t[k].get("buckets").is_none(), "buckets go to --out only: {t}");
    }
    let deadline = run["safe_events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["why"] == "deadline")
        .count();
    assert_eq!(n(&t["deadline_misses"]), deadline as u64, "{t}");
}

#[test]
fn two_demos_at_once_give_two_correct_reports() {
    let a = std::thread::spawn(|| demo("twoa", &["--clock", "virtual"], 120));
    let b = std::thread::spawn(|| {
        demo(
            "twob",
            &["--clock", "virtual", "--trigger", "predictive", "--critic", "pi"],
            120,
        )
    });
    let (a, b) = (a.join().unwrap(), b.join().unwrap());
    assert_counts(&a);
    assert_counts(&b);
    assert_ne!(a["run_id"], b["run_id"]);
    assert_eq!(a["trajectory_hash"], sim(&[])["trajectory_hash"]);
    assert_eq!(
        b["trajectory_hash"],
        sim(&["--trigger", "predictive", "--critic", "pi"])["trajectory_hash"]
    );
}

#[test]
fn roles_started_by_hand_run_the_loop_and_the_last_one_cleans_up() {
    let id = run_id("hand");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let handles: Vec<_> = ["actuator", "controller", "sensor"]
        .into_iter()
        .map(|role| {
            let (id, root_s) = (id.clone(), root_s.clone());
            std::thread::spawn(move || {
                let args = [
                    role, "--run-id", &id, "--root", &root_s, "--clock", "virtual", "--t-end", "5",
                ];
                (role, kairos(&args, Duration::from_secs(60)))
            })
        })
        .collect();
    let mut reports = std::collections::HashMap::new();
    for h in handles {
        let (role, out) = h.join().unwrap();
        assert!(out.status.success(), "{role}: {}", String::from_utf8_lossy(&out.stderr));
        reports.insert(role, json(&out));
    }
    let s = &reports["sensor"];
    let c = &reports["controller"];
    let a = &reports["actuator"];
    assert_eq!(s["sample_sent"], c["sample_received"]);
    assert_eq!(c["command_sent"], a["command_received"]);
    assert_eq!(c["samples"], s["sample_sent"]);
    assert_eq!(c["trajectory_hash"], sim(&["--t-end", "5"])["trajectory_hash"]);
    // No jitter in virtual time (the sensor wakes at ticks): null, as in the demo's report
    // (it was a count of 1, the first wake's).
    assert!(s["wake_jitter_us"].is_null(), "{}", s["wake_jitter_us"]);
    // Nothing of the run is left: no supervisor, so the last role to leave cleaned up.
    let prefix = format!("kairos_{id}_");
    let shm: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .collect();
    assert!(shm.is_empty(), "left in /dev/shm: {shm:?}");
    assert!(!root.exists() || std::fs::read_dir(&root).unwrap().next().is_none());
    let _ = std::fs::remove_dir_all(&root);
}
