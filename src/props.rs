//! Property test of the command line: generated argv from the real flags with hostile values
//! (zero, negative, NaN, infinities, huge, empty, flag-like, non-numeric, very long) go through
//! parsing and every check a command runs before it starts anything. None may panic, and each
//! must be decided within 2 s.

use std::time::{Duration, Instant};

use clap::Parser;
use proptest::prelude::*;

use crate::cli::{Cli, Cmd};

const SUBCOMMANDS: &[&str] = &[
    "sim",
    "sweep",
    "train",
    "demo",
    "sensor",
    "controller",
    "actuator",
    "bench",
    "plot",
    "robust",
    "watch",
    "link",
    "fleet",
    "plant",
];

/// Every long flag of every subcommand, read from the command line's own definition (so a
/// flag added later is generated too), and the few the hand list had that clap spells alike.
fn flags() -> Vec<String> {
    use clap::CommandFactory;
    let mut v: Vec<String> = Cli::command()
        .get_subcommands()
        .flat_map(|s| {
            s.get_arguments()
                .filter_map(|a| a.get_long())
                .map(|l| format!("--{l}"))
                .collect::<Vec<_>>()
        })
        .collect();
    v.sort();
    v.dedup();
    v
}

const VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "0.5",
    "1e-3",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "1e200",
    "4000000000",
    "18446744073709551616",
    "",
    " ",
    "-",
    "--",
    "-x",
    "abc",
    "pendulum",
    "crane",
    "/dev/null",
    "/proc/self",
    "/nonexistent/plant.toml",
    "paper",
    "event",
    "predictive",
    "periodic",
    "pi",
    "fixed",
    "irl",
    "faithful",
    "W0",
    "lqr",
    "virtual",
    "realtime",
    "hold",
    "kill-controller@1",
    "pendulum:mass*1.2",
    "crane:length=0",
    "pendulum:nope*2",
    "20:0.5,0",
    "1e300:1,1",
    "guarded",
    "paper,guarded",
    "kill-sensor@0",
    "kill-actuator@1e9",
    "on-failure",
    "0.1,0.2",
    "1,,2",
    "x y",
    "é",
    "\u{0}",
    "16",
    "17",
];

fn arg() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => proptest::sample::select(flags()),
        3 => proptest::sample::select(VALUES).prop_map(str::to_string),
        1 => "[ -~]{0,12}",
        1 => proptest::num::f64::ANY.prop_map(|x| x.to_string()),
        1 => proptest::collection::vec(proptest::sample::select(&['1', 'e', '-', '9', '.'][..]), 300)
            .prop_map(|v| v.into_iter().collect::<String>()),
    ]
}

/// A flag and a value for it (most generated lines are pairs, so that many parse and reach
/// the checks), or one lone word.
fn words() -> impl Strategy<Value = Vec<String>> {
    prop_oneof![
        4 => (proptest::sample::select(flags()), arg()).prop_map(|(f, v)| vec![f, v]),
        1 => arg().prop_map(|a| vec![a]),
    ]
}

/// Command lines that parsed and went through the checks.
static CHECKED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Everything a command checks before it starts a run, a process or a file.
fn check(cmd: &Cmd) {
    let build = |run: &crate::args::RunArgs| {
        // Training states are bounded (10⁶) but a large set is seconds of real work, not a
        // hang: the generator keeps `--states` among the values above, whose largest the
        // bound refuses.
        let _ = kairos_core::Setup::build(&run.to_config());
    };
    match cmd {
        Cmd::Sim { run, .. } | Cmd::Sweep { run, .. } => build(run),
        Cmd::Train { run, .. } => {
            let _ = kairos_core::Setup::build(&run.to_config());
        }
        Cmd::Demo { run, lp, .. }
        | Cmd::Fleet { run, lp, .. }
        | Cmd::Sensor { run, lp }
        | Cmd::Controller { run, lp }
        | Cmd::Actuator { run, lp } => {
            build(run);
            let _ = crate::options::loop_options(lp, 1.0);
            if let Some(id) = &lp.run_id {
                let _ = kairos_link::check_run_id(id);
            }
        }
        Cmd::Robust { run, robust, .. } => {
            let _ = crate::cmd::robust::check_args(run, robust);
            build(run);
        }
        Cmd::Watch { run_id, root, wait, .. } => {
            // The flags' checks only: watching waits for a run, which is not a check.
            let _ = crate::cmd::watch::check_flags(run_id, root.as_deref(), *wait);
        }
        Cmd::Plant(args) => {
            let _ = crate::cmd::plant::check(args);
        }
        Cmd::Link { .. } => {
            if let Some(a) = cmd.link_args() {
                let _ = crate::cmd::link::check(&a);
            }
        }
        Cmd::Plot { .. } | Cmd::Bench(_) | Cmd::FleetController { .. } | Cmd::NetFloor { .. } => {}
    }
}

#[test]
fn the_generator_knows_every_flag_of_every_subcommand() {
    use clap::CommandFactory;
    let all = flags();
    for sub in Cli::command().get_subcommands() {
        for a in sub.get_arguments().filter_map(|a| a.get_long()) {
            assert!(all.contains(&format!("--{a}")), "{} --{a}", sub.get_name());
        }
    }
    // Among them the run, loop, fleet, bench and plot flags (a sample, so that a change in how
    // the list is read cannot make it empty).
    for f in [
        "--plant",
        "--speed",
        "--loops",
        "--find-max",
        "--mode-seconds",
        "--t-max",
        "--listen",
        "--prewake-budget",
    ] {
        assert!(all.iter().any(|g| g == f), "{f} missing from {all:?}");
    }
}

#[test]
fn no_generated_command_line_panics_or_hangs() {
    no_command_line_panics_or_hangs();
    // And the property was not vacuous: many lines parsed and went through the checks.
    let n = CHECKED.load(std::sync::atomic::Ordering::Relaxed);
    assert!(
        n >= 1_000,
        "only {n} of 10⁴ generated command lines parsed: the generator is too hostile"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 10_000, failure_persistence: None, ..ProptestConfig::default() })]

    fn no_command_line_panics_or_hangs(
        sub in proptest::sample::select(SUBCOMMANDS),
        rest in proptest::collection::vec(words(), 0..5),
    ) {
        let mut argv = vec!["kairos".to_string(), sub.to_string()];
        argv.extend(rest.into_iter().flatten());
        let t0 = Instant::now();
        if let Ok(cli) = Cli::try_parse_from(&argv) {
            check(&cli.cmd);
            CHECKED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        prop_assert!(t0.elapsed() < Duration::from_secs(2), "{argv:?} took {:?}", t0.elapsed());
    }
}
