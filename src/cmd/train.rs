//! `kairos train`: policy iteration (Algorithm 1) over states drawn from [−R, R]ⁿ, beside the
//! Riccati weights of the linearisation.

use std::process::ExitCode;

use anyhow::Result;
use kairos_core::plant::MIN_REGION_FRACTION;
use kairos_core::Setup;
use serde_json::json;

use super::fmt_vec;
use super::progress::progress;
use crate::args::TrainArgs;
use crate::error::{user, user_msg};

/// `kairos train [--json]`.
pub fn run(run: &TrainArgs, json: bool) -> Result<ExitCode> {
    let cfg = run.to_config().map_err(user_msg)?;
    let msg = format!("train: policy iteration over {} states", cfg.states);
    let bar = progress(None, &msg, json);
    let setup = Setup::build(&cfg).map_err(user);
    bar.finish_and_clear();
    let setup = setup?;
    let tr = setup.train.as_ref().expect("pi trains");
    let riccati = kairos_core::train::lqr_gain(&setup.plant).map(|(_, p)| setup.basis.weights_of(&p));
    if json {
        println!(
            "{}",
            serde_json::to_string(&json!({
                "plant": setup.plant.name,
                "weights": tr.weights,
                "iterations": tr.iterations,
                "converged": tr.converged,
                "hjb_residual": tr.hjb_residual,
                "positive_definite": tr.positive_definite,
                "init": tr.init,
                "region": setup.region,
                "states": cfg.states,
                "basis": setup.basis.names(),
                "riccati_weights": riccati,
                "history": tr.history,
            }))?
        );
    } else {
        // Where the box came from (docs/method.md, "Policy iteration").
        let source = match (cfg.region, setup.plant.defaults.train_region) {
            (Some(_), _) => "--region".to_string(),
            (None, Some(_)) => format!("the {} default", setup.plant.name),
            (None, None) => format!("default: the box spanned by |x0|, every axis ≥ {MIN_REGION_FRACTION}·‖x0‖"),
        };
        println!(
            "kairos train: plant {}, {} states in Ω = ±{} ({source}), initial policy {}",
            setup.plant.name,
            cfg.states,
            fmt_vec(&setup.region),
            tr.init
        );
        println!("  basis        {}", setup.basis.names().join(" "));
        println!("  weights      {}", fmt_vec(&tr.weights));
        if let Some(w) = &riccati {
            println!("  CARE (lin.)  {}", fmt_vec(w));
        }
        println!(
            "  iterations {}{}   hjb_residual {:.3e}",
            tr.iterations,
            if tr.converged { "" } else { " (not converged)" },
            tr.hjb_residual
        );
    }
    Ok(ExitCode::SUCCESS)
}
