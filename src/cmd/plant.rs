//! `kairos plant --linear N --seed S`: print a generated linear test plant of N states as a
//! `[linear]` plant file on stdout (core/src/plant/linear_gen.rs), for `kairos sim --plant
//! FILE`, `kairos train --plant FILE` and the cost against state dimension
//! (docs/bench-dimension.md).

use std::process::ExitCode;

use anyhow::Result;
use kairos_core::plant::linear_gen::LinearPlant;

use crate::args::PlantGenArgs;
use crate::error::user_msg;

/// The generated plant, checked (stabilisable) and read back as a plant file would be, or
/// one line naming `--linear`; nothing is printed unless it is whole.
pub fn check(args: &PlantGenArgs) -> Result<String> {
    let lin =
        LinearPlant::generate(args.linear, args.seed).map_err(|e| user_msg(format!("--linear: {}", reason(&e))))?;
    lin.check()
        .map_err(|e| user_msg(format!("--linear {} --seed {}: {}", args.linear, args.seed, reason(&e))))?;
    lin.plant()
        .map_err(|e| anyhow::anyhow!("the generated plant file does not read back: {e}"))?;
    Ok(lin.to_toml())
}

fn reason(e: &kairos_core::ConfigError) -> String {
    match e {
        kairos_core::ConfigError::Invalid { reason, .. } => reason.clone(),
        other => other.to_string(),
    }
}

/// Print the plant file.
pub fn run(args: &PlantGenArgs) -> Result<ExitCode> {
    print!("{}", check(args)?);
    Ok(ExitCode::SUCCESS)
}
