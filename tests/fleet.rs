//! `kairos fleet` (src/fleet/): N loops served by K controller processes. Each test has its own
//! run id and root, a hard timeout that kills its process group, and checks that no process
//! and no file of any loop is left.

mod common;

use std::time::{Duration, Instant};

use common::{json, kairos, leftovers, root, run_id, Group};
use serde_json::Value;

/// Timing-sensitive tests (many processes on two cores) run one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// `kairos fleet --json ARGS` under a fresh id and root; succeeded, nothing left.
fn fleet(tag: &str, extra: &[&str]) -> Value {
    common::run_json("fleet", tag, extra, Duration::from_secs(180))
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// Every lossless service of every loop: sent = received.
fn counts_match(r: &Value) {
    for l in r["per_loop"].as_array().unwrap() {
        for svc in ["sample", "command", "schedule"] {
            let m = &l["messages"][svc];
            assert_eq!(m["sent"], m["received"], "loop {} {svc}: {m}", l["loop"]);
        }
        assert_eq!(
            u(&l["messages"]["command"]["sent"]),
            u(&l["samples"]),
            "loop {}",
            l["loop"]
        );
    }
}

#[test]
fn a_virtual_fleet_of_four_is_four_simulations() {
    let _s = serial();
    let r = fleet("fv", &["--loops", "4", "--clock", "virtual", "--seed", "7"]);
    assert_eq!(r["loops"], 4);
    assert_eq!(r["status"], "ok");
    counts_match(&r);
    let loops = r["per_loop"].as_array().unwrap();
    // The loops start apart (from --seed) …
    assert_ne!(loops[1]["x0"], loops[2]["x0"]);
    let mut total = 0;
    for l in loops {
        // … and each is `kairos sim` from its own x0, bit for bit: run it here, not only the
        // report's own comparison.
        let x0: Vec<String> = l["x0"].as_array().unwrap().iter().map(|v| v.to_string()).collect();
        let x0 = x0.join(",");
        let sim = json(&kairos(&["sim", "--json", "--x0", &x0], Duration::from_secs(60)));
        assert_eq!(l["trajectory_hash"], sim["trajectory_hash"], "loop {}", l["loop"]);
        assert_eq!(l["samples"], sim["samples"], "loop {}", l["loop"]);
        assert_eq!(l["matches_sim"], true);
        total += u(&l["samples"]);
    }
    assert_eq!(u(&r["samples"]), total);
    assert_eq!(u(&r["messages"]["sample"]["sent"]), total);
    assert_eq!(r["deadline_misses"], 0);
    // The periodic fleet beside it: one sample per period per loop.
    let b = &r["baseline"];
    assert_eq!(b["trigger"], "periodic");
    let per = (50.0_f64 / 0.05).round() as u64;
    for l in b["per_loop"].as_array().unwrap() {
        assert_eq!(u(&l["samples"]), per, "periodic loop {}", l["loop"]);
    }
    assert_eq!(b["matches_sim"], true);
}

#[test]
fn a_realtime_fleet_on_two_controllers_counts_every_message() {
    let _s = serial();
    let r = fleet(
        "fr",
        &[
            "--loops",
            "6",
            "--controllers",
            "2",
            "--speed",
            "10",
            "--t-end",
            "10",
            "--no-baseline",
        ],
    );
    assert_eq!(r["status"], "ok", "{}", r["errors"]);
    assert_eq!(r["controllers"], 2);
    assert_eq!(r["controller_busy_each"].as_array().unwrap().len(), 2);
    counts_match(&r);
    // The pooled latency is every loop's commands.
    let pooled = u(&r["latency_us"]["count"]);
    let per: u64 = r["per_loop"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| u(&l["latency_us"]["count"]))
        .sum();
    assert_eq!(pooled, per);
    // (A command superseded by a newer one before it was applied has no latency.)
    let cmd = &r["messages"]["command"];
    assert_eq!(pooled, u(&cmd["received"]) - u(&cmd["skipped"]));
    let busy = r["controller_busy"].as_f64().unwrap();
    assert!(busy > 0.0 && busy < 1.0, "busy {busy}");
    assert!(r["baseline"].is_null());
}

/// Bad input: exit 2, one line naming the flag, nothing started, nothing left.
#[test]
fn bad_fleet_flags_exit_2_naming_the_flag() {
    let id = run_id("fbad");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let cases: &[(&[&str], &str)] = &[
        (&["--loops", "0"], "--loops"),
        (&["--loops", "100000"], "more than this system allows"),
        (&["--loops", "4", "--controllers", "0"], "--controllers"),
        (&["--loops", "2", "--controllers", "3"], "--controllers"),
        (&["--loops", "2", "--prewake"], "--prewake"),
        (&["--loops", "2", "--x0", "1,0"], "--x0"),
        (&["--loops", "2", "--max-loops", "5"], "--max-loops"),
        (&["--find-max", "--loops", "2"], "--loops"),
        (&["--find-max", "--max-loops", "0"], "--max-loops"),
        (&["--find-max", "--trigger", "periodic"], "--trigger"),
        (&["--find-max", "--max-p99-ms", "-1"], "--max-p99-ms"),
        (&["--find-max", "--max-p99-ms", "NaN"], "--max-p99-ms"),
        (&["--find-max", "--max-p99-over-alone", "0.5"], "--max-p99-over-alone"),
        (&["--find-max", "--max-p99-over-alone", "NaN"], "--max-p99-over-alone"),
        (&["--find-max", "--max-p99-over-alone", "1e9"], "--max-p99-over-alone"),
        (&["--loops", "2", "--max-p99-over-alone", "3"], "--find-max"),
        (&[], "--loops"),
        (&["--loops", "2", "--speed", "-1"], "--speed"),
        (&["--loops", "abc"], "--loops"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["fleet", "--run-id", &id, "--root", &root_s];
        args.extend_from_slice(extra);
        let out = kairos(&args, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{extra:?}: {err}");
        assert!(err.contains(needle), "{extra:?}: {err}");
        assert!(out.stdout.is_empty(), "{extra:?}");
        let left = leftovers(&id, &root);
        assert!(left.is_empty(), "{extra:?} left {left:?}");
    }
    let _ = std::fs::remove_dir_all(&root);
}

/// The pids of process group `pgid` (field 5 of /proc/PID/stat, after the parenthesised name).
fn group_pids(pgid: i32) -> Vec<i32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse::<i32>().ok())
        .filter(|pid| {
            let st = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
            st.rsplit_once(") ")
                .and_then(|(_, rest)| rest.split(' ').nth(2).map(|g| g == pgid.to_string()))
                .unwrap_or(false)
        })
        .collect()
}

/// Wait until more than `n` processes of the group `pgid` run (the fleet's children are up).
fn wait_for_children(pgid: i32, n: usize, timeout: Duration) {
    let t0 = Instant::now();
    loop {
        let count = group_pids(pgid).len();
        if count > n {
            return;
        }
        assert!(t0.elapsed() < timeout, "only {count} processes came up");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// SIGINT and SIGTERM to `kairos fleet` end every process of every loop: 128 + the signal,
/// a report that says so, no process and no file left.
#[test]
fn a_signal_to_the_fleet_ends_every_loop_and_leaves_nothing() {
    let _s = serial();
    for (tag, sig) in [("fint", libc::SIGINT), ("fterm", libc::SIGTERM)] {
        let id = run_id(tag);
        let root = root(&id);
        let root_s = root.to_str().unwrap().to_string();
        let args = [
            "fleet", "--json", "--loops", "4", "--speed", "1", "--t-end", "60", "--run-id", &id, "--root", &root_s,
        ];
        let g = Group::spawn(&args);
        wait_for_children(g.pid(), 1 + 4 * 2, Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(500));
        g.signal(sig);
        let out = g.wait(Duration::from_secs(30));
        assert_eq!(
            out.status.code(),
            Some(128 + sig),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r = json(&out);
        assert_eq!(r["status"], "interrupted");
        assert!(r["baseline"].is_null(), "no baseline after a signal");
        let left = leftovers(&id, &root);
        assert!(left.is_empty(), "{tag}: files left behind: {left:?}");
        let _ = std::fs::remove_dir_all(&root);
    }
}

/// A second fleet on a live fleet's id is refused (exit 2), the first one untouched.
#[test]
fn a_second_fleet_on_the_same_id_is_refused() {
    let _s = serial();
    let id = run_id("fdup");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let args = [
        "fleet",
        "--json",
        "--loops",
        "2",
        "--speed",
        "5",
        "--t-end",
        "15",
        "--no-baseline",
        "--run-id",
        &id,
        "--root",
        &root_s,
    ];
    let first = Group::spawn(&args);
    wait_for_children(first.pid(), 1 + 2 * 2, Duration::from_secs(30));
    let second = kairos(&args, Duration::from_secs(30));
    assert_eq!(second.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&second.stderr).contains("already running"));
    let out = first.wait(Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r = json(&out);
    assert_eq!(r["status"], "ok");
    counts_match(&r);
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}

/// Pids of the group's processes whose command line contains `needle`.
fn pids_of(pgid: i32, needle: &str) -> Vec<i32> {
    group_pids(pgid)
        .into_iter()
        .filter(|pid| {
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            String::from_utf8_lossy(&cmd).replace('\0', " ").contains(needle)
        })
        .collect()
}

/// A sensor killed mid-run: its loop fails and says so (its actuator goes safe), the other
/// loops run to their end; a controller stopped for 300 ms (SIGSTOP/SIGCONT): deadlines are
/// missed and counted, and every loop recovers.
#[test]
fn a_killed_sensor_fails_its_loop_only_and_a_stalled_controller_recovers() {
    let _s = serial();
    let id = run_id("fkill");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let args = [
        "fleet",
        "--json",
        "--loops",
        "3",
        "--speed",
        "4",
        "--t-end",
        "30",
        "--no-baseline",
        "--run-id",
        &id,
        "--root",
        &root_s,
    ];
    let g = Group::spawn(&args);
    wait_for_children(g.pid(), 1 + 3 * 2, Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(1500));
    let victim = pids_of(g.pid(), &format!("--run-id {id}-s1"))
        .into_iter()
        .find(|&p| {
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
            String::from_utf8_lossy(&cmd).contains("sensor")
        })
        .expect("the sensor of loop 1");
    // SAFETY: a process of our own group.
    unsafe { libc::kill(victim, libc::SIGKILL) };
    std::thread::sleep(Duration::from_millis(1000));
    let ctl = pids_of(g.pid(), "fleet-controller");
    assert_eq!(ctl.len(), 1);
    // SAFETY: as above.
    unsafe { libc::kill(ctl[0], libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: as above.
    unsafe { libc::kill(ctl[0], libc::SIGCONT) };
    let out = g.wait(Duration::from_secs(90));
    assert_eq!(out.status.code(), Some(1), "a failed loop fails the fleet");
    let r = json(&out);
    assert_eq!(r["status"], "failed");
    let errors = r["errors"].to_string();
    assert!(errors.contains("sensor of loop 1"), "{errors}");
    assert!(!errors.contains("loop 0") && !errors.contains("loop 2"), "{errors}");
    let loops = r["per_loop"].as_array().unwrap();
    assert!(u(&loops[1]["deadline_misses"]) >= 1, "the orphaned actuator went safe");
    let x0n = |l: &Value| {
        l["x0"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap().powi(2))
            .sum::<f64>()
            .sqrt()
    };
    for l in [&loops[0], &loops[2]] {
        // The stall made the controller late past the margin: missed and counted, then the
        // loop went on and settled.
        let fin: f64 = l["final_state"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap().powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(fin < 0.02 * x0n(l), "loop {} ended at {}", l["loop"], l["final_state"]);
        for svc in ["sample", "command", "schedule"] {
            let m = &l["messages"][svc];
            assert_eq!(m["sent"], m["received"], "loop {} {svc}", l["loop"]);
        }
    }
    assert!(
        u(&r["deadline_misses"]) > u(&loops[1]["deadline_misses"]),
        "the stall missed deadlines in the other loops too"
    );
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}

/// `kairos fleet --find-max` with a ceiling of 2 loops, 2 s probes at 4×, run `id` under
/// `root`, and `extra`: its report (it must exit 0).
fn small_find_max(id: &str, root: &str, extra: &[&str]) -> Value {
    let mut args = vec![
        "fleet",
        "--find-max",
        "--max-loops",
        "2",
        "--t-end",
        "2",
        "--speed",
        "4",
        "--json",
    ];
    args.extend_from_slice(&["--run-id", id, "--root", root]);
    args.extend_from_slice(extra);
    let out = kairos(&args, Duration::from_secs(120));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    json(&out)
}

/// `--find-max` under a small ceiling: the answer is the largest probe that held, every held
/// probe met the bounds, and a probe that did not hold says why.
#[test]
fn find_max_reports_the_largest_fleet_that_held() {
    let _s = serial();
    let id = run_id("fmax");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let dir = root.join("out");
    let dir_s = dir.to_str().unwrap().to_string();
    let r = small_find_max(&id, &root_s, &["--out", &dir_s]);
    assert_eq!(r["ceiling"][0], 2);
    let probes = r["probes"].as_array().unwrap();
    for (trigger, key) in [("paper", "self_triggered"), ("periodic", "periodic")] {
        let mine: Vec<&Value> = probes.iter().filter(|p| p["trigger"] == trigger).collect();
        assert_eq!(mine[0]["loops"], 1, "{trigger} starts at one loop");
        let best = mine
            .iter()
            .filter(|p| p["held"] == true)
            .map(|p| u(&p["loops"]))
            .max()
            .unwrap_or(0);
        assert_eq!(u(&r["max_loops"][key]), best, "{trigger}");
        for p in &mine {
            match p["held"].as_bool().unwrap() {
                true => {
                    assert_eq!(p["deadline_misses"], 0);
                    assert!(p["p99_us"].as_f64().unwrap() <= 2000.0, "{p}");
                    assert!(p["why"].is_null());
                }
                false => assert!(p["why"].is_string()),
            }
        }
    }
    assert_eq!(r["bound"]["kind"], "absolute");
    assert_eq!(r["bound"]["max_p99_us"][0], 2000.0);
    // The figure's input is there.
    let saved: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("find_max.json")).unwrap()).unwrap();
    assert_eq!(saved["max_loops"], r["max_loops"]);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(leftovers(&id, &root).is_empty(), "{:?}", leftovers(&id, &root));
    let _ = std::fs::remove_dir_all(&root);
}

/// `--find-max --max-p99-over-alone K`: each search's bound is K × the p99 of its own first
/// probe, one loop alone, in the same run; every probe that held is within it.
#[test]
fn find_max_relative_to_one_loop_alone_takes_its_bound_from_the_first_probe() {
    let _s = serial();
    let id = run_id("frel");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let r = small_find_max(&id, &root_s, &["--max-p99-over-alone", "50"]);
    let b = &r["bound"];
    assert_eq!(b["kind"], "relative", "{r}");
    assert_eq!(b["multiple"], 50.0);
    let probes = r["probes"].as_array().unwrap();
    for (i, trigger) in ["paper", "periodic"].iter().enumerate() {
        let mine: Vec<&Value> = probes.iter().filter(|p| p["trigger"] == *trigger).collect();
        assert_eq!(mine[0]["loops"], 1, "{trigger}");
        if mine[0]["held"] != true {
            assert!(b["alone_p99_us"][i].is_null(), "{r}");
            continue;
        }
        let alone = mine[0]["p99_us"].as_f64().unwrap();
        assert_eq!(b["alone_p99_us"][i].as_f64(), Some(alone), "{r}");
        let bound = b["max_p99_us"][i].as_f64().unwrap();
        assert!((bound - 50.0 * alone).abs() < 1e-9 * bound, "{r}");
        for p in mine.iter().filter(|p| p["held"] == true) {
            assert!(p["p99_us"].as_f64().unwrap() <= bound, "{p}");
        }
    }
    assert!(leftovers(&id, &root).is_empty(), "{:?}", leftovers(&id, &root));
    let _ = std::fs::remove_dir_all(&root);
}
