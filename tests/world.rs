//! The world apart from the model (docs/method.md, "When the plant is not the model"): each
//! target of the noise-aware thresholds, the guarded self-trigger and the mismatch grid,
//! asserted on the JSON of `sim`, `robust` and a virtual `demo`, and the bad input of every
//! new flag. Every command runs the real binary under a hard timeout.

mod common;

use std::time::Duration;

use common::{demo, json, kairos};
use serde_json::Value;

const T: Duration = Duration::from_secs(120);
const INVERTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/plants/inverted-pendulum.toml");

fn sim(args: &[&str]) -> Value {
    let mut a = vec!["sim", "--json"];
    a.extend_from_slice(args);
    let out = kairos(&a, T);
    assert!(out.status.success(), "{a:?}: {}", String::from_utf8_lossy(&out.stderr));
    json(&out)
}

fn n(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} missing in {v}"))
}

/// The reference configuration of the noise target: pendulum, Riccati-optimal critic,
/// σ = 0.4, ε = 1e-3, Δmax = 2 s (the defaults but the critic).
const PI: [&str; 2] = ["--critic", "pi"];

#[test]
fn noise_does_not_make_the_self_triggers_chase_it() {
    let with = |t: &str, noise: &str| {
        let mut a = PI.to_vec();
        a.extend_from_slice(&["--trigger", t, "--noise", noise]);
        sim(&a)
    };
    let periodic = with("periodic", "0.01");
    let clean = with("predictive", "0");
    let noisy = with("predictive", "0.01");
    assert_eq!((noisy["noise"].as_f64(), noisy["seed"].as_u64()), (Some(0.01), Some(1)));
    assert_ne!(
        noisy["trajectory_hash"], clean["trajectory_hash"],
        "the noise reached the samples"
    );
    // The target: predictive ≤ 2× its noise-free samples at cost ≤ 1.03× periodic on the same
    // noisy world.
    assert!(
        n(&noisy, "samples") <= 2.0 * n(&clean, "samples"),
        "{} vs {}",
        noisy["samples"],
        clean["samples"]
    );
    assert!(
        n(&noisy, "cost") <= 1.03 * n(&periodic, "cost"),
        "cost {} vs periodic {}",
        noisy["cost"],
        periodic["cost"]
    );
    // The sensor-side checks (event, guarded) do not chase it either.
    for t in ["event", "guarded"] {
        let v = with(t, "0.01");
        assert!(n(&v, "samples") <= 2.0 * n(&clean, "samples"), "{t}: {}", v["samples"]);
        assert!(n(&v, "cost") <= 1.03 * n(&periodic, "cost"), "{t}: {}", v["cost"]);
    }
    // The same seed gives the same run, another seed another one.
    assert_eq!(with("predictive", "0.01")["trajectory_hash"], noisy["trajectory_hash"]);
    let mut a = PI.to_vec();
    a.extend_from_slice(&["--trigger", "predictive", "--noise", "0.01", "--seed", "2"]);
    assert_ne!(sim(&a)["trajectory_hash"], noisy["trajectory_hash"]);
}

#[test]
fn the_guard_sees_a_push_within_one_guard_period() {
    let with = |t: &str| {
        let mut a = PI.to_vec();
        a.extend_from_slice(&["--trigger", t, "--push", "20:0.5,0"]);
        sim(&a)
    };
    let guarded = with("guarded");
    let predictive = with("predictive");
    let reaction = |v: &Value| {
        v["pushes"][0]["reaction_s"]
            .as_f64()
            .expect("a sample followed the push")
    };
    assert_eq!(guarded["pushes"][0]["at_s"].as_f64(), Some(20.0));
    assert_eq!(guarded["pushes"][0]["dx"], serde_json::json!([0.5, 0.0]));
    assert!(
        reaction(&guarded) <= 0.05 + 1e-9,
        "guarded reacted after {} s",
        reaction(&guarded)
    );
    // Plain predictive sleeps through it (up to Δmax; here more than the guard period).
    assert!(
        reaction(&predictive) > 0.05 && reaction(&predictive) <= 2.0,
        "{}",
        reaction(&predictive)
    );
    assert!(n(&guarded, "samples") <= 1.2 * n(&predictive, "samples"));
    // Guard looks are counted apart from samples: they cost CPU, not messages.
    let looks = guarded["guard_wakeups"].as_u64().expect("guarded counts its looks");
    assert!(looks > 10 * guarded["samples"].as_u64().unwrap(), "{looks}");
    assert!(predictive["guard_wakeups"].is_null());
    // On the model itself, without noise or pushes, the guard never fires: guarded samples
    // exactly as predictive does.
    let mut a = PI.to_vec();
    a.extend_from_slice(&["--trigger", "guarded"]);
    let g = sim(&a);
    let mut a = PI.to_vec();
    a.extend_from_slice(&["--trigger", "predictive"]);
    assert_eq!(g["trajectory_hash"], sim(&a)["trajectory_hash"]);
}

/// The rows of `kairos robust` for `args`.
fn robust(args: &[&str]) -> Vec<Value> {
    let mut a = vec!["robust", "--json"];
    a.extend_from_slice(args);
    let out = kairos(&a, T);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    json(&out)["rows"].as_array().unwrap().clone()
}

fn failed(rows: &[Value], trigger: &str, kinds: &[&str]) -> Vec<String> {
    rows.iter()
        .filter(|r| r["trigger"] == trigger && kinds.contains(&r["kind"].as_str().unwrap()))
        .flat_map(|r| {
            r["checks"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|c| c["ok"] != true)
                .map(|c| format!("{} {}: {}", r["world"], r["kind"], c["name"]))
                .collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn the_self_triggers_hold_their_targets_off_the_model() {
    // Pendulum: every parameter ±20 %, noise 0.01, a push.
    let rows = robust(&[]);
    assert_eq!(
        rows.len(),
        4 * (1 + 8 + 1 + 1),
        "4 triggers × (matched, 8 mismatched, noise, push)"
    );
    for t in ["event", "predictive", "guarded"] {
        let f = failed(&rows, t, &["matched", "mismatch", "noise", "push"]);
        assert!(f.is_empty(), "{t} missed: {f:?}");
    }
    let samples = |world: &str, t: &str| {
        rows.iter()
            .find(|r| r["world"] == world && r["trigger"] == t && r["kind"] != "noise" && r["kind"] != "push")
            .map(|r| r["samples"].as_u64().unwrap())
            .unwrap()
    };
    // A mismatched world really is another plant: the samples move with it.
    assert_ne!(
        samples("pendulum:mass*1.2", "predictive"),
        samples("pendulum", "predictive")
    );
    // The open-loop unstable inverted pendulum, with the tighter σ it needs (docs/method.md).
    let rows = robust(&["--plant", INVERTED, "--sigma", "0.1"]);
    for t in ["event", "predictive", "guarded"] {
        let f = failed(&rows, t, &["matched", "mismatch", "push"]);
        assert!(f.is_empty(), "{t} missed on the inverted pendulum: {f:?}");
    }
}

#[test]
fn a_virtual_demo_off_the_model_is_bit_identical_to_sim() {
    let flags = [
        "--critic",
        "pi",
        "--trigger",
        "guarded",
        "--world",
        "pendulum:mass*1.2",
        "--noise",
        "0.01",
        "--seed",
        "3",
        "--push",
        "20:0.5,0",
        "--push",
        "35:0,-1",
    ];
    let mut a = vec!["--clock", "virtual", "--no-baseline"];
    a.extend_from_slice(&flags);
    let d = demo("wvirt", &a, T);
    let s = sim(&flags);
    assert_eq!(d["matches_sim"], true, "{d}");
    assert_eq!(d["samples"], s["samples"]);
    assert_eq!(d["trajectory_hash"], s["trajectory_hash"]);
    assert_eq!(d["cost"], s["cost"]);
    assert_eq!(d["guard_wakeups"], s["guard_wakeups"]);
    assert_eq!(d["pushes"], s["pushes"]);
    assert_eq!(
        (d["world"].as_str(), d["noise"].as_f64()),
        (Some("pendulum:mass*1.2"), Some(0.01))
    );
    assert_eq!(d["pushes"].as_array().map(Vec::len), Some(2));
    // Schedules carry u_k now; every one sent was received.
    assert_eq!(d["messages"]["schedule"]["sent"], d["messages"]["schedule"]["received"]);
}

#[test]
fn a_plant_file_s_named_parameters_change_its_world() {
    // mass*2 by override is the same world as a file that says mass = 1.0.
    let text = std::fs::read_to_string(INVERTED)
        .unwrap()
        .replace("mass = 0.5 ", "mass = 1.0 ");
    let dir = std::env::temp_dir().join(format!("kairos-world-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let heavy = dir.join("heavy.toml");
    std::fs::write(&heavy, text).unwrap();
    let over = format!("{INVERTED}:mass*2");
    let base = ["--plant", INVERTED, "--trigger", "predictive", "--sigma", "0.1"];
    let mut a = base.to_vec();
    a.extend_from_slice(&["--world", &over]);
    let by_override = sim(&a);
    let mut a = base.to_vec();
    a.extend_from_slice(&["--world", heavy.to_str().unwrap()]);
    let by_file = sim(&a);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(by_override["trajectory_hash"], by_file["trajectory_hash"]);
    assert_eq!(by_override["world"].as_str(), Some(over.as_str()));
    let matched = sim(&base);
    assert_ne!(matched["trajectory_hash"], by_override["trajectory_hash"]);
}

/// Exit 2 and one stderr line that starts with the flag.
fn refused(args: &[&str], field: &str) {
    let out = kairos(args, T);
    let err = String::from_utf8_lossy(&out.stderr).trim_end().to_string();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
    assert!(err.contains(field), "{args:?} should name {field}: {err}");
    assert!(out.stdout.is_empty(), "{args:?} printed a result");
}

#[test]
fn bad_worlds_noise_pushes_and_grids_are_refused_naming_the_flag() {
    for (a, field) in [
        (vec!["sim", "--world", "nope"], "--world"),
        (vec!["sim", "--world", "crane"], "--world"),
        (vec!["sim", "--world", "pendulum:mass=0"], "--world"),
        (
            vec!["sim", "--world", "pendulum:mas*2"],
            "mass, length, friction, gravity",
        ),
        (vec!["sim", "--world", "pendulum:mass*nan"], "--world"),
        (vec!["sim", "--world", "/nonexistent/w.toml"], "--world"),
        (vec!["sim", "--noise", "-1"], "--noise"),
        (vec!["sim", "--noise", "nan"], "--noise"),
        (vec!["sim", "--push", "20"], "--push"),
        (vec!["sim", "--push", "20:1"], "--push"),
        (vec!["sim", "--push", "60:1,0"], "--push"),
        (vec!["sim", "--push", "0:1,0"], "--push"),
        (vec!["sim", "--push", "x:1,0"], "--push"),
        (vec!["sim", "--push", "1:inf,0"], "--push"),
        (vec!["sim", "--guard-period", "0"], "--guard-period"),
        (vec!["sim", "--seed", "-1"], "-1"),
        (vec!["demo", "--world", "crane", "--run-id", "wbad"], "--world"),
        (vec!["sensor", "--push", "20:1", "--run-id", "wbad"], "--push"),
        (vec!["robust", "--mismatch", "0"], "--mismatch"),
        (vec!["robust", "--mismatch", "1"], "--mismatch"),
        (vec!["robust", "--noises", "0"], "--noises"),
        (vec!["robust", "--triggers", "periodic"], "--triggers"),
        (vec!["robust", "--trigger", "paper"], "--trigger"),
        (vec!["robust", "--noise", "0.1"], "--noise"),
        (vec!["robust", "--world", "crane"], "--world"),
    ] {
        refused(&a, field);
    }
}
