//! Plants of up to MAX_N = 16 states through the binary: `kairos plant --linear N` prints the
//! same stabilisable plant for the same seed, `kairos train` on it lands on the CARE, and a
//! virtual demo at n = 16 is bit-identical to `kairos sim` (the wire carries 16 states). No
//! timings here: docs/bench-dimension.md has them.

mod common;

use std::time::Duration;

use common::{json, kairos};
use kairos_core::linalg::{is_hurwitz, rel_dist};
use kairos_core::Plant;

/// `kairos plant --linear N --seed S`'s stdout, which must succeed.
fn plant_text(n: &str, seed: &str) -> String {
    let out = kairos(&["plant", "--linear", n, "--seed", seed], Duration::from_secs(30));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("utf-8")
}

/// The plant file of n states and `seed` in a directory of the test's own.
fn plant_file(tag: &str, n: usize, seed: u64) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("kt-dim-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("linear-{n}.toml"));
    std::fs::write(&path, plant_text(&n.to_string(), &seed.to_string())).unwrap();
    path
}

#[test]
fn the_generator_is_deterministic_per_seed_and_its_pair_is_stabilisable() {
    for n in [1, 7, 16] {
        let a = plant_text(&n.to_string(), "5");
        assert_eq!(a, plant_text(&n.to_string(), "5"), "n {n}: same seed, another file");
        assert_ne!(a, plant_text(&n.to_string(), "6"), "n {n}: another seed, the same file");
        let p = Plant::from_toml(&a).unwrap_or_else(|e| panic!("n {n}: {e}\n{a}"));
        assert_eq!(p.n, n);
        let (a_m, b_m) = p.linearize();
        let care = kairos_core::riccati::care(&a_m, &b_m, &p.q, &p.r).expect("the CARE solves");
        let closed = &a_m - &b_m * &p.r_inv * b_m.transpose() * care;
        assert!(is_hurwitz(&closed), "n {n}: the LQR closed loop is not Hurwitz");
    }
}

#[test]
fn train_at_sixteen_states_is_within_one_percent_of_the_care() {
    let path = plant_file("train", 16, 1);
    let out = kairos(
        &["train", "--plant", path.to_str().unwrap(), "--json"],
        Duration::from_secs(120),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r = json(&out);
    let floats = |k: &str| -> Vec<f64> {
        r[k].as_array()
            .unwrap_or_else(|| panic!("{k}: {r}"))
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (w, care) = (floats("weights"), floats("riccati_weights"));
    assert_eq!((w.len(), care.len()), (136, 136), "the quadratic basis of 16 states");
    assert_eq!(r["converged"], true);
    assert_eq!(r["positive_definite"], true);
    let err = rel_dist(&w, &care);
    assert!(err < 0.01, "weights {:.3} % off the CARE", 100.0 * err);
    let _ = std::fs::remove_dir_all(path.parent().unwrap());
}

#[test]
fn a_virtual_demo_at_sixteen_states_is_sim_bit_for_bit() {
    let path = plant_file("demo", 16, 1);
    let plant = path.to_str().unwrap();
    let out = kairos(&["sim", "--plant", plant, "--json"], Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = json(&out);
    assert_eq!(s["status"], "ok", "{s}");
    let r = common::demo(
        "dim16",
        &["--clock", "virtual", "--plant", plant, "--no-baseline"],
        Duration::from_secs(120),
    );
    assert_eq!(r["status"], "ok", "{r}");
    assert!(r["samples"].as_u64().unwrap() > 1);
    assert_eq!(r["samples"], s["samples"]);
    assert_eq!(
        r["trajectory_hash"], s["trajectory_hash"],
        "virtual demo at n = 16 != sim"
    );
    assert_eq!(r["cost"], s["cost"]);
    for svc in ["sample", "command", "schedule"] {
        let m = &r["messages"][svc];
        assert_eq!(m["sent"], m["received"], "{svc}: {m}");
    }
    let _ = std::fs::remove_dir_all(path.parent().unwrap());
}

#[test]
fn bad_plant_flags_exit_2_with_one_line_naming_the_flag() {
    // (arguments, the flag the line names, what else it says)
    let cases: &[(&[&str], &str, &str)] = &[
        (&["--linear", "0"], "--linear", "1..=16"),
        (&["--linear", "17"], "--linear", "1..=16"),
        (&["--linear", "100000000000000000000"], "--linear", "invalid value"),
        (&["--linear", "abc"], "--linear", "invalid value"),
        (&["--linear", "-3"], "--linear", "invalid value"),
        (&["--linear", "4", "--seed", "x"], "--seed", "invalid value"),
        (&[], "--linear", "not provided"),
    ];
    for (args, flag, says) in cases {
        let mut a = vec!["plant"];
        a.extend_from_slice(args);
        let out = kairos(&a, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: not one line: {err}");
        assert!(
            err.contains(flag) && err.contains(says),
            "{args:?}: '{err}' does not name {flag} ({says})"
        );
        assert!(
            out.stdout.is_empty(),
            "{args:?}: wrote {}",
            String::from_utf8_lossy(&out.stdout)
        );
    }
}
