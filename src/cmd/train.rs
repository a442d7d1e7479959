//! `kairos train`: policy iteration (Algorithm 1) over states drawn from [−R, R]ⁿ, beside the
//! Riccati weights of the linearisation; with `--critic irl`, integral reinforcement learning
//! on the world (core/src/irl.rs), beside the world's and the model's Riccati weights.

use std::process::ExitCode;

use anyhow::Result;
use kairos_core::critic::CriticLaw;
use kairos_core::irl::{irl_train, IrlOptions};
use kairos_core::linalg::{rel_dist, row_major};
use kairos_core::plant::MIN_REGION_FRACTION;
use kairos_core::train::{care_weights, policy_iteration, TrainOptions, TrainReport};
use kairos_core::Setup;
use serde_json::{json, Value};

use super::fmt_vec;
use super::progress::progress;
use crate::args::TrainArgs;
use crate::error::user;

/// The training options `kairos train` uses (the same as the `pi` critic's, core/src/config.rs).
fn train_options(setup: &Setup, states: usize, run: &TrainArgs) -> TrainOptions {
    TrainOptions {
        half: setup.region.clone(),
        states,
        max_iterations: 50,
        tolerance: 1e-9,
        seed: 1,
        init: run.model.init,
        w0: setup.controller.weights().to_vec(),
    }
}

/// IRL on the world, and the references it is judged against.
fn irl(run: &TrainArgs, setup: &Setup, states: usize) -> Result<(TrainReport, Value)> {
    let opts = IrlOptions {
        train: train_options(setup, states, run),
        interval_s: setup.trigger.period_s,
        dt_s: setup.sim.dt_s,
    };
    let (world, model) = (&setup.world.plant, &setup.plant);
    let (tr, gain) = irl_train(world, model, &setup.basis, &opts)
        .map_err(|e| user(kairos_core::ConfigError::invalid("--critic irl", e.to_string())))?;
    if !tr.positive_definite {
        return Err(user(kairos_core::ConfigError::invalid(
            "--region",
            format!(
                "integral RL over ±{:.3} ended on a value function that is not positive definite \
                 (the basis cannot represent V* there, HJB residual {:.2e}); use a smaller --region",
                setup.region[0], tr.hjb_residual
            ),
        )));
    }
    // Gains row-major (m × n): μ = −Kx.
    let world_k = kairos_core::train::lqr_gain(world).map(|(k, _)| row_major(&k));
    // What model-based policy iteration reaches on the world itself (f known), and on the model.
    let world_pi = policy_iteration(world, &setup.basis, &opts.train)
        .ok()
        .map(|t| t.weights);
    let model_pi = policy_iteration(model, &setup.basis, &opts.train)
        .ok()
        .map(|t| t.weights);
    let mut extra = references(setup, &tr.weights);
    if let Some(o) = extra.as_object_mut() {
        o.extend(
            json!({
                "world_pi_weights": world_pi,
                "model_pi_weights": model_pi,
                "error_vs_world_pi": world_pi.as_ref().map(|r| rel_dist(&tr.weights, r)),
                "interval_s": opts.interval_s,
                // K learned without f or g, and the world's LQR gain.
                "gain": row_major(&gain),
                "world_lqr_gain": world_k,
            })
            .as_object()
            .cloned()
            .unwrap_or_default(),
        );
    }
    Ok((tr, extra))
}

/// The world and both Riccati solutions, with the distances of `w` from them.
fn references(setup: &Setup, w: &[f64]) -> Value {
    let l = crate::report::learning(setup, w, None);
    json!({
        "world": setup.world.plant.name,
        "world_riccati_weights": l["world_riccati_weights"],
        "error_vs_world_care": l["error_vs_world_care"],
        "error_vs_model_care": l["error_vs_model_care"],
        // How far the model's CARE is from the world's (the text's third figure).
        "model_care_vs_world_care": match (l["riccati_weights"].as_array(), l["world_riccati_weights"].as_array()) {
            (Some(m), Some(w)) => {
                let f = |a: &Vec<Value>| a.iter().filter_map(Value::as_f64).collect::<Vec<f64>>();
                json!(rel_dist(&f(m), &f(w)))
            }
            _ => Value::Null,
        },
    })
}

/// `kairos train [--json]`.
pub fn run(run: &TrainArgs, json: bool) -> Result<ExitCode> {
    let mut cfg = run.to_config();
    let law = match cfg.critic {
        Some(CriticLaw::Irl) => CriticLaw::Irl,
        None | Some(CriticLaw::Pi) => CriticLaw::Pi,
        Some(CriticLaw::Gain) => {
            return Err(user(kairos_core::ConfigError::invalid(
                "--critic",
                "gain has nothing to train: u = K x is given (the plant file's [gain] k, --gain, or the CARE's gain); run it with `kairos sim --critic gain`",
            )))
        }
        Some(other) => {
            return Err(user(kairos_core::ConfigError::invalid(
                "--critic",
                format!(
                    "train runs pi (policy iteration on the model) or irl (on the world), not {}",
                    other.name()
                ),
            )))
        }
    };
    cfg.critic = Some(law);
    cfg.offline = true;
    let what = if law == CriticLaw::Irl {
        "integral RL on the world"
    } else {
        "policy iteration"
    };
    let msg = format!("train: {what} over {} states", cfg.states);
    let bar = progress(None, &msg, json);
    let setup = Setup::build(&cfg).map_err(user);
    let (tr, extra) = match (&setup, law) {
        (Ok(s), CriticLaw::Irl) => irl(run, s, cfg.states).map(|(t, e)| (Some(t), e)),
        // Policy iteration trains on the model; against a world apart from it, say how far.
        (Ok(s), _) if !s.world_is_model() => Ok((None, references(s, &s.train.as_ref().expect("pi trains").weights))),
        _ => Ok((None, json!({}))),
    }
    .inspect_err(|_| bar.finish_and_clear())?;
    bar.finish_and_clear();
    let setup = setup?;
    let tr = tr.as_ref().or(setup.train.as_ref()).expect("pi trains, irl was run");
    let riccati = care_weights(&setup.plant, &setup.basis);
    if json {
        print_json(&setup, law, cfg.states, tr, &riccati, &extra)?;
    } else {
        print_text(&setup, law, &cfg, tr, &riccati, &extra);
    }
    Ok(ExitCode::SUCCESS)
}

/// The `--json` object.
fn print_json(
    setup: &Setup,
    law: CriticLaw,
    states: usize,
    tr: &TrainReport,
    riccati: &Option<Vec<f64>>,
    extra: &Value,
) -> Result<()> {
    let mut obj = json!({
        "plant": setup.plant.name,
        "critic": law.name(),
        "weights": tr.weights,
        "iterations": tr.iterations,
        "converged": tr.converged,
        "hjb_residual": tr.hjb_residual,
        "positive_definite": tr.positive_definite,
        "init": tr.init,
        "region": setup.region,
        "states": states,
        "basis": setup.basis.names(),
        "riccati_weights": riccati,
        "history": tr.history,
    });
    if let (Some(o), Some(e)) = (obj.as_object_mut(), extra.as_object()) {
        o.extend(e.clone());
    }
    println!("{}", serde_json::to_string(&crate::runfile::with_config(obj))?);
    Ok(())
}

/// The text report.
fn print_text(
    setup: &Setup,
    law: CriticLaw,
    cfg: &kairos_core::RunConfig,
    tr: &TrainReport,
    riccati: &Option<Vec<f64>>,
    extra: &Value,
) {
    // Where the box came from (docs/method.md, "Policy iteration").
    let source = match (cfg.region, setup.plant.defaults.train_region) {
        (Some(_), _) => "--region".to_string(),
        (None, Some(_)) => format!("the {} default", setup.plant.name),
        (None, None) => format!("default: the box spanned by |x0|, every axis ≥ {MIN_REGION_FRACTION}·‖x0‖"),
    };
    let on = if law == CriticLaw::Irl {
        format!(
            "integral RL on world {} from measured intervals (neither f nor g; model {} gives the initial policy)",
            setup.world.plant.name, setup.plant.name
        )
    } else if !setup.world_is_model() {
        format!(
            "plant {} (the model; world {} is not trained on)",
            setup.plant.name, setup.world.plant.name
        )
    } else {
        format!("plant {}", setup.plant.name)
    };
    println!(
        "kairos train: {on}, {} states in Ω = ±{} ({source}), initial policy {}",
        cfg.states,
        fmt_vec(&setup.region),
        tr.init
    );
    println!("  basis        {}", setup.basis.names().join(" "));
    println!("  weights      {}", fmt_vec(&tr.weights));
    if let Some(w) = &riccati {
        println!("  CARE (lin.)  {}  (model)", fmt_vec(w));
    }
    let floats = |k: &str| {
        extra[k]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_f64).collect::<Vec<f64>>())
    };
    match floats("world_riccati_weights") {
        Some(w) if !setup.world_is_model() => println!(
            "  CARE (lin.)  {}  (world; weights {:.2} % off it and {:.2} % off the model's CARE, which is {:.2} % off the world's)",
            fmt_vec(&w),
            100.0 * rel_dist(&tr.weights, &w),
            riccati.as_ref().map_or(f64::NAN, |r| 100.0 * rel_dist(&tr.weights, r)),
            riccati.as_ref().map_or(f64::NAN, |r| 100.0 * rel_dist(r, &w))
        ),
        Some(w) => println!("  weights {:.2} % off the CARE", 100.0 * rel_dist(&tr.weights, &w)),
        None => {}
    }
    if let Some(w) = floats("world_pi_weights") {
        println!(
            "  PI on world  {}  (f and g known; weights {:.2} % off it)",
            fmt_vec(&w),
            100.0 * rel_dist(&tr.weights, &w)
        );
    }
    if let (Some(k), Some(kw)) = (floats("gain"), floats("world_lqr_gain")) {
        println!(
            "  gain K       {}  (μ = −Kx; the world's LQR gain {}, {:.2} % off)",
            fmt_vec(&k),
            fmt_vec(&kw),
            100.0 * rel_dist(&k, &kw)
        );
    }
    println!(
        "  iterations {}{}   hjb_residual {:.3e}{}",
        tr.iterations,
        if tr.converged { "" } else { " (not converged)" },
        tr.hjb_residual,
        if law == CriticLaw::Irl { " (on the world)" } else { "" }
    );
}
