//! The three roles in one process, one thread each, over iceoryx2's in-process `local`
//! service and the virtual clock: the same role code as the processes of `kairos demo`, with
//! no process, no /dev/shm and no wall-clock pace. Each run must equal `kairos sim`.

use std::thread;
use std::time::{Duration, Instant};

use kairos_core::trigger::TriggerKind;
use kairos_core::{simulate, RunConfig, Setup};
use kairos_link::{ClockMode, Local, LoopOptions, RunScope, SafeMode};

mod common;

fn opts() -> LoopOptions {
    LoopOptions {
        margin: Duration::from_millis(50),
        safe: SafeMode::Zero,
        checkpoint: false,
        resume: false,
        supervised: false,
        restarts: false,
        prewake: false,
        prewake_budget: kairos_link::prewake::DEFAULT_BUDGET,
        clock: ClockMode::Virtual,
        speed: 1.0,
        startup_timeout: Duration::from_secs(20),
        peer_timeout: Duration::from_secs(20),
        trace: false,
        rt: None,
    }
}

fn setup(trigger: TriggerKind, t_end: f64) -> Setup {
    let mut c = RunConfig::new("pendulum");
    c.trigger = Some(trigger);
    c.t_end_s = Some(t_end);
    Setup::build(&c).expect("preset builds")
}

/// Run the three roles as threads of this process; returns (sensor, controller, actuator).
fn run_in_process(
    tag: &str,
    setup: &Setup,
) -> (
    kairos_sensor::SensorReport,
    kairos_controller::ControllerReport,
    kairos_actuator::ActuatorReport,
) {
    let id = common::run_id(tag);
    let root = common::root(&id);
    let scope = RunScope::new(&id, &root).expect("scope");
    let o = opts();
    let (a, c, s) = thread::scope(|t| {
        let a = t.spawn(|| {
            let node = scope.node_of::<Local>("actuator").expect("node");
            kairos_actuator::run_on(&node, &scope, setup, o, Instant::now()).expect("actuator")
        });
        let c = t.spawn(|| {
            let node = scope.node_of::<Local>("controller").expect("node");
            kairos_controller::run_on(&node, &scope, setup, o, Instant::now()).expect("controller")
        });
        let s = t.spawn(|| {
            let node = scope.node_of::<Local>("sensor").expect("node");
            kairos_sensor::run_on(&node, &scope, setup, o, Instant::now()).expect("sensor")
        });
        (a.join().unwrap(), c.join().unwrap(), s.join().unwrap())
    });
    scope.cleanup();
    let _ = std::fs::remove_dir_all(&root);
    (s, c, a)
}

#[test]
fn the_roles_in_one_process_reproduce_the_simulator_for_every_trigger() {
    for (k, trigger) in [
        TriggerKind::Paper,
        TriggerKind::Periodic,
        TriggerKind::Predictive,
        TriggerKind::Event,
    ]
    .into_iter()
    .enumerate()
    {
        let st = setup(trigger, 5.0);
        let sim = simulate(&mut st.controller.clone(), st.sim);
        let (s, c, a) = run_in_process(&format!("local{k}"), &st);
        for e in [&s.error, &c.error, &a.error] {
            assert_eq!(e, &None, "{trigger:?}");
        }
        assert_eq!(c.trajectory_hash, sim.trajectory_hash, "{trigger:?}");
        assert_eq!(c.samples, sim.samples, "{trigger:?}");
        assert_eq!(a.cost.to_bits(), sim.cost.to_bits(), "{trigger:?}");
        assert_eq!(c.weights, sim.weights, "{trigger:?}");
        // Every message sent was received, and the sensor woke once per look.
        assert_eq!(s.sample_sent, c.sample_received, "{trigger:?}");
        assert_eq!(c.command_sent, a.command_received, "{trigger:?}");
        assert_eq!(c.schedule_sent, s.schedule_received, "{trigger:?}");
        assert_eq!(s.tick_sent, a.tick_received, "{trigger:?}");
        assert_eq!(a.applied, c.samples, "{trigger:?}");
        if trigger != TriggerKind::Event {
            // A scheduled sensor looks at the plant only at the instants it transmits.
            assert_eq!(s.wakeups, s.sample_sent, "{trigger:?}");
        } else {
            assert!(s.wakeups > 10 * s.sample_sent, "{trigger:?}: {} looks", s.wakeups);
        }
    }
}
