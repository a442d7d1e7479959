//! JSON reports and CSV traces of single-process runs.

use std::fs;
use std::path::Path;

use anyhow::{Context, Result};
use kairos_core::sim::SimReport;
use kairos_core::train::{hjb_residual, training_states, TrainOptions};
use kairos_core::{trace, Setup};
use serde_json::{json, Value};

/// The HJB residual of `w` over the run's region (2000 states, fixed seed).
pub fn residual_of(setup: &Setup, w: &[f64]) -> f64 {
    hjb_residual(&setup.plant, &setup.basis, w, &region_states(setup))
}

/// 2000 states of the run's region (fixed seed): where residuals are measured.
fn region_states(setup: &Setup) -> Vec<Vec<f64>> {
    training_states(&TrainOptions {
        half: setup.region.clone(),
        states: 2000,
        max_iterations: 0,
        tolerance: 0.0,
        seed: 7,
        init: kairos_core::train::InitPolicy::Auto,
        w0: Vec::new(),
    })
}

/// Where weights `w` stand against the Riccati solutions of the model's and the world's
/// linearisations (relative distances ‖w − w*‖/‖w*‖), and the HJB residual on the world: the
/// diagnostics of a learning critic (docs/learning.md).
pub fn learning(setup: &Setup, w: &[f64], id: Option<&kairos_core::irl::Identification>) -> Value {
    let care = |p| kairos_core::train::care_weights(p, &setup.basis);
    let (model, world) = (care(&setup.plant), care(&setup.world.plant));
    let dist = |r: &Option<Vec<f64>>| r.as_ref().map(|r| kairos_core::linalg::rel_dist(w, r));
    let residual_world = {
        let states = region_states(setup);
        hjb_residual(&setup.world.plant, &setup.basis, w, &states)
    };
    json!({
        "riccati_weights": model,
        "world_riccati_weights": world,
        "error_vs_model_care": dist(&model),
        "error_vs_world_care": dist(&world),
        "hjb_residual_world": residual_world,
        "extrapolate": setup.controller.critic().extrapolation().map(|e| e.len()),
        "input_map": id.map(|i| i.input_map),
        "excitation": id.and_then(|i| i.excitation),
        "updates_refused": id.map(|i| i.updates_refused),
        "model_b_updates": id.map(|i| i.model_b_updates),
        "intervals_needed": id.map(|i| i.intervals_needed),
        "intervals_held": id.map(|i| i.intervals_held),
        "evaluations_undetermined": id.map(|i| i.evaluations_undetermined),
        "value_excitation": id.and_then(|i| i.value_excitation),
        "b_estimate": id.and_then(|i| i.b_estimate.clone()),
        "world_b": id.map(|_| {
            let g = kairos_core::irl::input_map_at_origin(&setup.world.plant);
            g.transpose().as_slice().to_vec()
        }),
    })
}

/// The `sim` JSON object (its keys: docs/traces.md).
pub fn sim_json(setup: &Setup, r: &SimReport) -> Value {
    let t = &setup.trigger;
    let c = &setup.controller.trigger().constants;
    let mut v = serde_json::to_value(r).unwrap_or(Value::Null);
    let obj = v.as_object_mut().expect("report is an object");
    obj.insert("plant".into(), json!(setup.plant.name));
    obj.insert("world".into(), json!(setup.world.name()));
    obj.insert("noise".into(), json!(setup.world.noise.sigma));
    obj.insert("seed".into(), json!(setup.world.noise.seed));
    obj.insert("trigger".into(), json!(t.kind.name()));
    obj.insert("critic".into(), json!(setup.critic.name()));
    obj.insert("basis".into(), json!(setup.basis.names()));
    obj.insert("names".into(), json!(setup.plant.names));
    obj.insert("t_end_s".into(), json!(setup.sim.t_end_s));
    obj.insert("dt_s".into(), json!(setup.sim.dt_s));
    obj.insert(
        "trigger_params".into(),
        json!({
            "delta": t.delta, "lambda": t.lambda, "period_s": t.period_s, "grid": t.grid,
            "sigma": t.sigma, "epsilon": t.epsilon, "max_interval_s": t.max_interval_s,
            "min_interval_s": t.min_interval_s, "guard_period_s": t.guard_period_s,
            "epsilon_eff": t.epsilon_eff(),
            "predict": t.predict, "event_check_s": t.event_check_s,
            "check_period_s": t.check_period_s, "q": t.q, "beta": t.beta, "theta": t.theta,
        }),
    );
    if let Some(c) = &setup.sigma_choice {
        obj.insert("sigma_choice".into(), json!(c));
    }
    if let Some(n) = &setup.sigma_note {
        obj.insert("sigma_note".into(), json!(n));
    }
    if let Some(n) = &setup.region_note {
        obj.insert("region_note".into(), json!(n));
    }
    if let Some(k) = setup.controller.critic().gain() {
        let n = setup.plant.n;
        obj.insert("gain".into(), json!(k.chunks(n).collect::<Vec<_>>()));
    }
    obj.insert(
        "constants".into(),
        json!({"d_f": c.d_f, "d_g": c.d_g, "d_u": c.d_u, "lambda_max_m": c.lambda_max_m,
               "rho_coef": c.rho_coef, "n_diag": c.n_diag}),
    );
    let (lo, hi) = setup.controller.trigger().paper_band_s();
    obj.insert("band_min_s".into(), json!(lo));
    obj.insert("band_max_s".into(), json!(hi));
    obj.insert("hjb_residual".into(), json!(residual_of(setup, &r.weights)));
    obj.insert(
        "learning".into(),
        learning(setup, &r.weights, r.identification.as_ref()),
    );
    if let Some(tr) = &setup.train {
        obj.insert(
            "train".into(),
            json!({"iterations": tr.iterations, "init": tr.init, "hjb_residual": tr.hjb_residual}),
        );
    }
    v
}

/// Write `trace.csv` (states), `samples.csv` (samples with weights) and `report.json`, each
/// named `TAG_…` when `tag` is not empty (the CSV lines: `kairos_core::trace`).
pub fn write_traces(dir: &Path, tag: &str, setup: &Setup, r: &SimReport, report: &Value) -> Result<()> {
    fs::create_dir_all(dir).with_context(|| format!("--out: cannot create {}", dir.display()))?;
    let (n, m, l) = (setup.plant.n, setup.plant.m, setup.basis.len());
    let tr = r.traces.as_ref().context("no traces recorded")?;
    let mut states = trace::trace_header(n, m);
    tr.states.iter().for_each(|s| states.push_str(&trace::trace_line(s)));
    let mut samples = trace::samples_header(n, m, l);
    tr.samples.iter().for_each(|s| samples.push_str(&trace::sample_line(s)));
    write_run(dir, tag, &states, &samples, report)
}

/// `[TAG_]trace.csv`, `[TAG_]samples.csv` and `[TAG_]report.json` in `dir`, as `sim --out`
/// names them (the demo writes its runs' traces with it too).
pub fn write_run(dir: &Path, tag: &str, states: &str, samples: &str, report: &Value) -> Result<()> {
    let name = |f: &str| {
        dir.join(if tag.is_empty() {
            f.to_string()
        } else {
            format!("{tag}_{f}")
        })
    };
    fs::write(name("trace.csv"), states)?;
    fs::write(name("samples.csv"), samples)?;
    fs::write(name("report.json"), serde_json::to_string_pretty(report)?)?;
    Ok(())
}
