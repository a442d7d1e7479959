//! Configurations that used to hang, panic or abort are refused with a ConfigError whose
//! field is the flag or plant-file field at fault.

use kairos_core::critic::CriticLaw;
use kairos_core::trigger::TriggerKind;
use kairos_core::{ConfigError, Plant, RunConfig, Setup};

fn field(cfg: &RunConfig) -> String {
    match Setup::build(cfg) {
        Err(ConfigError::Invalid { field, .. }) => field,
        Err(other) => panic!("not a field error: {other}"),
        Ok(_) => panic!("accepted: {cfg:?}"),
    }
}

fn with(f: impl FnOnce(&mut RunConfig)) -> RunConfig {
    let mut c = RunConfig::new("pendulum");
    f(&mut c);
    c
}

#[test]
fn region_states_and_intervals_have_bounds() {
    assert_eq!(field(&with(|c| c.region = Some(1e200))), "--region");
    assert_eq!(field(&with(|c| c.region = Some(1e7))), "--region");
    assert_eq!(
        field(&with(|c| {
            c.critic = Some(CriticLaw::Pi);
            c.states = 4_000_000_000;
        })),
        "--states"
    );
    for kind in [TriggerKind::Event, TriggerKind::Predictive] {
        assert_eq!(
            field(&with(|c| {
                c.trigger = Some(kind);
                c.max_interval_s = 1e300;
            })),
            "--max-interval"
        );
    }
    assert_eq!(field(&with(|c| c.period_s = Some(1e300))), "--period");
    assert_eq!(
        field(&with(|c| {
            c.t_end_s = Some(1.0);
            c.dt_s = 1e-12;
        })),
        "--t-end"
    );
    // The bounds leave the defaults and the largest accepted run alone.
    assert!(Setup::build(&with(|c| c.region = Some(1e6))).is_ok());
    assert!(Setup::build(&with(|c| c.t_end_s = Some(1e6))).is_ok());
}

#[test]
fn a_plant_singular_inside_the_estimation_box_is_refused() {
    let text =
        "name = \"t\"\nx0 = [1.0, -1.0]\n[dynamics]\nf = [\"x2\", \"-x1 + 1/(x1 - 0.5)\"]\ng = [[\"0\"], [\"1\"]]\n";
    let plant = Plant::from_toml(text).unwrap();
    let cfg = RunConfig::new("unused");
    match Setup::build_with(&cfg, plant) {
        Err(ConfigError::Invalid { field, reason }) => {
            assert_eq!(field, "dynamics.f[1]", "{reason}");
            assert!(reason.contains("not finite"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_training_state_where_g_blows_up_is_refused() {
    // g is finite at the grid the constants use (|x0| box) but not at every training state
    // of a wider region: the training states are checked too.
    let text = "name = \"t\"\nx0 = [0.1, -0.1]\n[dynamics]\nf = [\"x2\", \"-x1 - x2\"]\ng = [[\"0\"], [\"1 + exp(100*x1)\"]]\n";
    let plant = Plant::from_toml(text).unwrap();
    let mut cfg = RunConfig::new("unused");
    cfg.region = Some(1.0);
    match Setup::build_with(&cfg, plant) {
        Err(ConfigError::Invalid { field, .. }) => assert_eq!(field, "dynamics.g[1][0]"),
        other => panic!("{other:?}"),
    }
}
