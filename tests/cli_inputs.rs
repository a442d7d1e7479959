//! Inputs a user controls that must be refused (exit 2, one stderr line naming the flag,
//! nothing started, nothing written), the exit code of a run that diverged (3) and the words
//! of one that did not settle. Every command runs the real binary under a hard timeout that
//! kills its process group.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;

use common::{kairos, leftovers, root, run_id, TempDir};

/// Every file and directory under `dir`, sorted.
fn tree(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                v.extend(tree(&p));
            }
            v.push(p);
        }
    }
    v.sort();
    v
}

/// `out` is a refusal: exit 2, nothing on stdout, exactly one stderr line containing each of
/// `want`.
fn assert_refused(args: &[&str], out: &Output, want: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
    assert_eq!(stderr.lines().count(), 1, "{args:?}: not one stderr line: {stderr}");
    for w in want {
        assert!(stderr.contains(w), "{args:?}: want '{w}' in: {stderr}");
    }
    assert!(
        out.stdout.is_empty(),
        "{args:?}: printed {}",
        String::from_utf8_lossy(&out.stdout)
    );
}

/// A refused command returns long before a run could; this bounds it.
const REFUSED_WITHIN: Duration = Duration::from_secs(30);

#[test]
fn grid_and_no_grid_together_are_refused_by_every_command_with_run_flags() {
    let tmp = TempDir::new("grid");
    let id = run_id("grid");
    let root = root(&id);
    let root_s = root.display().to_string();
    let loop_flags = ["--run-id", id.as_str(), "--root", root_s.as_str()];
    // (`train` has no trigger flags: tests/cli.rs, train_shows_only_its_own_flags.)
    let commands = ["sim", "sweep", "demo", "sensor", "controller", "actuator"];
    for cmd in commands {
        for pair in [["--grid", "--no-grid"], ["--no-grid", "--grid"]] {
            let out_dir = tmp.join(&format!("{cmd}{}", pair[0]));
            let mut args = vec![cmd, pair[0], pair[1]];
            match cmd {
                "sim" | "sweep" | "demo" => args.extend(["--out", out_dir.as_str()]),
                _ => {}
            }
            if !matches!(cmd, "sim" | "sweep") {
                args.extend(loop_flags);
            }
            let out = kairos(&args, REFUSED_WITHIN);
            assert_refused(&args, &out, &["--grid", "--no-grid"]);
            assert!(!Path::new(&out_dir).exists(), "{args:?} created {out_dir}");
        }
    }
    assert!(tree(tmp.path()).is_empty(), "left: {:?}", tree(tmp.path()));
    assert!(leftovers(&id, &root).is_empty());
    let _ = std::fs::remove_dir_all(&root);
    // Either one alone still runs.
    for args in [["sim", "--grid", "--t-end", "1"], ["sim", "--no-grid", "--t-end", "1"]] {
        let out = kairos(&args, Duration::from_secs(60));
        assert_eq!(
            out.status.code(),
            Some(0),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn bench_mode_seconds_outside_its_range_is_refused_before_anything_runs() {
    for v in [
        "-1", "nan", "NaN", "inf", "-inf", "3601", "1e9", "0.01", "-0.5", "abc", "",
    ] {
        let mut forms = vec![vec!["bench".to_string(), format!("--mode-seconds={v}")]];
        // clap reads `-inf` after a space as a flag (as `--lambda -1`, tests/cli.rs).
        if v != "-inf" {
            forms.push(vec![
                "bench".into(),
                "--quick".into(),
                "--mode-seconds".into(),
                v.into(),
            ]);
        }
        for args in forms {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            // A bench that started would take far longer than this (its floors alone).
            let out = kairos(&args, Duration::from_secs(10));
            assert_refused(&args, &out, &["--mode-seconds"]);
            let stderr = String::from_utf8_lossy(&out.stderr);
            if !v.is_empty() && v != "abc" {
                assert!(stderr.contains("3600"), "{args:?}: names the range: {stderr}");
            }
        }
    }
}

#[test]
fn an_out_dir_that_cannot_be_written_is_refused_before_the_run() {
    let tmp = TempDir::new("out");
    let file = tmp.join("a-file");
    std::fs::write(&file, "keep me\n").unwrap();
    let under_file = format!("{file}/sub");
    let deep_under_file = format!("{file}/sub/deeper");
    let bad = [
        "/proc/self/kairos-out",
        "/proc/kairos-out/deeper",
        file.as_str(),
        under_file.as_str(),
        deep_under_file.as_str(),
        "",
    ];
    for dir in bad {
        // A run would take minutes at --t-end 1e6 (sim) or with six δ (sweep): the refusal
        // within the timeout shows that nothing was simulated first.
        for cmd in [
            vec!["sim", "--t-end", "1000000", "--out", dir],
            vec!["sim", "--json", "--t-end", "1000000", "--out", dir],
            vec!["sweep", "--t-end", "1000000", "--out", dir],
            vec!["sweep", "--json", "--t-end", "1000000", "--out", dir],
        ] {
            let out = kairos(&cmd, REFUSED_WITHIN);
            assert_refused(&cmd, &out, &["--out", dir]);
        }
    }
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me\n");
    assert_eq!(tree(tmp.path()), [PathBuf::from(&file)], "only the file is left");
    // A bad flag found after --out is named still leaves no directory behind: sweep sets up
    // every δ before it creates --out.
    let fresh = tmp.join("fresh/run");
    let args = ["sweep", "--deltas", "0.5,2", "--out", fresh.as_str()];
    assert_refused(&args, &kairos(&args, REFUSED_WITHIN), &["--delta"]);
    assert_eq!(tree(tmp.path()), [PathBuf::from(&file)], "only the file is left");
}

#[test]
fn sweep_flags_that_do_not_fit_its_trigger_are_refused_before_anything_runs() {
    let tmp = TempDir::new("sweepflags");
    let pred = ["--trigger", "predictive", "--critic", "pi"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        // periodic has no parameter to sweep (it is the baseline).
        (vec!["--trigger", "periodic"], "--trigger"),
        // A lone --delta beside --deltas means nothing.
        (vec!["--delta", "0.5"], "--delta"),
        (vec!["--delta", "0.5", "--deltas", "0.3,0.7"], "--delta"),
        // σ of a paper sweep, δ of a σ sweep.
        (vec!["--sigmas", "0.2,0.4"], "--sigmas"),
        ([&pred[..], &["--deltas", "0.3"]].concat(), "--deltas"),
        // Values out of range or given twice (they name the files of --out).
        (vec!["--deltas", "0.3,0.3"], "--deltas"),
        (vec!["--deltas=-0.5"], "--deltas"),
        ([&pred[..], &["--sigmas=0.2,-1"]].concat(), "--sigmas"),
        ([&pred[..], &["--sigmas", "0.4,0.4"]].concat(), "--sigmas"),
        // A --sigma beside --sigmas was silently overridden by every row's σ; alone it means
        // nothing either.
        (
            [&pred[..], &["--sigma", "0.3", "--sigmas", "0.2,0.4"]].concat(),
            "--sigma and --sigmas",
        ),
        ([&pred[..], &["--sigma", "0.3"]].concat(), "--sigma"),
    ];
    for (i, (extra, want)) in cases.iter().enumerate() {
        let out_dir = tmp.join(&format!("run{i}"));
        // At --t-end 1e6 a run would take minutes: a refusal within the timeout ran nothing.
        let mut args = vec!["sweep", "--t-end", "1000000", "--out", out_dir.as_str()];
        args.extend(extra);
        let out = kairos(&args, REFUSED_WITHIN);
        assert_refused(&args, &out, &[want]);
        assert!(!Path::new(&out_dir).exists(), "{args:?} created {out_dir}");
    }
}

#[test]
fn plot_to_an_unwritable_place_is_refused_with_one_line() {
    let tmp = TempDir::new("plot");
    let run = tmp.join("run");
    let out = kairos(&["sim", "--t-end", "2", "--out", &run], Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let file = tmp.join("a-file");
    std::fs::write(&file, "keep me\n").unwrap();
    let under_file = format!("{file}/sub");
    let before = tree(tmp.path());
    for to in ["/proc/self/kairos-plot", file.as_str(), under_file.as_str()] {
        for json in [false, true] {
            let mut args = vec!["plot", run.as_str(), "--to", to];
            if json {
                args.push("--json");
            }
            let out = kairos(&args, REFUSED_WITHIN);
            assert_refused(&args, &out, &["--to", to]);
        }
    }
    // A plot refused for another reason removes the --to directory it created.
    let fresh = tmp.join("figs/new");
    let args = ["plot", run.as_str(), "--to", fresh.as_str(), "--t-max=-1"];
    assert_refused(&args, &kairos(&args, REFUSED_WITHIN), &["--t-max"]);
    assert_eq!(tree(tmp.path()), before, "a refused plot left files");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me\n");
}

/// stdout's lines.
fn lines(out: &Output) -> Vec<String> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_string)
        .collect()
}

#[test]
fn a_diverged_sim_exits_3_and_says_diverged_first() {
    // The paper's learning law as printed diverges at 1.45 s (README).
    let out = kairos(&["sim", "--critic", "faithful"], Duration::from_secs(60));
    let stdout = lines(&out);
    assert_eq!(out.status.code(), Some(3), "{stdout:?}");
    assert!(
        stdout.first().is_some_and(|l| l.starts_with("DIVERGED at t = 1.45")),
        "{stdout:?}"
    );
    assert_eq!(stdout.iter().filter(|l| l.contains("DIVERGED")).count(), 1);
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = kairos(&["sim", "--critic", "faithful", "--json"], Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(3));
    let v = common::json(&out);
    assert_eq!(v["status"], "diverged");
    // --out still gets the traces of a diverged run (that is what one plots to see why).
    let tmp = TempDir::new("div");
    let dir = tmp.join("run");
    let out = kairos(&["sim", "--critic", "faithful", "--out", &dir], Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(3));
    assert!(Path::new(&dir).join("report.json").is_file());
    // A run that converged is still 0 and does not say DIVERGED.
    let out = kairos(&["sim", "--t-end", "5"], Duration::from_secs(60));
    assert_eq!(out.status.code(), Some(0));
    assert!(!String::from_utf8_lossy(&out.stdout).contains("DIVERGED"));
}

#[test]
fn a_sweep_with_a_diverged_row_exits_3_and_says_which_first() {
    let out = kairos(
        &["sweep", "--critic", "faithful", "--deltas", "0.7"],
        Duration::from_secs(120),
    );
    let stdout = lines(&out);
    assert_eq!(out.status.code(), Some(3), "{stdout:?}");
    let first = stdout.first().cloned().unwrap_or_default();
    assert!(
        first.starts_with("DIVERGED: ") && first.contains("δ = 0.7"),
        "{stdout:?}"
    );
    let out = kairos(
        &["sweep", "--critic", "faithful", "--deltas", "0.7", "--json"],
        Duration::from_secs(120),
    );
    assert_eq!(out.status.code(), Some(3));
    assert_eq!(common::json(&out)["rows"][0]["status"], "diverged");
    let out = kairos(&["sweep", "--deltas", "0.7", "--t-end", "5"], Duration::from_secs(120));
    assert_eq!(out.status.code(), Some(0), "{:?}", lines(&out));
}

/// README's van der Pol plant file ("Plant files"), written into `tmp`.
fn van_der_pol(tmp: &TempDir) -> String {
    let file = tmp.join("vdp.toml");
    std::fs::write(
        &file,
        "name = \"van-der-pol\"\nx0 = [1.0, -1.0]\n[dynamics]\n\
         f = [\"x2\", \"-x1 + mu*(1 - x1^2)*x2\"]\ng = [[\"0\"], [\"1\"]]\n\
         [cost]\nq = [1.0, 1.0]\nr = [1.0]\n[params]\nmu = 0.5\n",
    )
    .unwrap();
    file
}

/// `kairos demo ARGS` under a fresh run id and root; nothing may be left behind.
fn demo_text(tag: &str, args: &[&str]) -> Output {
    let id = run_id(tag);
    let root = root(&id);
    let root_s = root.display().to_string();
    let mut a = vec!["demo", "--run-id", id.as_str(), "--root", root_s.as_str()];
    a.extend_from_slice(args);
    let out = kairos(&a, Duration::from_secs(120));
    let left = leftovers(&id, &root);
    let _ = std::fs::remove_dir_all(&root);
    assert!(left.is_empty(), "{a:?} left {left:?}");
    out
}

#[test]
fn a_run_that_does_not_settle_says_so_in_sim_and_in_demo() {
    // With pi van der Pol settles at 4.5 s: stopped at 2 s it is still converging (closer to
    // the origin than x0, not yet within 2 %): `ok`, settled false, and the text says so.
    let tmp = TempDir::new("settle");
    let vdp = van_der_pol(&tmp);
    let early = [
        "--plant",
        vdp.as_str(),
        "--critic",
        "pi",
        "--t-end",
        "2",
        "--clock",
        "virtual",
    ];
    let sim = kairos(
        &["sim", "--json", "--plant", &vdp, "--critic", "pi", "--t-end", "2"],
        Duration::from_secs(60),
    );
    assert_eq!(sim.status.code(), Some(0));
    let s = common::json(&sim);
    assert_eq!(s["status"], "ok");
    assert_eq!(s["settled"], false, "{s}");
    let out = demo_text("nsj", &[&early[..], &["--json"]].concat());
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let d = common::json(&out);
    assert_eq!(d["status"], "ok");
    assert_eq!(d["settled"], false, "{d}");
    assert_eq!(d["trajectory_hash"], s["trajectory_hash"]);
    // The text says it once per run that did not settle (the periodic baseline does not
    // either: settling time "-" in its column).
    let out = demo_text("nst", &early);
    assert_eq!(out.status.code(), Some(0));
    let text = lines(&out);
    let said: Vec<&String> = text.iter().filter(|l| l.contains("NOT SETTLED")).collect();
    assert_eq!(said.len(), 2, "{text:?}");
    assert!(
        said[0].contains("(predictive)") && said[1].contains("(periodic)"),
        "{said:?}"
    );
    let sim_text = kairos(
        &["sim", "--plant", &vdp, "--critic", "pi", "--t-end", "2"],
        Duration::from_secs(60),
    );
    assert!(String::from_utf8_lossy(&sim_text.stdout).contains("NOT SETTLED"));
    // A run that settles does not say it.
    let out = demo_text("st", &["--plant", &vdp, "--critic", "pi", "--clock", "virtual"]);
    assert_eq!(out.status.code(), Some(0));
    assert!(
        !String::from_utf8_lossy(&out.stdout).contains("NOT SETTLED"),
        "{:?}",
        lines(&out)
    );
}

#[test]
fn a_run_left_on_its_limit_cycle_is_not_stabilised_in_sim_and_in_demo() {
    // With the nested critic van der Pol ends on its limit cycle, farther out than it started
    // (‖x‖ ≈ 2.2 at 50 s from x0 = [1, −1], ‖x0‖ = 1.41): not `ok` but `not_stabilised`, exit 3,
    // in sim and in the demo alike (it was `ok` with only a "NOT SETTLED" line).
    let tmp = TempDir::new("limit");
    let vdp = van_der_pol(&tmp);
    let sim = kairos(
        &["sim", "--json", "--plant", &vdp, "--critic", "nested"],
        Duration::from_secs(60),
    );
    assert_eq!(sim.status.code(), Some(3));
    let s = common::json(&sim);
    assert_eq!(s["status"], "not_stabilised", "{s}");
    let x: Vec<f64> = s["final_state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(x.iter().map(|v| v * v).sum::<f64>().sqrt() > 2f64.sqrt(), "{x:?}");
    let nested = [
        "--plant",
        vdp.as_str(),
        "--critic",
        "nested",
        "--clock",
        "virtual",
        "--json",
    ];
    let out = demo_text("nsd", &nested);
    assert_eq!(out.status.code(), Some(3), "{}", String::from_utf8_lossy(&out.stderr));
    let d = common::json(&out);
    assert_eq!(d["status"], "not_stabilised");
    assert_eq!(d["trajectory_hash"], s["trajectory_hash"]);
    let text = kairos(&["sim", "--plant", &vdp, "--critic", "nested"], Duration::from_secs(60));
    assert_eq!(text.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&text.stdout).starts_with("NOT STABILISED"));
}

#[test]
fn the_demo_banner_names_the_baseline_only_when_it_runs() {
    let banner = |out: &Output| {
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(0), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        err
    };
    let with = banner(&demo_text("bw", &["--clock", "virtual", "--t-end", "2"]));
    assert!(with.starts_with("kairos demo: pendulum with "), "{with}");
    assert!(with.contains("then the periodic baseline"), "{with}");
    let out = demo_text("bn", &["--clock", "virtual", "--t-end", "2", "--no-baseline"]);
    let without = banner(&out);
    assert!(without.starts_with("kairos demo: pendulum with "), "{without}");
    assert!(!without.contains("baseline"), "{without}");
    assert!(without.contains("virtual clock"), "{without}");
    // Nor does the table have a baseline to show: its column is all "-".
    let text = lines(&out);
    let status = text.iter().find(|l| l.trim_start().starts_with("status")).unwrap();
    assert!(status.trim_end().ends_with('-'), "{status}");
}

#[test]
fn rt_out_of_range_on_the_virtual_clock_or_on_a_fleet_is_refused() {
    use common::refused;
    refused(&["demo", "--rt", "0"], &["--rt", "1..=99"]);
    refused(&["demo", "--rt", "100"], &["--rt", "1..=99"]);
    refused(&["demo", "--rt", "x"], &["--rt"]);
    refused(&["demo", "--rt", "--clock", "virtual"], &["--rt", "--clock realtime"]);
    refused(&["sensor", "--rt", "--clock", "virtual"], &["--rt", "--clock realtime"]);
    refused(&["fleet", "--loops", "2", "--rt"], &["--rt", "fleet"]);
}

/// `--rt` where the process may not use SCHED_FIFO (not root, RLIMIT_RTPRIO 0): one line
/// naming the limit, nothing started, nothing under the run's root. Needs root (to become
/// another user, with setpriv); elsewhere the refusal is the process's own and says so.
#[test]
fn rt_where_sched_fifo_is_not_permitted_is_refused_naming_the_limit() {
    // SAFETY: no arguments, cannot fail.
    let root_user = unsafe { libc::geteuid() } == 0;
    let setpriv = Path::new("/usr/bin/setpriv");
    let exe = env!("CARGO_BIN_EXE_kairos");
    let id = run_id("rtp");
    let dir = root(&id);
    let dir_s = dir.display().to_string();
    let mut cmd = if root_user && setpriv.exists() {
        let mut c = std::process::Command::new(setpriv);
        c.args(["--reuid", "65534", "--regid", "65534", "--clear-groups", exe]);
        c
    } else {
        std::process::Command::new(exe)
    };
    let args = ["demo", "--rt", "--run-id", &id, "--root", &dir_s, "--t-end", "1"];
    cmd.args(args).env_remove("KAIROS_SUPERVISOR");
    let out = common::Group::spawn_command(cmd, format!("{args:?}")).wait(REFUSED_WITHIN);
    if !(root_user && setpriv.exists()) && out.status.success() {
        eprintln!("skipped: this process may use SCHED_FIFO and cannot become another user");
        return;
    }
    assert_refused(&args, &out, &["--rt", "SCHED_FIFO 80 refused", "RLIMIT_RTPRIO"]);
    assert!(tree(&dir).is_empty(), "{:?}", tree(&dir));
    assert!(leftovers(&id, &dir).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
