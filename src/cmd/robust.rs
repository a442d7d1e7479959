//! `kairos robust`: every trigger on worlds that are not the model — each named parameter of
//! the world off by ±`--mismatch`, measurement noise, a push — against the periodic loop on the
//! same world, judged against the targets of docs/method.md ("When the plant is not the
//! model"). One table (or `--json`, or `--out DIR` for `kairos plot`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use kairos_core::critic::CriticLaw;
use kairos_core::sim::simulate_world;
use kairos_core::trigger::TriggerKind;
use kairos_core::world::Push;
use kairos_core::{Plant, RunConfig, Setup, SimReport};
use serde::Serialize;

use super::progress::progress;
use super::sim::OutDir;
use crate::args::RunArgs;
use crate::error::{user, user_msg};

/// The flags of `kairos robust` beside the run flags.
#[derive(Debug, Clone, clap::Args)]
pub struct RobustArgs {
    /// Relative mismatch of each parameter: the worlds take every parameter × (1 ± M).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.2)]
    pub mismatch: f64,
    /// Noise levels σ_n of the noise rows (on the matched world).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, default_value = "0.01")]
    pub noises: Vec<f64>,
    /// The triggers compared (each against periodic on the same world).
    #[arg(long, value_delimiter = ',', default_value = "paper,event,predictive,guarded")]
    pub triggers: Vec<TriggerKind>,
}

/// What a row's world is.
#[derive(Debug, Clone, Serialize)]
struct Case {
    /// matched | mismatch | noise | push.
    kind: &'static str,
    /// The world spec (`pendulum:mass*1.2`).
    world: String,
    /// The parameter changed and its factor (mismatch rows).
    param: Option<String>,
    factor: Option<f64>,
    noise: f64,
    pushes: Vec<Push>,
}

/// One judged target.
#[derive(Debug, Clone, Serialize)]
struct Check {
    name: String,
    ok: bool,
}

/// One trigger on one world.
#[derive(Debug, Clone, Serialize)]
struct Row {
    #[serde(flatten)]
    case: Case,
    trigger: String,
    critic: String,
    samples: u64,
    /// Samples over the same trigger's on the reference world (matched; noise-free for noise
    /// rows; for push rows, predictive's under the same push).
    samples_ratio: f64,
    cost: f64,
    /// Cost over the periodic run's on the same world, same critic.
    cost_ratio: f64,
    status: String,
    settled: bool,
    periodic_status: String,
    periodic_samples: u64,
    reaction_s: Option<f64>,
    guard_wakeups: Option<u64>,
    checks: Vec<Check>,
}

/// `kairos robust [--mismatch M] [--noises …] [--triggers …] [--json] [--out DIR]`.
pub fn run(run: &RunArgs, args: &RobustArgs, json: bool, out: Option<PathBuf>) -> Result<ExitCode> {
    check_args(run, args)?;
    let m = args.mismatch;
    let cases = cases(run, args)?;
    // Every setup, the periodic references' too, is built (and so checked) before anything
    // runs; one periodic reference per world and critic.
    let mut plan = Vec::new();
    let mut bases: HashMap<(String, String), Setup> = HashMap::new();
    for case in &cases {
        for &t in &args.triggers {
            let s = setup(run, case, t)?;
            let key = (
                format!("{}|{}|{:?}", case.world, case.noise, case.pushes),
                s.critic.name().to_string(),
            );
            if !bases.contains_key(&key) {
                bases.insert(
                    key.clone(),
                    setup_with(run, case, TriggerKind::Periodic, Some(s.critic))?,
                );
            }
            plan.push((case.clone(), t, s, key));
        }
    }
    let out = out.map(|d| OutDir::prepare("--out", &d)).transpose()?;
    let bar = progress(Some((plan.len() + bases.len()) as u64), "robust", json);
    let mut periodic: HashMap<(String, String), SimReport> = HashMap::new();
    for (key, base) in &bases {
        bar.set_message(format!("robust: periodic on {}", key.0));
        periodic.insert(
            key.clone(),
            simulate_world(&mut base.controller.clone(), base.sim, &base.world),
        );
        bar.inc(1);
    }
    let mut runs = Vec::new();
    for (case, t, s, key) in plan {
        bar.set_message(format!("robust: {} on {}", t.name(), case.world));
        let r = simulate_world(&mut s.controller.clone(), s.sim, &s.world);
        runs.push((case, t, s, r, key));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let rows = judge(&runs, &periodic);
    let report = serde_json::json!({
        "plant": run.model.plant,
        "mismatch": m,
        "rows": rows,
        "all_ok": rows.iter().all(|r| r.checks.iter().all(|c| c.ok)),
        "missed": missed(&rows),
    });
    if let Some(dir) = out {
        let written = write(dir.path(), &rows, &report);
        dir.keep_if(written)?;
    }
    if json {
        println!("{}", serde_json::to_string(&crate::runfile::with_config(report))?);
    } else {
        print_table(&rows);
    }
    // A table of which no row ran to an `ok` end measured nothing: exit 3, as a run that
    // diverged does (a row that is not ok among others is the table's finding).
    Ok(crate::cmd::sim::exit_code(runs.iter().all(|r| r.3.status != "ok")))
}

/// The flags alone: `--mismatch`, `--noises`, `--triggers`, and no single-run flag that has a
/// list form here.
pub(crate) fn check_args(run: &RunArgs, args: &RobustArgs) -> Result<()> {
    refuse_single_run_flags(run)?;
    let m = args.mismatch;
    if !(m.is_finite() && m > 0.0 && m < 1.0) {
        return Err(user_msg(format!(
            "--mismatch: must be in (0, 1), got {}",
            kairos_core::error::shown(m)
        )));
    }
    if let Some(bad) = args.noises.iter().find(|s| !(s.is_finite() && **s > 0.0 && **s <= 1e6)) {
        return Err(user_msg(format!(
            "--noises: every level must be in (0, 1e6], got {}",
            kairos_core::error::shown(*bad)
        )));
    }
    // A value twice is a row twice (and, with --out, the same file written twice).
    if let Some(v) = args
        .noises
        .iter()
        .enumerate()
        .find_map(|(i, v)| args.noises[..i].contains(v).then_some(v))
    {
        return Err(user_msg(format!("--noises: {v} is given twice")));
    }
    if let Some(t) = args
        .triggers
        .iter()
        .enumerate()
        .find_map(|(i, t)| args.triggers[..i].contains(t).then_some(t))
    {
        return Err(user_msg(format!("--triggers: {} is given twice", t.name())));
    }
    if run.predict && !args.triggers.iter().any(|t| kairos_core::trigger::RULES.contains(t)) {
        return Err(user_msg(
            "--predict: gives the self-triggered form of relative, petc and dynamic, and --triggers lists none of them",
        ));
    }
    if args.triggers.contains(&TriggerKind::Periodic) {
        return Err(user_msg(
            "--triggers: periodic is the reference every row is compared with; list self-triggers",
        ));
    }
    Ok(())
}

/// The flags that set one run's world or trigger have list forms here.
fn refuse_single_run_flags(run: &RunArgs) -> Result<()> {
    if run.trigger.is_some() {
        return Err(user_msg("--trigger: robust compares several; use --triggers"));
    }
    if run.noise != 0.0 {
        return Err(user_msg("--noise: robust runs its own noise rows; use --noises"));
    }
    Ok(())
}

/// The worlds: matched, every parameter × (1 ± M), each noise level, a push.
fn cases(run: &RunArgs, args: &RobustArgs) -> Result<Vec<Case>> {
    let world = run.world.clone().unwrap_or_else(|| run.model.plant.clone());
    let w = Plant::load_as(&world, "--world").map_err(user)?;
    let case = |kind, world: String| Case {
        kind,
        world,
        param: None,
        factor: None,
        noise: 0.0,
        pushes: Vec::new(),
    };
    let mut v = vec![case("matched", world.clone())];
    let sep = if world.contains(':') { "," } else { ":" };
    for (name, _) in &w.params {
        for f in [1.0 - args.mismatch, 1.0 + args.mismatch] {
            let mut c = case("mismatch", format!("{world}{sep}{name}*{f}"));
            c.param = Some(name.clone());
            c.factor = Some(f);
            v.push(c);
        }
    }
    for &s in &args.noises {
        let mut c = case("noise", world.clone());
        c.noise = s;
        v.push(c);
    }
    let mut c = case("push", world.clone());
    c.pushes = if run.push.is_empty() {
        vec![default_push(&w, run)]
    } else {
        run.push.clone()
    };
    v.push(c);
    Ok(v)
}

/// A push at 40% of the run that moves the first state by half its initial value (0.5 when
/// that is 0): for the pendulum, 20:0.5,0.
fn default_push(w: &Plant, run: &RunArgs) -> Push {
    let t_end = run.t_end.unwrap_or(w.defaults.t_end_s);
    let mut dx = vec![0.0; w.n];
    dx[0] = match w.x0[0].abs() {
        0.0 => 0.5,
        a => 0.5 * a,
    };
    Push { at_s: 0.4 * t_end, dx }
}

/// The critic a trigger runs with unless `--critic` says: the paper's rule with the plant's
/// default (its Table I pairing, nested for the presets), the others with the Riccati-optimal
/// critic (pi) they are specified with.
fn critic_for(run: &RunArgs, t: TriggerKind) -> Option<CriticLaw> {
    match (run.critic, t) {
        // irl does not run with the paper's trigger (core/src/config.rs): its row keeps the
        // paper's own critic.
        (Some(CriticLaw::Irl), TriggerKind::Paper) => None,
        (Some(c), _) => Some(c),
        (None, TriggerKind::Paper) => None,
        (None, _) => Some(CriticLaw::Pi),
    }
}

fn setup(run: &RunArgs, case: &Case, t: TriggerKind) -> Result<Setup> {
    setup_with(run, case, t, critic_for(run, t))
}

/// The run of trigger `t` with `critic` on `case`'s world.
fn setup_with(run: &RunArgs, case: &Case, t: TriggerKind, critic: Option<CriticLaw>) -> Result<Setup> {
    let mut cfg: RunConfig = run.to_config();
    cfg.trigger = Some(t);
    // --predict is the self-triggered form of the literature's rules; the other rows (the
    // periodic reference among them) run as they are.
    cfg.predict = run.predict && kairos_core::trigger::RULES.contains(&t);
    // σ is chosen for the rows that have one (the periodic reference and paper have none).
    if matches!(t, TriggerKind::Periodic | TriggerKind::Paper) {
        cfg.sigma_auto = false;
        cfg.cost_budget = None;
    }
    cfg.critic = critic;
    // The paper's row runs with its own critic (critic_for): not extrapolated (refused with
    // eq. 35, core/src/config.rs), and --irl-b is irl's only.
    if t == TriggerKind::Paper {
        cfg.extrapolate = false;
    }
    if critic != Some(CriticLaw::Irl) {
        cfg.irl_b = None;
    }
    cfg.world = Some(case.world.clone());
    cfg.noise = case.noise;
    cfg.pushes = case.pushes.clone();
    Setup::build(&cfg).map_err(user)
}

type Ran = (Case, TriggerKind, Setup, SimReport, (String, String));

/// Each row with its ratios and its checks.
fn judge(runs: &[Ran], periodic: &HashMap<(String, String), SimReport>) -> Vec<Row> {
    let find = |kind: &str, t: TriggerKind| runs.iter().find(|r| r.0.kind == kind && r.1 == t).map(|r| &r.3);
    runs.iter()
        .map(|(case, t, s, r, key)| {
            let p = &periodic[key];
            let reference = match case.kind {
                "push" => find("push", TriggerKind::Predictive).or(find("matched", *t)),
                _ => find("matched", *t),
            };
            let samples_ratio = reference.map_or(f64::NAN, |m| r.samples as f64 / m.samples.max(1) as f64);
            let cost_ratio = r.cost / p.cost;
            let mut checks = vec![Check {
                name: "ok where periodic is ok".into(),
                ok: p.status != "ok" || r.status == "ok",
            }];
            let mut target = |name: String, ok: bool| checks.push(Check { name, ok });
            match case.kind {
                "matched" | "mismatch" => {
                    target("samples ≤ 2× matched".into(), samples_ratio <= 2.0);
                    target("cost ≤ 1.05× periodic".into(), cost_ratio <= 1.05);
                }
                "noise" => {
                    target("samples ≤ 2× noise-free".into(), samples_ratio <= 2.0);
                    target("cost ≤ 1.03× periodic".into(), cost_ratio <= 1.03);
                }
                _ if *t == TriggerKind::Guarded => {
                    let worst = r
                        .pushes
                        .iter()
                        .map(|p| p.reaction_s.unwrap_or(f64::INFINITY))
                        .fold(0.0, f64::max);
                    target(
                        format!("reaction ≤ {} s", s.trigger.guard_period_s),
                        worst <= s.trigger.guard_period_s + 1e-9,
                    );
                    target("samples ≤ 1.2× predictive".into(), samples_ratio <= 1.2);
                }
                _ => {}
            }
            Row {
                case: case.clone(),
                trigger: t.name().into(),
                critic: s.critic.name().into(),
                samples: r.samples,
                samples_ratio,
                cost: r.cost,
                cost_ratio,
                status: r.status.clone(),
                settled: r.settled,
                periodic_status: p.status.clone(),
                periodic_samples: p.samples,
                reaction_s: r.pushes.iter().filter_map(|p| p.reaction_s).reduce(f64::max),
                guard_wakeups: r.guard_wakeups,
                checks,
            }
        })
        .collect()
}

/// "trigger on world: check" for every check that failed.
fn missed(rows: &[Row]) -> Vec<String> {
    rows.iter()
        .flat_map(|r| {
            r.checks
                .iter()
                .filter(|c| !c.ok)
                .map(move |c| format!("{} on {} ({}): {}", r.trigger, r.case.world, r.case.kind, c.name))
        })
        .collect()
}

/// `robust.json` and `robust.csv`.
fn write(dir: &Path, rows: &[Row], report: &serde_json::Value) -> Result<()> {
    std::fs::write(dir.join("robust.json"), serde_json::to_string_pretty(report)?)?;
    let mut csv = String::from("kind,world,param,factor,noise,trigger,critic,samples,samples_ratio,cost,cost_ratio,status,periodic_status,reaction_s,guard_wakeups,ok\n");
    for r in rows {
        let o = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.case.kind,
            r.case.world,
            r.case.param.clone().unwrap_or_default(),
            o(r.case.factor),
            r.case.noise,
            r.trigger,
            r.critic,
            r.samples,
            r.samples_ratio,
            r.cost,
            r.cost_ratio,
            r.status,
            r.periodic_status,
            o(r.reaction_s),
            r.guard_wakeups.map_or(String::new(), |g| g.to_string()),
            r.checks.iter().all(|c| c.ok)
        );
    }
    std::fs::write(dir.join("robust.csv"), csv)?;
    Ok(())
}

/// `v` with `digits` decimals, or "-" when it is not a number (a row that diverged).
fn finite_or_dash(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "-".into()
    }
}

fn print_table(rows: &[Row]) {
    println!(
        "{:<34} {:<10} {:<7} {:>7} {:>6} {:>7} {:>9} {:>8} {:>7}  checks",
        "world", "trigger", "critic", "samples", "×ref", "cost×pe", "status", "react_s", "guard"
    );
    for r in rows {
        let what = match r.case.kind {
            "noise" => format!("{} σn={}", r.case.world, r.case.noise),
            "push" => format!("{} push", r.case.world),
            _ => r.case.world.clone(),
        };
        let failed: Vec<&str> = r.checks.iter().filter(|c| !c.ok).map(|c| c.name.as_str()).collect();
        println!(
            "{:<34} {:<10} {:<7} {:>7} {:>6} {:>7} {:>9} {:>8} {:>7}  {}",
            what,
            r.trigger,
            r.critic,
            r.samples,
            finite_or_dash(r.samples_ratio, 2),
            finite_or_dash(r.cost_ratio, 3),
            r.status,
            r.reaction_s.map_or("-".into(), |v| format!("{v:.3}")),
            r.guard_wakeups.map_or("-".into(), |g| g.to_string()),
            if failed.is_empty() {
                "ok".to_string()
            } else {
                format!("MISSED: {}", failed.join("; "))
            }
        );
    }
    println!("×ref: samples over the same trigger on the matched world (noise rows: noise-free; push rows: predictive under the push); cost×pe: over periodic on the same world");
}
