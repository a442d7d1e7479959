//! `kairos fleet-controller --plan FILE` (started by `kairos fleet`, hidden): one controller
//! process for many loops. It claims the controller of each loop's run, serves them all
//! (kairos_controller::fleet), and prints one JSON line with every loop's report.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use kairos_core::{RunConfig, Setup};
use kairos_link::{LinkError, LoopOptions, RunScope};
use serde::{Deserialize, Serialize};

use crate::cmd::role::{fingerprint, leave, orphan_guard};
use crate::error::{user, user_msg};
use crate::options::link_err;

/// What a fleet controller serves: written by `kairos fleet` to a file (a fleet's loops do
/// not fit a command line).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plan {
    /// The root of every loop's run.
    pub root: PathBuf,
    /// The configuration every loop shares (the world's x0 aside).
    pub config: RunConfig,
    /// Each loop: its run id and its world's initial state.
    pub loops: Vec<(String, Vec<f64>)>,
    /// The loop options of every role.
    pub opts: LoopOptions,
}

impl Plan {
    /// Loop `i`'s configuration.
    pub fn config_of(&self, i: usize) -> RunConfig {
        RunConfig {
            x0: Some(self.loops[i].1.clone()),
            ..self.config.clone()
        }
    }
}

/// `kairos fleet-controller --plan FILE`.
pub fn run(plan_path: &Path) -> Result<ExitCode> {
    kairos_link::os::handle_termination();
    // SAFETY: setting a signal's disposition.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_IGN) };
    let text = std::fs::read_to_string(plan_path).map_err(|e| user_msg(format!("--plan: {e}")))?;
    let plan: Plan = serde_json::from_str(&text).map_err(|e| user_msg(format!("--plan: {e}")))?;
    let parent = orphan_guard(true);
    // One setup (a `pi` critic trains once), each loop's world at its own x0.
    let base = Setup::build(&plan.config).map_err(user)?;
    let mut setups = Vec::with_capacity(plan.loops.len());
    let mut scopes = Vec::with_capacity(plan.loops.len());
    let mut claims = Vec::with_capacity(plan.loops.len());
    let mut failed: Option<LinkError> = None;
    for (i, (run_id, x0)) in plan.loops.iter().enumerate() {
        let mut setup = base.clone();
        setup.world.x0 = Some(x0.clone());
        let scope = RunScope::new(run_id, &plan.root).map_err(link_err)?;
        match scope.claim("controller", &fingerprint(&plan.config_of(i), &setup, &plan.opts)) {
            Ok(c) => claims.push(c),
            Err(e) => failed = Some(e),
        }
        setups.push(setup);
        scopes.push(scope);
        if failed.is_some() {
            break;
        }
    }
    let out = match failed {
        Some(e) => Err(e),
        None => {
            let loops: Vec<_> = scopes
                .iter()
                .zip(&setups)
                .map(|(scope, setup)| kairos_controller::fleet::FleetLoop { scope, setup })
                .collect();
            kairos_controller::fleet::run_fleet(&loops, plan.opts)
        }
    };
    if let Err(LinkError::Mismatch { .. }) = &out {
        // As a single controller does: peers still waiting see the mismatch too.
        std::thread::sleep(std::time::Duration::from_millis(150));
    }
    drop(claims);
    scopes.iter().for_each(|s| leave(s, true, false, parent));
    let report = out.map_err(link_err)?;
    {
        use std::io::Write;
        let _ = writeln!(std::io::stdout(), "{}", serde_json::to_string(&report)?);
    }
    Ok(match report.error {
        None => ExitCode::SUCCESS,
        Some(e) => {
            eprintln!("kairos fleet-controller: {e}");
            ExitCode::from(1)
        }
    })
}
