//! A critic that learns the plant (docs/learning.md): integral RL reaches the Riccati weights
//! of the world's linearisation where the model-based critic reaches the model's, offline and
//! online from W0; Bellman-error extrapolation makes the nested law converge in one run; a
//! virtual demo learns exactly as `sim`; bad input is refused. Targets asserted on the JSON.

mod common;

use std::time::Duration;

use common::{demo, json, kairos};
use serde_json::Value;

const T: Duration = Duration::from_secs(120);
/// A world whose f differs from the model's by 20 % (g is the same).
const HEAVIER_GRAVITY: &str = "pendulum:gravity*1.2";

fn run(args: &[&str]) -> Value {
    let out = kairos(args, T);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    json(&out)
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?} missing in {v}"))
}

fn rel(a: &Value, b: &Value) -> f64 {
    let (a, b): (Vec<f64>, Vec<f64>) = (
        serde_json::from_value(a.clone()).unwrap(),
        serde_json::from_value(b.clone()).unwrap(),
    );
    let d: f64 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

#[test]
fn offline_irl_reaches_the_worlds_care_where_model_based_pi_reaches_the_models() {
    // f only (gravity, friction), and g too (mass, length: g = 1/(m l²)) — offline IRL needs
    // neither.
    for world in [
        HEAVIER_GRAVITY,
        "pendulum:friction*2",
        "pendulum:mass*1.2",
        "pendulum:length*0.8",
    ] {
        let irl = run(&[
            "train", "--json", "--critic", "irl", "--world", world, "--region", "0.05",
        ]);
        let pi = run(&[
            "train", "--json", "--critic", "pi", "--world", world, "--region", "0.05",
        ]);
        assert_eq!(irl["critic"].as_str(), Some("irl"));
        assert!(irl["converged"].as_bool().unwrap());
        let e = f(&irl, &["error_vs_world_care"]);
        assert!(e <= 0.02, "{world}: irl {e:.4} off the world's CARE: {irl}");
        // The model-based critic lands on the model's CARE, far from the world's.
        let model_err = rel(&pi["weights"], &pi["riccati_weights"]);
        let world_err = rel(&pi["weights"], &irl["world_riccati_weights"]);
        assert!(model_err <= 0.01, "{world}: pi {model_err:.4} off the model's CARE");
        assert!(
            world_err >= 0.05,
            "{world}: pi only {world_err:.4} off the world's CARE"
        );
    }
    // Over a wide region there is no CARE to reach: IRL lands where policy iteration on the
    // world itself (f and g known) does, where g differs too (mass: 0.50 %).
    for world in [HEAVIER_GRAVITY, "pendulum:mass*1.2"] {
        let wide = run(&["train", "--json", "--critic", "irl", "--world", world, "--region", "1"]);
        let e = f(&wide, &["error_vs_world_pi"]);
        assert!(
            e <= 0.02,
            "{world}: irl {e:.4} off the world's policy iteration over ±1"
        );
    }
}

#[test]
fn online_irl_converges_from_w0_in_one_self_triggered_run_to_the_worlds_care() {
    let sim = |world: &str| {
        run(&[
            "sim",
            "--json",
            "--critic",
            "irl",
            "--trigger",
            "predictive",
            "--world",
            world,
        ])
    };
    let matched = sim("pendulum");
    let e = f(&matched, &["learning", "error_vs_world_care"]);
    assert!(e <= 0.05, "on the model: {e:.4} off its CARE");
    let heavy = sim(HEAVIER_GRAVITY);
    let (ew, em) = (
        f(&heavy, &["learning", "error_vs_world_care"]),
        f(&heavy, &["learning", "error_vs_model_care"]),
    );
    assert!(ew <= 0.05, "{ew:.4} off the world's CARE");
    assert!(em >= 0.08, "only {em:.4} off the model's: it did not learn the world");
    assert!(heavy["settled"].as_bool().unwrap());
    assert!(heavy["critic_updates"].as_u64().unwrap() >= 3);
    // f only (friction × 2: 2.55 % off the world's CARE, 16.5 % off the model's), and g too
    // (length × 0.8: g × 1.56, 3.81 % and 16.9 %): within the 5 % target (docs/learning.md).
    for world in ["pendulum:friction*2", "pendulum:length*0.8"] {
        let v = sim(world);
        let (ew, em) = (
            f(&v, &["learning", "error_vs_world_care"]),
            f(&v, &["learning", "error_vs_model_care"]),
        );
        assert!(ew <= 0.05, "{world}: {ew:.4} off the world's CARE");
        assert!(em >= 0.08, "{world}: only {em:.4} off the model's");
        assert!(v["settled"].as_bool().unwrap(), "{world}");
    }
    // mass × 1.2 (g × 0.83): 9.24 % off the world's CARE with the model's B, 2.45 % with the
    // estimated one (docs/learning.md, "Estimating B").
    let mass = sim("pendulum:mass*1.2");
    let ew = f(&mass, &["learning", "error_vs_world_care"]);
    assert!(ew <= 0.05, "mass × 1.2: {ew:.4} off the world's CARE");
    assert!(mass["settled"].as_bool().unwrap());
    // Its default trigger is predictive (the paper's is refused, see below), and a push or a
    // little noise does not stop it learning.
    let default = run(&["sim", "--json", "--critic", "irl"]);
    assert_eq!(default["trigger"].as_str(), Some("predictive"));
    for extra in [["--push", "3:1,-1"], ["--noise", "0.001"]] {
        let mut a = vec!["sim", "--json", "--critic", "irl"];
        a.extend_from_slice(&extra);
        let v = run(&a);
        let e = f(&v, &["learning", "error_vs_world_care"]);
        assert!(e <= 0.06, "{extra:?}: {e:.4} off the CARE");
        assert!(v["settled"].as_bool().unwrap(), "{extra:?}");
    }
    // The crane, 10 weights, from its W0.
    let crane = run(&[
        "sim",
        "--json",
        "--plant",
        "crane",
        "--critic",
        "irl",
        "--trigger",
        "predictive",
    ]);
    let e = f(&crane, &["learning", "error_vs_world_care"]);
    assert!(e <= 0.05, "crane: {e:.4} off its CARE");
}

/// `sim --critic irl` on `plant` in world `world` (extra flags after), its JSON.
fn irl_sim(plant: &str, world: &str, extra: &[&str]) -> Value {
    let mut a = vec!["sim", "--json", "--critic", "irl", "--plant", plant, "--world", world];
    a.extend_from_slice(extra);
    run(&a)
}

/// The worlds ±20 % in each of `params` of `plant`.
fn worlds(plant: &str, params: &[&str]) -> Vec<String> {
    let mut v = Vec::new();
    for p in params {
        for k in ["0.8", "1.2"] {
            v.push(format!("{plant}:{p}*{k}"));
        }
    }
    v
}

/// The inverted pendulum's plant file with an admissible W0 (2 × its CARE's weights: online
/// irl needs a stabilising initial policy, and the file has none).
fn inverted_pendulum_with_w0() -> (std::path::PathBuf, tempfile_dir::Dir) {
    let dir = tempfile_dir::Dir::new("irl-ip");
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/plants/inverted-pendulum.toml")).unwrap();
    let path = dir.0.join("ip.toml");
    std::fs::write(&path, format!("{src}\n[critic]\nw0 = [8.5, 2.55, 0.35]\n")).unwrap();
    (path, dir)
}

mod tempfile_dir {
    /// A directory removed when dropped.
    pub struct Dir(pub std::path::PathBuf);
    impl Dir {
        pub fn new(tag: &str) -> Dir {
            let d = std::env::temp_dir().join(format!("kairos-{tag}-{}", std::process::id()));
            std::fs::create_dir_all(&d).unwrap();
            Dir(d)
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

#[test]
fn online_irl_estimating_b_is_within_5_percent_of_every_20_percent_worlds_care() {
    // The targets of docs/learning.md, "Estimating B": one 50 s run from W0 on every ±20 %
    // world of the pendulum, the crane and the inverted pendulum file, the default `--irl-b
    // auto` (measured worst: 4.19 %, 3.06 %, 0.02 %). The excitation is reported.
    let pendulum = worlds("pendulum", &["mass", "length", "friction", "gravity"]);
    let crane = worlds("crane", &["cart_mass", "load_mass", "length", "gravity"]);
    let (ip, _dir) = inverted_pendulum_with_w0();
    let ip = ip.to_str().unwrap().to_string();
    let ip_worlds = worlds(&ip, &["mass", "length", "friction", "gravity"]);
    let runs = pendulum
        .iter()
        .map(|w| ("pendulum", w.as_str(), vec![]))
        .chain(crane.iter().map(|w| ("crane", w.as_str(), vec![])))
        .chain(
            ip_worlds
                .iter()
                .map(|w| (ip.as_str(), w.as_str(), vec!["--t-end", "50"])),
        );
    for (plant, world, extra) in runs {
        let v = irl_sim(plant, world, &extra);
        let e = f(&v, &["learning", "error_vs_world_care"]);
        assert!(e <= 0.05, "{world}: {e:.4} off the world's CARE");
        assert_eq!(v["learning"]["input_map"], "auto");
        assert!(f(&v, &["learning", "excitation"]) >= 1e-4, "{world}: {}", v["learning"]);
        assert!(v["settled"].as_bool().unwrap(), "{world}");
    }
    // The model's B misses where g differs: mass × 1.2 and length × 1.2 of the pendulum end
    // more than 5 % off with it (9.24 %, 10.7 %), the crane's length × 0.8 19.9 %.
    for (plant, world) in [
        ("pendulum", "pendulum:mass*1.2"),
        ("pendulum", "pendulum:length*1.2"),
        ("crane", "crane:length*0.8"),
    ] {
        let model = irl_sim(plant, world, &["--irl-b", "model"]);
        let e = f(&model, &["learning", "error_vs_world_care"]);
        assert!(e > 0.05, "{world}: with the model's B only {e:.4} off");
        assert_eq!(model["learning"]["excitation"], Value::Null);
    }
}

#[test]
fn irl_says_when_the_intervals_do_not_determine_b() {
    // Generated linear plants from their file's W0 (twice the CARE's weights), 50 s: at n = 4
    // irl lands on the CARE; at n = 8 its 79 intervals do not determine the 36 weights (the
    // value's excitation ~5e-11, below 1e-6); at n = 16 it never holds the 272 intervals its
    // 136 weights need. Each says so in `learning`, none diverges.
    let dir = tempfile_dir::Dir::new("irl-lin");
    let plant = |n: &str| {
        let out = kairos(&["plant", "--linear", n, "--seed", "1"], T);
        assert!(out.status.success());
        let path = dir.0.join(format!("lin{n}.toml"));
        std::fs::write(&path, &out.stdout).unwrap();
        path.to_str().unwrap().to_string()
    };
    let (p4, p8, p16) = (plant("4"), plant("8"), plant("16"));
    let four = irl_sim(&p4, &p4, &["--t-end", "50"]);
    assert!(
        f(&four, &["learning", "error_vs_world_care"]) <= 0.05,
        "{}",
        four["learning"]
    );
    let eight = irl_sim(&p8, &p8, &["--t-end", "50"]);
    let l = &eight["learning"];
    assert_eq!(eight["critic_updates"].as_u64(), Some(0), "{l}");
    assert!(l["evaluations_undetermined"].as_u64() > Some(0), "{l}");
    assert!(f(&eight, &["learning", "value_excitation"]) < 1e-6, "{l}");
    assert!(l["intervals_held"].as_u64() >= l["intervals_needed"].as_u64(), "{l}");
    let sixteen = irl_sim(&p16, &p16, &["--t-end", "50"]);
    let l = &sixteen["learning"];
    assert_eq!(sixteen["critic_updates"].as_u64(), Some(0), "{l}");
    assert!(l["intervals_held"].as_u64() < l["intervals_needed"].as_u64(), "{l}");
    assert_eq!(l["intervals_needed"].as_u64(), Some(272));
    for v in [&four, &eight, &sixteen] {
        assert_eq!(v["status"], "ok", "{}", v["status_reason"]);
    }
    // The periodic pendulum: 50 ms holds differ from the policy by too little to tell B from
    // A (excitation ~1e-8): `estimate` refuses (200 times), `auto` starts with the model's B
    // and learns (4.95 % off the CARE).
    let periodic = |map: &str| irl_sim("pendulum", "pendulum", &["--trigger", "periodic", "--irl-b", map]);
    let (strict, auto) = (periodic("estimate"), periodic("auto"));
    assert_eq!(strict["critic_updates"].as_u64(), Some(0));
    assert!(f(&strict, &["learning", "excitation"]) < 1e-4);
    assert!(
        strict["learning"]["updates_refused"].as_u64() > Some(100),
        "{}",
        strict["learning"]
    );
    assert!(
        auto["learning"]["model_b_updates"].as_u64() >= Some(1),
        "{}",
        auto["learning"]
    );
    assert!(auto["critic_updates"].as_u64() > Some(0));
    assert!(f(&auto, &["learning", "error_vs_world_care"]) <= 0.05);
}

#[test]
fn with_noise_the_estimated_b_and_its_instrument_beat_the_models_b_but_miss_5_percent() {
    // --noise 0.01, seeds 1–5: 4.34–8.29 % off the CARE with the estimated B and the
    // instrumental-variable evaluation, 7.70–11.52 % with the model's B (docs/learning.md).
    // The 5 % target is missed; this fences the present values.
    for seed in ["1", "2", "3", "4", "5"] {
        let flags = ["--noise", "0.01", "--seed", seed];
        let auto = irl_sim("pendulum", "pendulum", &flags);
        let mut m = flags.to_vec();
        m.extend_from_slice(&["--irl-b", "model"]);
        let model = irl_sim("pendulum", "pendulum", &m);
        let (ea, em) = (
            f(&auto, &["learning", "error_vs_world_care"]),
            f(&model, &["learning", "error_vs_world_care"]),
        );
        assert!(ea < 0.09, "seed {seed}: {ea:.4} off");
        assert!(ea < em, "seed {seed}: estimated {ea:.4}, model's B {em:.4}");
        assert!(auto["settled"].as_bool().unwrap());
    }
}

#[test]
fn the_learning_critics_on_the_robustness_worlds() {
    // `kairos robust --critic irl` and `--critic nested --extrapolate`: every self-trigger
    // settles, ok, on the eight ±20 % pendulum worlds. The target — each at ≤ 1.10× periodic's
    // cost with the same critic on the same world — is missed on some (measured worst: irl
    // 1.230 at length × 0.8, extrapolated nested 1.154 at length × 0.8; docs/results.md): this
    // fences those. The paper's row keeps its own critic, unextrapolated.
    for (flags, worst) in [
        (vec!["--critic", "irl"], 1.25),
        (vec!["--critic", "nested", "--extrapolate"], 1.17),
    ] {
        let mut a = vec!["robust", "--json"];
        a.extend_from_slice(&flags);
        let v = run(&a);
        let rows = v["rows"].as_array().expect("rows");
        let mismatched: Vec<&Value> = rows
            .iter()
            .filter(|r| r["kind"] == "mismatch" && r["trigger"] != "paper")
            .collect();
        assert_eq!(mismatched.len(), 24, "{flags:?}: 3 triggers × 8 worlds");
        for r in mismatched {
            assert_eq!(r["status"], "ok", "{flags:?}: {r}");
            assert!(r["settled"].as_bool().unwrap(), "{flags:?}: {r}");
            assert!(f(r, &["cost_ratio"]) < worst, "{flags:?}: {r}");
        }
        let paper = rows.iter().find(|r| r["trigger"] == "paper").expect("a paper row");
        assert_eq!(paper["critic"], "nested");
        assert_eq!(paper["status"], "ok", "{paper}");
    }
}

#[test]
fn extrapolation_makes_the_nested_law_converge_from_w0_in_one_run() {
    let nested = |extra: &[&str]| {
        let mut a = vec!["sim", "--json", "--critic", "nested", "--trigger", "predictive"];
        a.extend_from_slice(extra);
        run(&a)
    };
    let plain = nested(&[]);
    let ex = nested(&["--extrapolate"]);
    let (ep, ee) = (
        f(&plain, &["learning", "error_vs_model_care"]),
        f(&ex, &["learning", "error_vs_model_care"]),
    );
    assert!(ep > 0.5, "the plain nested law was expected not to converge: {ep:.4}");
    assert!(ee <= 0.05, "with extrapolation {ee:.4} off the CARE");
    assert_eq!(ex["learning"]["extrapolate"].as_u64(), Some(32));
    assert!(f(&ex, &["hjb_residual"]) < 0.5 * f(&plain, &["hjb_residual"]));
}

#[test]
fn a_virtual_demo_learns_by_irl_exactly_as_sim() {
    let flags = ["--critic", "irl", "--trigger", "predictive", "--world", HEAVIER_GRAVITY];
    let mut a = vec!["sim", "--json"];
    a.extend_from_slice(&flags);
    let s = run(&a);
    let mut d_flags = flags.to_vec();
    d_flags.extend_from_slice(&["--clock", "virtual"]);
    let d = demo("irl", &d_flags, T);
    assert_eq!(d["trajectory_hash"], s["trajectory_hash"]);
    assert_eq!(d["samples"], s["samples"]);
    assert_eq!(d["weights"], s["weights"]);
    assert_eq!(d["critic_updates"], s["critic_updates"]);
    assert_eq!(
        d["learning"]["error_vs_world_care"],
        s["learning"]["error_vs_world_care"]
    );
}

#[test]
fn learning_flags_that_do_not_apply_are_refused_naming_them() {
    for (a, field) in [
        (vec!["sim", "--critic", "pi", "--extrapolate"], "--extrapolate"),
        (vec!["sim", "--critic", "irl", "--extrapolate"], "--extrapolate"),
        (vec!["sim", "--critic", "fixed", "--extrapolate"], "--extrapolate"),
        (vec!["sim", "--critic", "nested", "--irl-b", "model"], "--irl-b"),
        (vec!["sim", "--extrapolate", "--trigger", "paper"], "--extrapolate"),
        (vec!["sim", "--critic", "irl", "--irl-b", "modle"], "modle"),
        (
            vec!["demo", "--critic", "pi", "--irl-b", "estimate", "--run-id", "lbadb"],
            "--irl-b",
        ),
        (vec!["train", "--critic", "nested"], "--critic"),
        (vec!["sim", "--critic", "irll"], "irl"),
        (vec!["sim", "--critic", "irl", "--trigger", "paper"], "--critic irl"),
        (
            vec![
                "train", "--critic", "irl", "--plant", "crane", "--basis", "paper", "--region", "0.1",
            ],
            "--region",
        ),
        (
            vec!["demo", "--critic", "pi", "--extrapolate", "--run-id", "lbad"],
            "--extrapolate",
        ),
    ] {
        let out = kairos(&a, T);
        let err = String::from_utf8_lossy(&out.stderr).trim_end().to_string();
        assert_eq!(out.status.code(), Some(2), "{a:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{a:?}: {err}");
        assert!(err.contains(field), "{a:?} should name {field}: {err}");
        assert!(out.stdout.is_empty(), "{a:?} printed a result");
    }
}
