//! `kairos link`: one process per host carries a run's services to the other host (iceoryx2's
//! tunnel over zenoh, tunnel/src/lib.rs; docs/hosts.md). The roles on each host are
//! started as usual, with the same `--run-id`; the link holds the other host's roles' claims
//! here, so they join, compare configurations and leave as on one host.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;
use kairos_link::hosts::{Endpoints, LinkOptions};
use kairos_link::RunScope;

use crate::error::user_msg;
use crate::options::{default_root, link_err};

/// Everything `kairos link` is given, checked before anything starts.
pub struct LinkArgs<'a> {
    /// The run.
    pub run_id: &'a str,
    /// Its root on this host.
    pub root: Option<&'a Path>,
    /// `--listen` / `--connect`.
    pub endpoints: Endpoints,
    /// `--host`.
    pub host: Option<&'a str>,
    /// `--peer-timeout`, s.
    pub peer_timeout_s: f64,
}

/// The checks of `kairos link`'s flags (exit 2, one line naming the flag).
pub fn check(a: &LinkArgs) -> Result<(Endpoints, LinkOptions)> {
    kairos_link::check_run_id(a.run_id).map_err(link_err)?;
    a.endpoints.validate().map_err(user_msg)?;
    let p = a.peer_timeout_s;
    if !(p.is_finite() && p > 0.0 && p <= 3600.0) {
        return Err(user_msg(format!(
            "--peer-timeout: must be in (0, 3600] s, got {}",
            kairos_core::error::shown(p)
        )));
    }
    let host = match a.host {
        Some(h)
            if h.is_empty() || h.len() > 32 || !h.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) =>
        {
            return Err(user_msg(format!(
                "--host: '{h}' must be 1–32 characters of [A-Za-z0-9._-]"
            )))
        }
        Some(h) => h.to_string(),
        None => hostname(),
    };
    let opts = LinkOptions {
        endpoints: a.endpoints.clone(),
        host,
        leave_with_run: true,
        peer_timeout: kairos_link::clock::secs(p),
    };
    Ok((a.endpoints.clone(), opts))
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "host".into())
}

/// `kairos link --run-id ID (--listen tcp/A:P | --connect tcp/A:P)…`: prints its report as
/// one JSON line when the run ends here, or on SIGINT/SIGTERM (then exit 143: iceoryx2's
/// handler, which the link waits on, does not say which of the two came).
pub fn run(a: &LinkArgs) -> Result<ExitCode> {
    crate::net::require("kairos link")?;
    kairos_link::os::handle_termination();
    // SAFETY: setting a signal's disposition (a gone reader must not kill the link mid-run).
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_IGN) };
    let (_, opts) = check(a)?;
    let root = a.root.map(Path::to_path_buf).unwrap_or_else(default_root);
    let scope = RunScope::new(a.run_id, &root).map_err(link_err)?;
    // One link per run and host: a second is refused, naming the first.
    let claim = match scope.claim("link", &serde_json::json!({"host": opts.host})) {
        Ok(c) => c,
        Err(e) => return Err(link_err(e)),
    };
    let report = crate::net::run_link(&scope, &opts);
    drop(claim);
    scope.leave_last();
    // zenoh refusing the endpoints (an address not on this host, a port in use) is the user's.
    let report = report.map_err(|e| match e {
        kairos_link::LinkError::Net(m) => user_msg(m),
        e => link_err(e),
    })?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(match report.status.as_str() {
        "interrupted" => ExitCode::from(128 + libc::SIGTERM as u8),
        "ok" => ExitCode::SUCCESS,
        _ => ExitCode::from(1),
    })
}
