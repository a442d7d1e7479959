//! `kairos watch`: a passive extra subscriber of a running loop (src/cmd/watch/mod.rs). Each
//! test has its own run id and root path, a hard timeout that kills the process groups it
//! started, and reaps them.

mod common;

use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};

use common::{kairos, leftovers, root, run_id, Group};
use serde_json::Value;

/// The JSON lines watch printed.
fn lines(out: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not a JSON line ({e}): {l}")))
        .collect()
}

/// The lines of one run.
fn of_run<'a>(lines: &'a [Value], run: &str) -> Vec<&'a Value> {
    lines.iter().filter(|l| l["run_id"] == run).collect()
}

/// A virtual demo under run id `id` and root `root` (the helper's own, common::demo).
fn virtual_demo(tag: &str) -> Value {
    common::demo(tag, &["--clock", "virtual"], Duration::from_secs(180))
}

/// (a) the demo's message counts are those of the same run unwatched; (b) watch saw every
/// sample of both of the demo's runs, each counted in one line; (c) it exits 0 after the demo.
#[test]
fn a_watched_virtual_demo_reports_the_counts_of_an_unwatched_one_and_watch_sees_every_sample() {
    let id = run_id("wvirt");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    // Watch first: it waits for the demo to appear, and joins its sample service before the
    // first sample (src/cmd/watch/mod.rs says why that is harmless).
    let watch = Group::spawn(&["watch", &id, "--root", &root_s, "--wait", "60", "--json"]);
    std::thread::sleep(Duration::from_millis(200));
    let watched = virtual_demo("wvirt");
    let out = watch.wait(Duration::from_secs(60));
    assert!(
        out.status.success(),
        "watch exited {:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let unwatched = virtual_demo("wplain");
    let all = lines(&out);
    for (tag, w, u) in [
        ("st", &watched, &unwatched),
        ("pe", &watched["baseline"], &unwatched["baseline"]),
    ] {
        assert_eq!(w["messages"], u["messages"], "{tag}: counts with watch != without");
        assert_eq!(w["samples"], u["samples"], "{tag}");
        assert_eq!(w["trajectory_hash"], u["trajectory_hash"], "{tag}");
        let run = of_run(&all, &format!("{id}-{tag}"));
        let end = run
            .last()
            .unwrap_or_else(|| panic!("{tag}: no line of this run: {all:?}"));
        assert_eq!(
            (&end["kind"], &end["reason"]),
            (&"end".into(), &"ended".into()),
            "{tag}"
        );
        let sent = &w["messages"]["sample"]["sent"];
        // Watch joins the sample service as soon as it exists; on a loaded host it can still
        // come a few ms late to a virtual run (one sample per ≈ 0.1 ms): then it says from which
        // k it saw them, and saw every one after (the roles-by-hand test below has no race).
        // And it never slows the loop down: a virtual run sends a sample every ≈ 0.1 ms, so a
        // watch starved of CPU for 30 ms finds its queue of 256 full and misses samples, which
        // it counts (missed_k). Every sample is seen or counted, never both.
        let first = end["first_k"].as_u64().expect("first_k");
        let missed = end["missed_k"].as_u64().expect("missed_k");
        assert_eq!(
            end["samples"]["total"].as_u64().map(|t| t + first + missed),
            sent.as_u64(),
            "{tag}: samples watch saw, before it came and missed"
        );
        let sum: u64 = run.iter().map(|l| l["samples"]["last_s"].as_u64().unwrap_or(0)).sum();
        assert_eq!(
            Some(sum),
            end["samples"]["total"].as_u64(),
            "{tag}: the lines' samples add up to the total"
        );
        if first + missed == 0 {
            let commands = &w["messages"]["command"]["sent"];
            assert_eq!(&end["services"]["command"]["total"], commands, "{tag}");
        }
        assert_eq!(
            end["k"].as_u64(),
            sent.as_u64().map(|n| n - 1),
            "{tag}: the last sample's k"
        );
        assert_eq!(
            end["cost"], w["cost"],
            "{tag}: the plant's cost at the end is the demo's"
        );
        assert_eq!(end["safe"]["entered"], 0, "{tag}");
    }
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&root);
}

/// (b) without a race: watch attaches to a run of roles started by hand before its first
/// sample can go (the sensor needs the actuator, started once watch is in), on the realtime
/// clock (a sample every 10 ms: its queue of 256 holds 2.5 s), and its samples are the
/// sensor's own count, from k = 0, none missed.
#[test]
fn watch_of_roles_started_by_hand_sees_every_sample_the_sensor_sent() {
    let id = run_id("whand");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let role = |r: &str| {
        let flags = [
            "--run-id",
            &id,
            "--root",
            &root_s,
            "--trigger",
            "periodic",
            "--t-end",
            "10",
            "--speed",
            "5",
        ];
        Group::spawn(&[&[r][..], &flags[..]].concat())
    };
    let watch = Group::spawn(&["watch", &id, "--root", &root_s, "--wait", "30", "--json"]);
    let (sensor, controller) = (role("sensor"), role("controller"));
    // Watch joins the sample service within ms of its creation; the roles wait 10 s for the
    // actuator.
    std::thread::sleep(Duration::from_millis(1500));
    let actuator = role("actuator");
    let reports: Vec<Value> = [sensor, controller, actuator]
        .into_iter()
        .map(|g| {
            let out = g.wait(Duration::from_secs(60));
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            serde_json::from_slice(&out.stdout).expect("a role's report")
        })
        .collect();
    let out = watch.wait(Duration::from_secs(30));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let all = lines(&out);
    let end = all.last().expect("the end line");
    assert_eq!((&end["kind"], &end["reason"]), (&"end".into(), &"ended".into()));
    assert_eq!((&end["first_k"], &end["missed_k"]), (&0.into(), &0.into()), "{end}");
    assert_eq!(end["samples"]["total"], reports[0]["sample_sent"], "{end}");
    let sum: u64 = all.iter().map(|l| l["samples"]["last_s"].as_u64().unwrap_or(0)).sum();
    assert_eq!(Some(sum), reports[0]["sample_sent"].as_u64());
    assert_eq!(end["services"]["command"]["total"], reports[1]["command_sent"]);
    assert_eq!(
        end["cost"], reports[2]["cost"],
        "the plant's cost at the end is the actuator's"
    );
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&root);
}

/// SIGINT and SIGTERM end watch with 128 + the signal after a last "end" line; the run goes on
/// untouched. SIGINT to a watch of a demo's id, SIGTERM to a watch of one run named in full.
#[test]
fn watch_leaves_on_sigint_or_sigterm_and_the_run_goes_on() {
    let mut runs = Vec::new();
    for (tag, sig) in [("wint", libc::SIGINT), ("wterm", libc::SIGTERM)] {
        let id = run_id(tag);
        let root = root(&id);
        let root_s = root.to_str().unwrap().to_string();
        let demo_args = ["demo", "--json", "--no-baseline", "--run-id", &id, "--root", &root_s];
        let demo = Group::spawn(&[&demo_args[..], &["--t-end", "20", "--speed", "5"]].concat());
        let target = if sig == libc::SIGINT {
            id.clone()
        } else {
            format!("{id}-st")
        };
        let watch = Group::spawn(&["watch", &target, "--root", &root_s, "--wait", "30", "--json"]);
        runs.push((id, root, sig, demo, watch));
    }
    std::thread::sleep(Duration::from_millis(2500));
    for (_, _, sig, _, watch) in &runs {
        watch.signal(*sig);
    }
    for (id, root, sig, demo, watch) in runs {
        let out = watch.wait(Duration::from_secs(20));
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(128 + sig), "{id}: {err}");
        let all = lines(&out);
        let last = all.last().expect("at least the end line");
        assert_eq!((&last["kind"], &last["reason"]), (&"end".into(), &"interrupted".into()));
        assert_eq!(last["run_id"], format!("{id}-st"));
        assert!(last["samples"]["total"].as_u64() > Some(0), "{last}");
        let d = demo.wait(Duration::from_secs(120));
        assert!(d.status.success(), "{}", String::from_utf8_lossy(&d.stderr));
        let r: Value = serde_json::from_slice(&d.stdout).expect("the demo's report");
        assert_eq!(
            r["messages"]["sample"]["sent"], r["messages"]["sample"]["received"],
            "{r}"
        );
        assert!(r["errors"].as_array().is_some_and(|e| e.is_empty()), "{}", r["errors"]);
        let left = leftovers(&id, &root);
        assert!(left.is_empty(), "files left behind: {left:?}");
        let _ = std::fs::remove_dir_all(&root);
    }
}

/// A watch stopped mid-run (SIGSTOP) does not hold the loop up: the demo ends while watch is
/// still stopped (iceoryx2's default backpressure would have made the sensor wait for watch's
/// full queue until it was continued), and the roles lost nothing.
#[test]
fn a_stopped_watch_does_not_hold_the_loop_up() {
    let id = run_id("wstop");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    // 400 periodic samples in about 2 s of wall time: more than watch's queue of 256.
    let demo_args = ["demo", "--json", "--no-baseline", "--run-id", &id, "--root", &root_s];
    let run = ["--trigger", "periodic", "--t-end", "20", "--speed", "10"];
    let demo = Group::spawn(&[&demo_args[..], &run[..]].concat());
    let watch = Group::spawn(&["watch", &id, "--root", &root_s, "--wait", "30", "--json"]);
    std::thread::sleep(Duration::from_millis(400));
    watch.signal(libc::SIGSTOP);
    let d = demo.wait(Duration::from_secs(60));
    watch.signal(libc::SIGCONT);
    assert!(d.status.success(), "{}", String::from_utf8_lossy(&d.stderr));
    let r: Value = serde_json::from_slice(&d.stdout).expect("the demo's report");
    // (On a loaded host the controller may skip a superseded sample, and the actuator may
    // reach the end before the last command: only the samples are compared.)
    assert_eq!(
        r["messages"]["sample"]["sent"], r["messages"]["sample"]["received"],
        "{r}"
    );
    let out = watch.wait(Duration::from_secs(30));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let all = lines(&out);
    let end = all.last().expect("the end line");
    assert_eq!(end["kind"], "end");
    assert!(end["samples"]["total"].as_u64() <= r["samples"].as_u64(), "{end}");
    let left = leftovers(&id, &root);
    assert!(left.is_empty(), "files left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&root);
}

fn refused(args: &[&str]) -> String {
    let out = kairos(args, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: one line: {err}");
    assert!(out.stdout.is_empty(), "{args:?}");
    err
}

/// (d) no such run, and every flag's bad value: exit 2, one line naming it, nothing created.
#[test]
fn no_such_run_and_bad_flags_exit_2_naming_the_field() {
    let id = run_id("wnone");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let t0 = Instant::now();
    let e = refused(&["watch", &id, "--root", &root_s, "--wait", "0.3"]);
    assert!(e.contains(&format!("no run '{id}'")) && e.contains(&root_s), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(10), "the wait is bounded");
    assert!(!Path::new(&root).exists(), "watch created its root");
    let (long_id, long_root) = ("x".repeat(25), format!("/tmp/{}", "d".repeat(120)));
    for (args, field) in [
        (vec!["watch", "a/b"], "RUN_ID"),
        (vec!["watch", ""], "RUN_ID"),
        (vec!["watch", "-x"], "-x"),
        (vec!["watch", &long_id], "RUN_ID"),
        (vec!["watch", &id, "--root", "relative/dir"], "--root"),
        (vec!["watch", &id, "--root", &long_root], "--root"),
        (vec!["watch", &id, "--wait", "nan"], "--wait"),
        (vec!["watch", &id, "--wait", "-1"], "--wait"),
        (vec!["watch", &id, "--wait", "1e9"], "--wait"),
        (vec!["watch", &id, "--wait", "soon"], "--wait"),
        (vec!["watch", &id, "--wait"], "--wait"),
        (vec!["watch", &id, "--json=yes"], "--json"),
        (vec!["watch", &id, "--speed", "2"], "--speed"),
        (vec!["watch"], "RUN_ID"),
    ] {
        let e = refused(&args);
        assert!(e.contains(field), "{args:?}: the line names {field}: {e}");
    }
}
