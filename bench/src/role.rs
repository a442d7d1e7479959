//! The hidden `bench --role …` entry: one process of a measured loop, over the transport
//! the parent chose ([`crate::floor`] or [`crate::uds`]), reporting on its stdout.

use std::io::Write;
use std::process::ExitCode;

use anyhow::{anyhow, Result};
use kairos_link::clock::cpu_time_s;
use kairos_link::RunScope;

use crate::measure::{stop_requested, watch_parent, LoopSpec, RoleReport};
use crate::{BenchArgs, Part, Transport};

/// The hidden `bench --role …` entry: run one role, print its report as one JSON line.
pub(crate) fn role_main(args: &BenchArgs, part: Part) -> Result<ExitCode> {
    let transport = args.transport.ok_or_else(|| anyhow!("--role needs --transport"))?;
    let run_id = args.run_id.as_deref().ok_or_else(|| anyhow!("--role needs --run-id"))?;
    let root = args.root.as_deref().ok_or_else(|| anyhow!("--role needs --root"))?;
    let spec = LoopSpec {
        samples: args.samples.unwrap_or(1),
        warmup: args.warmup,
        interval_ms: args.interval_ms.unwrap_or(50.0),
    };
    let mut report = RoleReport {
        role: part.name().into(),
        ..RoleReport::default()
    };
    watch_parent();
    let r = RunScope::new(run_id, root)
        .map_err(|e| anyhow!("{e}"))
        .and_then(|scope| {
            let r = match transport {
                Transport::Event => crate::floor::role(part, false, &scope, &spec, &mut report),
                Transport::Spin => crate::floor::role(part, true, &scope, &spec, &mut report),
                Transport::Uds => crate::uds::role(part, &scope, &spec, &mut report),
            };
            // The parent is gone (or ending the run): no one else may remove the run's files.
            if stop_requested() {
                scope.cleanup();
            }
            r
        });
    if let Err(e) = r {
        report.error = Some(format!("{e:#}"));
    }
    report.cpu_s = cpu_time_s();
    // The parent may be gone: a closed stdout is no reason to panic.
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{}", serde_json::to_string(&report)?).and_then(|()| out.flush());
    Ok(if report.error.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
