//! Run integrity off the happy path: who is in a run (one process per role, one
//! configuration, one demo per run id), signals to the supervisor, stalled and crashed roles,
//! and roots kairos must not touch. Each test has its own run id and root, a hard timeout, and
//! reaps every child; none leaves a file in /dev/shm or its root.

use std::os::unix::fs::PermissionsExt;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{json, kairos, leftovers, root, run_id};

/// Tests that load the CPU with loops run one at a time.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Start `kairos ARGS` (stdout and stderr piped).
fn start(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_kairos"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn kairos")
}

/// Wait for `c` at most `timeout` (then kill it and fail).
fn finish(mut c: Child, timeout: Duration) -> Output {
    let t0 = Instant::now();
    while c.try_wait().expect("try_wait").is_none() {
        if t0.elapsed() > timeout {
            let _ = c.kill();
            let _ = c.wait();
            panic!("kairos did not end within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    c.wait_with_output().expect("output")
}

/// Start `kairos demo --json` on run `id` under `root` with `extra` flags.
fn start_demo(id: &str, root: &str, extra: &[&str]) -> Child {
    let mut a = vec!["demo", "--json", "--run-id", id, "--root", root];
    a.extend_from_slice(extra);
    start(&a)
}

fn signal(c: &Child, sig: i32) {
    // SAFETY: signalling our own child.
    unsafe { libc::kill(c.id() as i32, sig) };
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).trim_end().to_string()
}

/// Pids of the processes whose command line holds `needle`.
fn pids_with(needle: &str) -> Vec<i32> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        if let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) && cmd.contains("kairos") {
                v.push(pid);
            }
        }
    }
    v
}

/// Wait until no process has `needle` in its command line (or fail after `timeout`).
fn all_gone(needle: &str, timeout: Duration) {
    let t0 = Instant::now();
    while !pids_with(needle).is_empty() {
        assert!(
            t0.elapsed() < timeout,
            "processes of {needle} still alive: {:?}",
            pids_with(needle)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn role_args<'a>(id: &'a str, root: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec!["--run-id", id, "--root", root, "--startup-timeout", "5"];
    a.extend_from_slice(extra);
    a
}

#[test]
fn roles_with_different_configurations_are_refused_naming_the_fields() {
    let _s = serial();
    // The controller on another plant; on another run length (the same plant otherwise).
    for (tag, odd, field) in [
        ("cfgp", ["--plant", "pendulum", "--t-end", "3"], "plant"),
        ("cfgt", ["--plant", "crane", "--t-end", "4"], "t_end_s"),
    ] {
        let id = run_id(tag);
        let root = root(&id);
        let root_s = root.to_str().unwrap().to_string();
        let crane = role_args(&id, &root_s, &["--plant", "crane", "--t-end", "3"]);
        let other = role_args(&id, &root_s, &odd);
        let a = start(&[&["actuator"][..], &crane].concat());
        let c = start(&[&["controller"][..], &other].concat());
        let s = start(&[&["sensor"][..], &crane].concat());
        for (who, o) in [("actuator", a), ("controller", c), ("sensor", s)] {
            let o = finish(o, Duration::from_secs(30));
            let e = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{tag} {who}: {e}");
            assert_eq!(e.lines().count(), 1, "{tag} {who}: {e}");
            assert!(
                e.contains("another configuration") && e.contains(field),
                "{tag} {who}: {e}"
            );
        }
        let left = leftovers(&id, &root);
        assert!(left.is_empty(), "{tag}: left {left:?}");
        let _ = std::fs::remove_dir_all(&root);
    }
}

#[test]
fn a_second_controller_on_a_run_is_refused_and_the_run_goes_on() {
    let _s = serial();
    let id = run_id("dup");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let args = role_args(&id, &root_s, &["--clock", "virtual"]);
    let a = start(&[&["actuator"][..], &args].concat());
    let c = start(&[&["controller"][..], &args].concat());
    std::thread::sleep(Duration::from_millis(300));
    let c2 = finish(start(&[&["controller"][..], &args].concat()), Duration::from_secs(20));
    let e = stderr(&c2);
    assert_eq!(c2.status.code(), Some(2), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(
        e.contains("controller") && e.contains("already running") && e.contains("pid"),
        "{e}"
    );
    let s = start(&[&["sensor"][..], &args].concat());
    for o in [a, c, s] {
        let o = finish(o, Duration::from_secs(30));
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(json(&o)["error"].is_null());
    }
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_run_id_is_held_by_one_demo() {
    let _s = serial();
    let id = run_id("excl");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let first = start_demo(&id, &root_s, &["--t-end", "4", "--speed", "2", "--no-baseline"]);
    std::thread::sleep(Duration::from_millis(500));
    let t0 = Instant::now();
    let second = kairos(
        &["demo", "--json", "--run-id", &id, "--root", &root_s, "--no-baseline"],
        Duration::from_secs(20),
    );
    let e = stderr(&second);
    assert_eq!(second.status.code(), Some(2), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(e.contains(&id) && e.contains(&format!("pid {}", first.id())), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(5));
    let o = finish(first, Duration::from_secs(60));
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    assert_eq!(v["status"], "ok");
    assert!(!v["lost"].as_bool().unwrap());
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn run_ids_that_read_as_flags_or_are_empty_start_nothing() {
    for bad in ["", "-x", "--t-end"] {
        for cmd in ["demo", "sensor"] {
            let out = kairos(&[cmd, &format!("--run-id={bad}")], Duration::from_secs(20));
            let e = stderr(&out);
            assert_eq!(out.status.code(), Some(2), "{cmd} '{bad}': {e}");
            assert_eq!(e.lines().count(), 1, "{cmd} '{bad}': {e}");
            assert!(e.contains("--run-id"), "{cmd} '{bad}': {e}");
        }
    }
}

#[test]
fn a_root_too_long_for_the_demo_names_the_run_id_as_given() {
    // The demo's runs are <id>-st and <id>-pe; the message must show what the user typed.
    let root = format!("/tmp/{}", "x".repeat(90));
    let out = kairos(&["demo", "--run-id", "abc", "--root", &root], Duration::from_secs(20));
    let e = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(e.contains("--root") && e.contains("run id 'abc'"), "{e}");
    assert!(!e.contains("abc-st"), "{e}");
    assert!(out.stdout.is_empty());
}

#[test]
fn a_role_whose_loop_never_started_reports_no_loop_cpu_time() {
    // A sensor alone: its peers never come, so its loop never starts. Its loop CPU time is
    // null (it was negative), its whole-process CPU time is still measured.
    let id = run_id("lone");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let out = kairos(
        &["sensor", "--run-id", &id, "--root", &root_s, "--startup-timeout", "0.3"],
        Duration::from_secs(30),
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let r = json(&out);
    assert!(r["error"].is_string(), "{r}");
    assert!(r["cpu_s"].is_null(), "{r}");
    assert!(r["cpu_total_s"].as_f64().is_some_and(|c| c > 0.0), "{r}");
    assert_eq!(r["sample_sent"], 0, "{r}");
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_signal_to_the_demo_stops_its_roles_and_reports_interrupted() {
    let _s = serial();
    for (k, sig) in [libc::SIGTERM, libc::SIGINT, libc::SIGHUP].into_iter().enumerate() {
        let id = run_id(&format!("sig{k}"));
        let root = root(&id);
        let root_s = root.to_str().unwrap().to_string();
        let d = start_demo(&id, &root_s, &["--t-end", "30", "--speed", "1"]);
        std::thread::sleep(Duration::from_millis(1500));
        let t0 = Instant::now();
        signal(&d, sig);
        let o = finish(d, Duration::from_secs(20));
        assert!(t0.elapsed() < Duration::from_secs(5), "took {:?}", t0.elapsed());
        assert_eq!(o.status.code(), Some(128 + sig), "{}", stderr(&o));
        let v = json(&o);
        assert_eq!(v["status"], "interrupted", "{v}");
        assert!(v["baseline"].is_null(), "the baseline does not start after a signal");
        assert!(
            v["samples"].as_u64().unwrap() > 0,
            "the roles' reports were collected: {v}"
        );
        // Each role stopped on the forwarded SIGTERM and printed its own report (none was
        // SIGKILLed after the grace period, none reported from a checkpoint).
        let errors: Vec<&str> = v["errors"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|e| e.as_str())
            .collect();
        for role in ["sensor", "controller", "actuator"] {
            assert!(
                errors
                    .iter()
                    .any(|e| e.starts_with(role) && e.contains("terminated by a signal")),
                "{role} did not stop on its own: {errors:?}"
            );
            assert!(!v["layout"][role].as_str().unwrap_or("died").contains("died"), "{v}");
        }
        assert!(
            !errors
                .iter()
                .any(|e| e.contains("printed no report") || e.contains("exited with")),
            "{errors:?}"
        );
        all_gone(&id, Duration::from_secs(5));
        assert!(leftovers(&id, &root).is_empty(), "{:?}", leftovers(&id, &root));
        let _ = std::fs::remove_dir_all(&root);
    }
}

#[test]
fn a_killed_supervisor_takes_its_roles_and_their_files_with_it() {
    let _s = serial();
    let id = run_id("orph");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let d = start_demo(&id, &root_s, &["--t-end", "30", "--speed", "1"]);
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(pids_with(&format!("{id}-st")).len(), 3, "three roles run");
    signal(&d, libc::SIGKILL);
    let _ = finish(d, Duration::from_secs(5));
    // Within one interval (≤ 2 s here) plus the margin.
    all_gone(&id, Duration::from_secs(4));
    let t0 = Instant::now();
    while !leftovers(&id, &root).is_empty() && t0.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // Everything: the run's files and the dead demo's lock on its run id.
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "{left:?}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_stalled_controller_is_recovered_within_an_interval_and_reported() {
    let _s = serial();
    for role in ["controller", "actuator"] {
        let id = run_id(&format!("st{}", &role[..1]));
        let root = root(&id);
        let root_s = root.to_str().unwrap().to_string();
        let d = start_demo(&id, &root_s, &["--t-end", "12", "--speed", "1", "--no-baseline"]);
        std::thread::sleep(Duration::from_millis(2500));
        let pid = pids_with(&format!("{role} --run-id {id}-st"));
        assert_eq!(pid.len(), 1, "{role}: {pid:?}");
        // SAFETY: stopping and continuing a process of this test.
        unsafe { libc::kill(pid[0], libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(1500));
        unsafe { libc::kill(pid[0], libc::SIGCONT) };
        let o = finish(d, Duration::from_secs(60));
        assert!(o.status.success(), "{role}: {}", stderr(&o));
        let v = json(&o);
        assert_eq!(v["status"], "ok", "{role}: {v}");
        assert_eq!(v["lost"], false, "{role}: {}", v["messages"]);
        let stall = v["faults"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["what"] == format!("stall-{role}"))
            .unwrap_or_else(|| panic!("{role}: no stall in {}", v["faults"]));
        let dur = stall["duration_s"].as_f64().unwrap();
        assert!((1.2..2.5).contains(&dur), "{role}: stall of {dur} s");
        // The backlog was answered by its newest message, the rest counted as skipped.
        let svc = if role == "controller" { "sample" } else { "command" };
        let skipped = v["messages"][svc]["skipped"].as_u64().unwrap();
        assert!(skipped >= 1, "{role}: {}", v["messages"]);
        let safe = v["safe_events"].as_array().unwrap();
        if role == "controller" {
            // The plant was safe while the commands were late.
            assert!(safe.iter().any(|e| e["why"] == "deadline"), "{role}: {safe:?}");
        }
        assert!(
            safe.iter().all(|e| e["until_s"].is_number()),
            "{role}: still safe at the end: {safe:?}"
        );
        let x = v["final_state"].as_array().unwrap();
        let n = x.iter().map(|a| a.as_f64().unwrap().powi(2)).sum::<f64>().sqrt();
        assert!(n < 0.05, "{role}: final state {x:?}");
        assert!(leftovers(&id, &root).is_empty());
        let _ = std::fs::remove_dir_all(&root);
    }
}

#[test]
fn a_role_killed_from_outside_is_reported_as_a_crash() {
    let _s = serial();
    let id = run_id("crash");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let d = start_demo(
        &id,
        &root_s,
        &[
            "--t-end",
            "10",
            "--speed",
            "1",
            "--no-baseline",
            "--restart",
            "on-failure",
        ],
    );
    std::thread::sleep(Duration::from_millis(2500));
    let pid = pids_with(&format!("controller --run-id {id}-st"));
    assert_eq!(pid.len(), 1);
    // SAFETY: killing a process of this test.
    unsafe { libc::kill(pid[0], libc::SIGKILL) };
    let o = finish(d, Duration::from_secs(60));
    let v = json(&o);
    assert_eq!(v["status"], "ok", "{v}");
    let f = &v["faults"][0];
    assert_eq!(f["what"], "crash-controller", "{}", v["faults"]);
    assert_eq!(f["signal"], 9);
    assert!(f["detected_at_s"].as_f64().unwrap() > 1.0);
    assert!(f["restarted_at_s"].as_f64().is_some());
    assert_eq!(v["restarts"], 1);
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn roots_kairos_cannot_or_must_not_use_are_refused_before_anything_starts() {
    let id = run_id("root");
    let base = root(&id);
    std::fs::create_dir_all(&base).unwrap();
    let file = base.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let link = base.join("a-link");
    let _ = std::os::unix::fs::symlink(&base, &link);
    for (bad, want) in [
        (link.to_str().unwrap().to_string(), "symbolic link"),
        (file.to_str().unwrap().to_string(), "not a directory"),
        ("/proc/self".to_string(), "symbolic link"),
        ("/proc/1/fdinfo".to_string(), "cannot"),
    ] {
        for cmd in ["demo", "controller"] {
            let t0 = Instant::now();
            let out = kairos(&[cmd, "--run-id", &id, "--root", &bad], Duration::from_secs(20));
            let e = stderr(&out);
            assert_eq!(out.status.code(), Some(2), "{cmd} {bad}: {e}");
            assert_eq!(e.lines().count(), 1, "{cmd} {bad}: {e}");
            assert!(e.contains("--root") && e.contains(want), "{cmd} {bad}: {e}");
            assert!(t0.elapsed() < Duration::from_secs(5));
        }
    }
    let shm: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(&id))
        .collect();
    assert!(shm.is_empty());
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn an_existing_root_is_neither_changed_nor_removed() {
    let _s = serial();
    let id = run_id("keep");
    let root = root(&id);
    std::fs::create_dir_all(&root).unwrap();
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o755)).unwrap();
    let root_s = root.to_str().unwrap().to_string();
    let out = kairos(
        &[
            "demo", "--json", "--run-id", &id, "--root", &root_s, "--clock", "virtual", "--t-end", "2",
        ],
        Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let md = std::fs::metadata(&root).expect("the root is still there");
    assert_eq!(md.permissions().mode() & 0o777, 0o755, "the root's mode was changed");
    assert_eq!(
        std::fs::read_dir(&root).unwrap().count(),
        0,
        "the run left something in the root"
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn concurrent_demos_with_distinct_ids_all_succeed() {
    let _s = serial();
    let ids: Vec<String> = (0..6).map(|k| run_id(&format!("cc{k}"))).collect();
    let roots: Vec<String> = ids.iter().map(|id| root(id).to_str().unwrap().to_string()).collect();
    let kids: Vec<Child> = ids
        .iter()
        .zip(&roots)
        .map(|(id, r)| start_demo(id, r, &["--clock", "virtual", "--t-end", "3"]))
        .collect();
    for (k, c) in kids.into_iter().enumerate() {
        let o = finish(c, Duration::from_secs(120));
        assert!(o.status.success(), "demo {k}: {}", stderr(&o));
        let v = json(&o);
        assert_eq!(v["matches_sim"], true, "demo {k}");
        assert_eq!(v["baseline"]["matches_sim"], true, "demo {k}");
    }
    for (id, r) in ids.iter().zip(&roots) {
        assert!(leftovers(id, std::path::Path::new(r)).is_empty());
        let _ = std::fs::remove_dir_all(r);
    }
}

#[test]
fn demo_flags_that_conflict_or_cannot_be_honoured_are_refused_before_the_run() {
    let id = run_id("dflags");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let cases: &[(&[&str], &str)] = &[
        (&["--prewake", "--clock", "virtual"], "--prewake"),
        (&["--prewake-budget", "5"], "--prewake"),
        (&["--prewake", "--prewake-budget", "0"], "--prewake-budget"),
        (&["--prewake", "--prewake-budget", "-1"], "--prewake-budget"),
        (&["--prewake", "--prewake-budget", "51"], "--prewake-budget"),
        (&["--prewake", "--prewake-budget", "nan"], "--prewake-budget"),
        (&["--prewake", "--prewake-budget", "x"], "--prewake-budget"),
        (
            &["--fault", "kill-controller@1", "--fault", "kill-controller@1"],
            "--fault",
        ),
        (&["--out", "/proc/self/x"], "--out"),
        (&["--out", "/etc/hostname/sub"], "--out"),
        (&["--grid", "--no-grid"], "--grid"),
    ];
    for (extra, want) in cases {
        let mut a = vec!["demo", "--run-id", &id, "--root", &root_s];
        a.extend_from_slice(extra);
        let t0 = Instant::now();
        let out = kairos(&a, Duration::from_secs(20));
        let e = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {e}");
        assert_eq!(e.lines().count(), 1, "{extra:?}: {e}");
        assert!(e.contains(want), "{extra:?}: {e}");
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{extra:?}: something was started"
        );
        assert!(out.stdout.is_empty());
        assert!(leftovers(&id, &root).is_empty());
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_diverged_demo_exits_3_and_says_so_first() {
    let id = run_id("div");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let args = [
        "demo", "--run-id", &id, "--root", &root_s, "--clock", "virtual", "--critic", "faithful", "--t-end", "5",
    ];
    let out = kairos(&args, Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.lines().next().unwrap_or("").starts_with("DIVERGED"), "{text}");
    let mut j = args.to_vec();
    j.push("--json");
    let out = kairos(&j, Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(3));
    let v = json(&out);
    assert_eq!(v["status"], "diverged");
    assert!(v["diverged_at_s"].as_f64().is_some_and(|t| t > 0.0 && t < 5.0), "{v}");
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}
