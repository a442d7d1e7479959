//! The subcommands' bodies, one module each; `main` parses the command line and dispatches
//! here (`demo` and the three role commands run in [`crate::demo`]).

pub mod bench;
pub mod demo;
pub mod fleet_controller;
pub mod link;
pub mod plant;
pub mod plot;
pub mod robust;
pub mod role;
pub mod sim;
pub mod sweep;
pub mod train;
pub mod watch;

mod progress;

/// An optional number with `prec` decimals, `-` when absent.
fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.prec$}"))
}

/// A vector as `[a, b, …]` with 4 decimals.
fn fmt_vec(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.4}")).collect();
    format!("[{}]", parts.join(", "))
}
