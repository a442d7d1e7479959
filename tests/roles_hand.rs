//! Roles started by hand (`kairos sensor|controller|actuator`) take the defaults `kairos demo`
//! gives its roles. In a file of its own: a lockstep run is a burst of CPU, which beside the
//! realtime pre-wake test of tests/loop_e2e.rs (run in parallel within one test binary) makes
//! that loop late. Own run id and root, a hard timeout, nothing left behind (tests/common).

mod common;

use std::time::Duration;

use common::{kairos, root, run_id};

#[test]
fn roles_started_by_hand_take_the_demos_default_speed() {
    // t_end 21 s: the demo's default speed is 2·21/14 = 3. Two roles are given --speed 3, the
    // sensor none: they agree on the run (the speed is part of its fingerprint) only if the
    // sensor's default is the demo's (it was 1: the sensor was refused as a mismatch).
    let id = run_id("hspeed");
    let root = root(&id);
    let root_s = root.to_str().unwrap().to_string();
    let handles: Vec<_> = ["actuator", "controller", "sensor"]
        .into_iter()
        .map(|role| {
            let (id, root_s) = (id.clone(), root_s.clone());
            std::thread::spawn(move || {
                let mut args = vec![
                    role, "--run-id", &id, "--root", &root_s, "--clock", "virtual", "--t-end", "21",
                ];
                if role != "sensor" {
                    args.extend(["--speed", "3"]);
                }
                (role, kairos(&args, Duration::from_secs(60)))
            })
        })
        .collect();
    for h in handles {
        let (role, out) = h.join().unwrap();
        assert!(out.status.success(), "{role}: {}", String::from_utf8_lossy(&out.stderr));
    }
    assert!(!root.exists() || std::fs::read_dir(&root).unwrap().next().is_none());
    let _ = std::fs::remove_dir_all(&root);
}
