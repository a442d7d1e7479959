//! The external world (docs/world.md): a world process steps the plant, the actuator keeps
//! everything else. The world here is examples/world.rs (an RK4 world, so a virtual run through
//! it must be the simulator's, sample for sample), and each of the protocol's bad cases: a
//! world that never comes, one of other dimensions, one that publishes NaN once, one killed,
//! one stopped for a second, two on one run, and the bad flags. Every command runs the real
//! binary under a hard timeout in its own process group, with its own run id and root.

mod common;

use std::path::Path;
use std::time::Duration;

use common::{json, kairos, leftovers, refused, root, run_id, run_json, Group};
use serde_json::Value;

const T: Duration = Duration::from_secs(120);

/// The example world's binary (cargo builds the examples with the tests).
fn world_bin() -> String {
    let exe = Path::new(env!("CARGO_BIN_EXE_kairos"));
    let w = exe.parent().unwrap().join("examples/world");
    assert!(
        w.exists(),
        "{} not built (cargo build --release --example world)",
        w.display()
    );
    w.display().to_string()
}

fn u(v: &Value, path: &[&str]) -> u64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_u64().unwrap_or_else(|| panic!("{path:?} missing in {v}"))
}

/// The world's counts agree with the actuator's: every state it published was received, and
/// it read every input but the run's end. `inputs_read` is what the world's last state said
/// (actuator/src/world.rs): an input read after that state — a command's that came with the
/// run's end, at a paced world's last step — is read but not reported, so the reported count
/// may be one lower again (CI, once: 32 read of 34 sent).
fn counts_agree(r: &Value, steps: u64) {
    let w = &r["world_process"];
    assert_eq!(u(w, &["states_published"]), u(w, &["states_received"]), "{w}");
    // One state per step, and one answering the hello (step 0).
    assert!(u(w, &["states_published"]) > steps, "{w}");
    let (read, sent) = (u(w, &["inputs_read"]), u(w, &["inputs_sent"]));
    assert!(read + 1 == sent || read + 2 == sent, "{w}");
    assert!(w["pid"].as_u64().is_some(), "{w}");
}

/// `kairos demo --json EXTRA…` that may fail, under a fresh run id and root (killed after
/// `T`): its exit code and report, once nothing of it is left behind.
fn failing_demo(tag: &str, extra: &[&str]) -> (Option<i32>, Value) {
    let id = run_id(tag);
    let root = root(&id);
    let root_s = root.display().to_string();
    let mut args = vec!["demo", "--json", "--run-id", &id, "--root", &root_s];
    args.extend_from_slice(extra);
    let out = kairos(&args, T);
    let r = json(&out);
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&root);
    (out.status.code(), r)
}

#[test]
fn a_virtual_run_through_an_external_rk4_world_is_the_simulator_sample_for_sample() {
    let cmd = world_bin();
    let args = ["--clock", "virtual", "--t-end", "10", "--world-cmd", &cmd];
    let a = run_json("demo", "wv1", &args, T);
    let b = run_json("demo", "wv2", &args, T);
    for r in [&a, &a["baseline"]] {
        assert_eq!(r["status"], "ok", "{r}");
        assert_eq!(r["world"], "external");
        assert_eq!(r["matches_sim"], true, "{r}");
        assert_eq!(r["trajectory_hash"], r["sim"]["trajectory_hash"]);
        assert_eq!(r["samples"], r["sim"]["samples"]);
        // The books: the trapezoid over the world's states against RK4's own quadrature.
        let (cost, sim) = (r["cost"].as_f64().unwrap(), r["sim"]["cost"].as_f64().unwrap());
        assert!((cost - sim).abs() < 1e-5 * sim, "cost {cost} vs the simulator's {sim}");
        assert_eq!(u(&r["world_process"], &["refused"]), 0);
        counts_agree(r, 10_000);
    }
    // Deterministic: the second run is the first.
    assert_eq!(a["trajectory_hash"], b["trajectory_hash"]);
    assert_eq!(a["cost"], b["cost"]);
}

#[test]
fn a_world_that_publishes_nan_once_is_refused_and_the_plant_goes_safe_until_the_next_command() {
    let cmd = format!("{} --nan-at 2500", world_bin());
    let r = run_json(
        "demo",
        "wnan",
        &["--t-end", "10", "--speed", "5", "--no-baseline", "--world-cmd", &cmd],
        T,
    );
    assert_eq!(r["status"], "ok", "{r}");
    assert_eq!(u(&r["world_process"], &["refused"]), 1, "{r}");
    let ev: Vec<&Value> = r["safe_events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["why"] == "world-refused")
        .collect();
    assert_eq!(ev.len(), 1, "{r}");
    // Refused at the state of step 2500 (t = 2.5 s): safe at the end of the hold it came in
    // (realtime: a few steps; a loaded host's paced holds are longer), ended by the next command.
    let at = ev[0]["at_s"].as_f64().unwrap();
    assert!((2.5..2.6).contains(&at), "{r}");
    let until = ev[0]["until_s"].as_f64().expect("a command ended it");
    assert!(until > 2.5 && until < 4.6, "{r}");
    assert_eq!(r["lost"], false);
    assert_eq!(r["messages"]["command"]["sent"], r["messages"]["command"]["received"]);
    counts_agree(&r, 10_000);
}

/// A 10 s realtime demo at 5× through the example world, killed at 4 s (`kill-world@4`),
/// with `extra` flags: its exit code and report (nothing left behind).
fn killed_world_demo(tag: &str, extra: &[&str]) -> (Option<i32>, Value) {
    let cmd = world_bin();
    let mut args = vec!["--t-end", "10", "--speed", "5", "--no-baseline", "--world-cmd", &cmd];
    args.extend_from_slice(&["--fault", "kill-world@4"]);
    args.extend_from_slice(extra);
    failing_demo(tag, &args)
}

#[test]
fn a_killed_world_puts_the_plant_safe_and_the_run_fails_saying_so() {
    let (code, r) = killed_world_demo("wk", &[]);
    assert_eq!(code, Some(1), "{r}");
    assert_eq!(r["status"], "failed", "{r}");
    let f = &r["faults"][0];
    assert_eq!(f["what"], "kill-world", "{r}");
    let at = f["at_s"].as_f64().unwrap();
    // The actuator noticed at its next step: safe at the plant time the world last reached.
    let safe = f["safe_state_at_s"].as_f64().expect("went safe");
    assert!((safe - at).abs() < 0.1, "killed at {at}, safe at {safe}: {r}");
    let errors = r["errors"].to_string();
    assert!(errors.contains("the world process: it left"), "{errors}");
}

#[test]
fn a_killed_world_restarted_by_the_demo_is_rejoined_and_the_loop_goes_on() {
    let (code, r) = killed_world_demo("wr", &["--trigger", "periodic", "--restart", "on-failure"]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["status"], "ok", "{r}");
    assert_eq!(r["restarts"], 1, "{r}");
    let f = &r["faults"][0];
    assert_eq!(f["what"], "kill-world", "{r}");
    let (at, back) = (
        f["at_s"].as_f64().unwrap(),
        f["restarted_at_s"].as_f64().expect("restarted"),
    );
    let w = &r["world_process"];
    assert_eq!(u(w, &["restarts"]), 1, "{w}");
    // Plant time passed without a world (realtime), booked at the last state.
    assert!(u(w, &["steps_without_world"]) > 0, "{w}");
    assert!(u(w, &["states_received"]) <= u(w, &["states_published"]), "{w}");
    // Safe from the kill (at the plant time the world last reached) to the first command
    // after the new world's hello: after its restart, and within 2 s of it (the new world's
    // start-up — exec, iceoryx2 node, ports, hello — took 0.1–0.6 s of plant time at 5x here;
    // a run that never rejoined stays safe to its end, 6 s on).
    let ev: Vec<&Value> = r["safe_events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["why"] == "world-lost")
        .collect();
    assert_eq!(ev.len(), 1, "{r}");
    let (from, until) = (
        ev[0]["at_s"].as_f64().unwrap(),
        ev[0]["until_s"].as_f64().expect("ended"),
    );
    assert!((from - at).abs() < 0.1, "killed at {at}, safe at {from}: {r}");
    assert!(
        until >= back - 0.05 && until < back + 2.0,
        "back at {back}, safe until {until}: {r}"
    );
    // The run went on to its end (10 000 steps), each step a state received, one the queue
    // dropped, or one without a world.
    let booked = u(w, &["states_received"]) + u(w, &["states_missed"]) + u(w, &["steps_without_world"]);
    assert!(booked >= 10_000, "{w}");
    assert_ne!(w["pid"], Value::Null);
}

/// The lock file of the world of run `id` under `root`, once it is there.
fn world_pid(root: &Path, timeout: Duration) -> Option<i32> {
    let t0 = std::time::Instant::now();
    while t0.elapsed() < timeout {
        for d in std::fs::read_dir(root).into_iter().flatten().flatten() {
            for f in std::fs::read_dir(d.path()).into_iter().flatten().flatten() {
                let name = f.file_name().to_string_lossy().to_string();
                if name.ends_with(".world.lock") {
                    let v: Option<Value> = std::fs::read_to_string(f.path())
                        .ok()
                        .and_then(|s| serde_json::from_str(&s).ok());
                    if let Some(p) = v.and_then(|v| v["pid"].as_i64()) {
                        return Some(p as i32);
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

#[test]
fn a_world_stopped_for_a_second_is_a_stall_and_its_overruns_are_counted() {
    let id = run_id("ws");
    let root = root(&id);
    let cmd = world_bin();
    let g = Group::spawn(&[
        "demo",
        "--json",
        "--run-id",
        &id,
        "--root",
        root.to_str().unwrap(),
        "--t-end",
        "20",
        "--speed",
        "5",
        "--no-baseline",
        "--world-cmd",
        &cmd,
    ]);
    let pid = world_pid(&root, Duration::from_secs(20)).expect("the world claimed its run");
    std::thread::sleep(Duration::from_millis(800));
    // SAFETY: signalling the test's own grandchild.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_secs(1));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let out = g.wait(T);
    let r = json(&out);
    let stall = r["faults"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["what"] == "stall-world")
        .unwrap_or_else(|| panic!("no stall-world: {r}"));
    assert!(stall["duration_s"].as_f64().unwrap() > 0.8, "{stall}");
    assert!(u(&r["world_process"], &["overruns"]) >= 1, "{r}");
    // The plant waited for its world: nothing was lost and the run ended.
    assert_eq!(r["lost"], false, "{r}");
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&root);
}

/// `kairos actuator` for run `id` under `root` with `--world external`.
fn actuator(id: &str, root: &Path, extra: &[&str]) -> std::process::Output {
    let mut a = vec![
        "actuator",
        "--run-id",
        id,
        "--root",
        root.to_str().unwrap(),
        "--world",
        "external",
    ];
    a.extend_from_slice(extra);
    kairos(&a, Duration::from_secs(30))
}

#[test]
fn a_world_that_never_comes_ends_the_actuator_in_one_line_after_the_startup_timeout() {
    let id = run_id("wn");
    let root = root(&id);
    let out = actuator(&id, &root, &["--startup-timeout", "1"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(e.contains("the world process (--world external)"), "{e}");
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&root);
}

/// Start the example world for run `id` (its own process, reaped by the caller).
fn world(id: &str, root: &Path, extra: &[&str]) -> std::process::Child {
    use std::os::unix::process::CommandExt;
    std::process::Command::new(world_bin())
        .args(extra)
        .args(["--run-id", id, "--root"])
        .arg(root)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .process_group(0)
        .spawn()
        .expect("spawn the world")
}

fn stop(mut c: std::process::Child) -> std::process::Output {
    // SAFETY: our own child.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    let t0 = std::time::Instant::now();
    while c.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = c.kill();
    c.wait_with_output().unwrap()
}

#[test]
fn a_world_of_other_dimensions_is_refused_naming_both() {
    let id = run_id("wd");
    let root = root(&id);
    let w = world(&id, &root, &["--plant", "crane"]);
    let out = actuator(&id, &root, &["--startup-timeout", "10"]);
    let e = String::from_utf8_lossy(&out.stderr).to_string();
    let _ = stop(w);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(e.contains("states 4 (the model 2)"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_second_world_on_one_run_is_refused() {
    let id = run_id("w2");
    let root = root(&id);
    let first = world(&id, &root, &[]);
    assert!(world_pid(&root, Duration::from_secs(10)).is_some());
    let second = world(&id, &root, &[]).wait_with_output().unwrap();
    // The refused one left the first one's files alone.
    let shm = |id: &str| {
        leftovers(id, &root)
            .into_iter()
            .filter(|p| p.starts_with("/dev/shm"))
            .count()
    };
    assert!(shm(&id) > 0, "the refused world removed the first one's files");
    let _ = stop(first);
    let e = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{e}");
    assert!(e.contains("already running"), "{e}");
    assert_eq!(shm(&id), 0, "files left behind: {:?}", leftovers(&id, &root));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn bad_world_flags_are_refused_before_anything_starts() {
    let w = world_bin();
    refused(
        &["sim", "--world", "external"],
        &["--world", "sim integrates its world itself"],
    );
    refused(&["sweep", "--world", "external"], &["--world", "sweep"]);
    refused(&["robust", "--world", "external"], &["--world", "robust"]);
    refused(&["train", "--world", "external"], &["--world", "train"]);
    refused(&["fleet", "--loops", "2", "--world", "external"], &["--world", "fleet"]);
    refused(&["demo", "--world", "external"], &["--world external", "--world-cmd"]);
    refused(&["demo", "--world-cmd", "  "], &["--world-cmd", "empty"]);
    refused(
        &["demo", "--world-cmd", "/nonexistent/world"],
        &["--world-cmd", "'/nonexistent/world'"],
    );
    refused(
        &["demo", "--world-cmd", &w, "--world", "crane"],
        &["--world-cmd", "'crane'"],
    );
    refused(
        &["demo", "--world-cmd", &w, "--x0", "0.1,0"],
        &["--x0", "--world external"],
    );
    refused(
        &["demo", "--world-cmd", &w, "--push", "1:0.1,0"],
        &["--push", "--world external"],
    );
    refused(
        &["demo", "--fault", "kill-world@1"],
        &["--fault", "kill-world@1", "--world-cmd"],
    );
    refused(
        &["demo", "--world-cmd", "/etc/passwd"],
        &["--world-cmd", "not an executable file"],
    );
}

/// A run file names the world process: `[world] world = "external"` stays a name (not a path
/// next to the file) and `world-cmd` is the demo's.
#[test]
fn a_run_file_starts_the_world_process() {
    let dir = common::TempDir::new("wrf");
    let file = dir.join("world.toml");
    let text = format!(
        "[plant]\nplant = \"pendulum\"\n[world]\nworld = \"external\"\nworld-cmd = \"{}\"\n[loop]\nclock = \"virtual\"\nt-end = 5\n",
        world_bin()
    );
    std::fs::write(&file, text).unwrap();
    let r = run_json("demo", "wrf", &["--config", &file, "--no-baseline"], T);
    assert_eq!(r["status"], "ok", "{r}");
    assert_eq!(r["world"], "external");
    assert_eq!(r["matches_sim"], true, "{r}");
    assert_eq!(r["config"]["world"]["world"], "external", "{r}");
    counts_agree(&r, 5_000);
}

/// In a demo, a world of other dimensions is the demo's refusal (exit 2, the actuator's one
/// line naming both), at once; a world command that exits before the loop starts fails the run
/// at once, not after the start-up timeout; a world behind a wrapper that does not `exec` is
/// killed with its wrapper (its process group).
#[test]
fn a_demo_refuses_a_world_of_other_dimensions_and_fails_fast_on_one_that_exits() {
    let cmd = format!("{} --plant crane", world_bin());
    let t0 = std::time::Instant::now();
    refused(
        &[
            "demo",
            "--json",
            "--clock",
            "virtual",
            "--startup-timeout",
            "20",
            "--world-cmd",
            &cmd,
        ],
        &["states 4 (the model 2)"],
    );
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "refused after {:?}",
        t0.elapsed()
    );
    let t0 = std::time::Instant::now();
    let (code, r) = failing_demo(
        "wf",
        &["--startup-timeout", "20", "--no-baseline", "--world-cmd", "false"],
    );
    assert!(
        t0.elapsed() < Duration::from_secs(15),
        "failed after {:?}",
        t0.elapsed()
    );
    assert_eq!(code, Some(1), "{r}");
    assert!(
        r["errors"].to_string().contains("exited before it served the run"),
        "{r}"
    );
    // A wrapper that runs the world without exec: kill-world kills the world too.
    let dir = common::TempDir::new("wwrap");
    let wrap = dir.join("wrap.sh");
    std::fs::write(&wrap, format!("#!/bin/sh\n{} \"$@\"\n", world_bin())).unwrap();
    std::process::Command::new("chmod")
        .args(["+x", &wrap])
        .status()
        .unwrap();
    let (_, r) = failing_demo(
        "ww",
        &[
            "--t-end",
            "10",
            "--speed",
            "5",
            "--no-baseline",
            "--world-cmd",
            &wrap,
            "--fault",
            "kill-world@4",
        ],
    );
    assert_eq!(r["status"], "failed", "{r}");
    assert!(r["errors"].to_string().contains("the world process: it left"), "{r}");
}
