//! `kairos`: self-triggered approximate optimal neuro-control on a zero-copy three-process loop.
// The demo report is one `json!` literal with every key of the contract.
#![recursion_limit = "256"]

mod args;
mod demo;
mod plot;
mod report;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Result;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressFinish, ProgressStyle};
use kairos_core::{simulate, ConfigError, Setup};
use serde_json::json;

use args::{LoopArgs, RunArgs};
use demo::Role;

/// kairos — self-triggered ADP control as a real multi-process loop.
#[derive(Debug, Parser)]
#[command(name = "kairos", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Simulate one run in a single process (fast, deterministic).
    Sim {
        #[command(flatten)]
        run: RunArgs,
        /// Print one JSON object instead of the summary.
        #[arg(long)]
        json: bool,
        /// Write CSV traces (trace.csv, samples.csv) and report.json to this directory.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run `sim` over several δ (Table I) and print it beside the paper's numbers.
    Sweep {
        #[command(flatten)]
        run: RunArgs,
        /// Comma-separated δ values.
        #[arg(long, value_delimiter = ',', default_value = "0.1,0.3,0.5,0.7,0.9,1")]
        deltas: Vec<f64>,
        /// Print {"rows": [...]} instead of the table.
        #[arg(long)]
        json: bool,
        /// Write each row's traces to this directory (delta_<δ>_*.csv).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The three-process loop over iceoryx2: the chosen trigger, then the periodic baseline.
    Demo {
        #[command(flatten)]
        run: RunArgs,
        #[command(flatten)]
        lp: LoopArgs,
        /// Print one JSON object (its `baseline` key holds the periodic run).
        #[arg(long)]
        json: bool,
        /// Write demo.json and latency histograms (CSV) to this directory.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Inject a fault into the self-triggered run: kill-sensor@T, kill-controller@T or
        /// kill-actuator@T (SIGKILL at plant time T s; realtime clock). Repeatable.
        #[arg(long)]
        fault: Vec<demo::Fault>,
        /// What the supervisor does when a process dies: never | on-failure (restart it; it
        /// resumes from its checkpoint).
        #[arg(long, value_enum, default_value = "never")]
        restart: demo::Restart,
        /// Skip the periodic baseline run (`baseline` is then null).
        #[arg(long)]
        no_baseline: bool,
    },
    /// The sensor process. Run the three roles with the same flags and --run-id, one per
    /// terminal (or under a supervisor), in any order: each waits for its peers. Prints its
    /// report as one JSON line when the run ends.
    Sensor {
        #[command(flatten)]
        run: RunArgs,
        #[command(flatten)]
        lp: LoopArgs,
    },
    /// The controller process (see `kairos sensor --help`).
    Controller {
        #[command(flatten)]
        run: RunArgs,
        #[command(flatten)]
        lp: LoopArgs,
    },
    /// The actuator process: holds u and integrates the plant (see `kairos sensor --help`).
    Actuator {
        #[command(flatten)]
        run: RunArgs,
        #[command(flatten)]
        lp: LoopArgs,
    },
    /// Figures (PNG and SVG) from the traces of `sim --out`, `sweep --out` or `demo --out`.
    Plot {
        /// The directory the traces were written to.
        dir: PathBuf,
        /// Write the figures to this directory instead of DIR.
        #[arg(long)]
        to: Option<PathBuf>,
        /// End of the time axis of the weight, state and control figures, in s (default: about
        /// 1.5× the slower settling time, or the whole run).
        #[arg(long)]
        t_max: Option<f64>,
        /// Print {"dir", "figures", "files"} instead of the summary line.
        #[arg(long)]
        json: bool,
    },
    /// Policy iteration (Algorithm 1) over states drawn from [−R, R]ⁿ.
    Train {
        #[command(flatten)]
        run: RunArgs,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Loop latency: the iceoryx2 transport floor (event-driven, busy-polled) and the same loop over Unix sockets.
    Bench(kairos_bench::BenchArgs),
}

/// A user error: exit 2 with one line.
#[derive(Debug)]
struct UserError(String);

impl std::fmt::Display for UserError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for UserError {}

fn user(e: ConfigError) -> anyhow::Error {
    UserError(e.to_string()).into()
}

/// A user error from a message.
fn user_msg(s: impl Into<String>) -> anyhow::Error {
    UserError(s.into()).into()
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind::*;
            if matches!(
                e.kind(),
                DisplayHelp | DisplayVersion | DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            let text = e.to_string();
            let line = text
                .lines()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("invalid arguments");
            eprintln!("kairos: {}", line.trim_start_matches("error: "));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            if e.downcast_ref::<UserError>().is_some() {
                eprintln!("kairos: {e}");
                ExitCode::from(2)
            } else {
                eprintln!("kairos: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.cmd {
        Cmd::Sim { run, json, out } => cmd_sim(&run, json, out),
        Cmd::Sweep { run, deltas, json, out } => cmd_sweep(&run, &deltas, json, out),
        Cmd::Train { run, json } => cmd_train(&run, json),
        Cmd::Demo {
            run,
            lp,
            json,
            out,
            fault,
            restart,
            no_baseline,
        } => demo_progress(&run, &lp, json, || {
            demo::cmd_demo_with(&run, &lp, &fault, restart, json, out, !no_baseline)
        }),
        Cmd::Plot { dir, to, t_max, json } => plot::cmd_plot(&dir, to.as_deref(), t_max, json),
        Cmd::Sensor { run, lp } => demo::cmd_role(Role::Sensor, &run, &lp),
        Cmd::Controller { run, lp } => demo::cmd_role(Role::Controller, &run, &lp),
        Cmd::Actuator { run, lp } => demo::cmd_role(Role::Actuator, &run, &lp),
        Cmd::Bench(args) => kairos_bench::cmd_bench(args),
    }
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.prec$}"))
}

fn fmt_vec(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.4}")).collect();
    format!("[{}]", parts.join(", "))
}

fn cmd_sim(run: &RunArgs, json: bool, out: Option<PathBuf>) -> Result<ExitCode> {
    let mut setup = Setup::build(&run.to_config()).map_err(user)?;
    let mut opts = setup.sim;
    if out.is_some() {
        opts.trace_every_steps = Some(10);
    }
    let mut ctl = setup.controller.clone();
    let r = simulate(&mut ctl, opts);
    setup.controller = ctl;
    let report = report::sim_json(&setup, &r);
    if let Some(dir) = &out {
        report::write_traces(dir, "", &setup, &r, &report)?;
        // The periodic baseline with the same critic, for `kairos plot` (periodic_*.csv).
        if !matches!(setup.trigger.kind, kairos_core::trigger::TriggerKind::Periodic) {
            let mut cfg = run.to_config();
            cfg.trigger = Some(kairos_core::trigger::TriggerKind::Periodic);
            let base = Setup::build(&cfg).map_err(user)?;
            let mut base_opts = base.sim;
            base_opts.trace_every_steps = Some(10);
            let br = simulate(&mut base.controller.clone(), base_opts);
            report::write_traces(dir, "periodic", &base, &br, &report::sim_json(&base, &br))?;
        }
    }
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        let c = &setup.controller.trigger().constants;
        println!(
            "kairos sim: plant {}, trigger {}, critic {}, {} s at dt {} s",
            setup.plant.name,
            setup.trigger.kind.name(),
            setup.critic.name(),
            setup.sim.t_end_s,
            setup.sim.dt_s
        );
        println!(
            "  constants over Ω: D_f = {:.4}, D_g = {:.4}, D_u = {:.4}, λmax(M) = {:.4}, N = {}",
            c.d_f,
            c.d_g,
            c.d_u,
            c.lambda_max_m,
            fmt_vec(&c.n_diag)
        );
        println!(
            "  samples {}   interval [{}, {}] s   settling {} s   cost {:.4}",
            r.samples,
            fmt_opt(r.interval_min_s, 3),
            fmt_opt(r.interval_max_s, 3),
            fmt_opt(r.settling_time_s, 3),
            r.cost
        );
        println!(
            "  weights {}   final state {}",
            fmt_vec(&r.weights),
            fmt_vec(&r.final_state)
        );
        println!("  trajectory_hash {}", r.trajectory_hash);
        if r.status != "ok" {
            println!(
                "  DIVERGED at t = {} s: {}",
                fmt_opt(r.diverged_at_s, 3),
                r.diverged_reason.clone().unwrap_or_default()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The paper's Table I (pendulum): δ, samples, Δmin, Δmax, settling.
const TABLE_I: [(f64, u64, f64, f64, f64); 6] = [
    (0.1, 862, 0.05, 0.1, 30.1),
    (0.3, 303, 0.1, 0.25, 29.8),
    (0.5, 182, 0.15, 0.45, 29.4),
    (0.7, 131, 0.2, 0.6, 29.2),
    (0.9, 102, 0.25, 0.75, 29.2),
    (1.0, 92, 0.3, 0.85, 29.2),
];

fn cmd_sweep(run: &RunArgs, deltas: &[f64], json: bool, out: Option<PathBuf>) -> Result<ExitCode> {
    let mut rows = Vec::new();
    let mut table = Vec::new();
    let bar = progress(Some(deltas.len() as u64 + 1), "sweep: δ", json);
    for &d in deltas {
        bar.set_message(format!("sweep: δ = {d}"));
        let mut cfg = run.to_config();
        cfg.delta = Some(d);
        let setup = Setup::build(&cfg).map_err(user)?;
        let mut opts = setup.sim;
        if out.is_some() {
            opts.trace_every_steps = Some(10);
        }
        let r = simulate(&mut setup.controller.clone(), opts);
        let mut v = report::sim_json(&setup, &r);
        v["delta"] = json!(d);
        if let Some(dir) = &out {
            report::write_traces(dir, &format!("delta_{d}"), &setup, &r, &v)?;
        }
        let band = setup.controller.trigger().paper_band_s();
        table.push((d, r, band));
        rows.push(v);
        bar.inc(1);
    }
    bar.set_message("sweep: periodic baseline");
    // The periodic baseline with the same critic, for reference.
    let mut cfg = run.to_config();
    cfg.trigger = Some(kairos_core::trigger::TriggerKind::Periodic);
    let setup = Setup::build(&cfg).map_err(user)?;
    let base = simulate(&mut setup.controller.clone(), setup.sim);
    bar.finish_and_clear();
    if json {
        let mut b = report::sim_json(&setup, &base);
        b["delta"] = serde_json::Value::Null;
        println!("{}", serde_json::to_string(&json!({"rows": rows, "baseline": b}))?);
        return Ok(ExitCode::SUCCESS);
    }
    let pendulum = setup.plant.name == "pendulum";
    println!(
        "Table I — {} ({}, critic {}): kairos | paper",
        setup.plant.name,
        run.trigger.map_or("paper", |t| t.name()),
        setup.critic.name()
    );
    println!(
        "{:>5} | {:>8} {:>7} {:>7} {:>11} {:>9} {:>8} {:>8} | {:>8} {:>7} {:>7} {:>9}",
        "δ", "samples", "Δmin", "Δmax", "band", "settle_s", "cost", "status", "samples", "Δmin", "Δmax", "settle_s"
    );
    for (d, r, band) in &table {
        let paper = TABLE_I.iter().find(|p| (p.0 - d).abs() < 1e-9 && pendulum);
        let ps = paper.map_or("-".to_string(), |p| {
            format!("{:>8} {:>7.2} {:>7.2} {:>9.1}", p.1, p.2, p.3, p.4)
        });
        println!(
            "{:>5} | {:>8} {:>7} {:>7} {:>11} {:>9} {:>8.4} {:>8} | {}",
            d,
            r.samples,
            fmt_opt(r.interval_min_s, 3),
            fmt_opt(r.interval_max_s, 3),
            format!("[{:.2},{:.2}]", band.0, band.1),
            fmt_opt(r.settling_time_s, 2),
            r.cost,
            r.status,
            ps
        );
    }
    println!(
        "Δmin/Δmax: realised intervals; band: the interval range eq. 35 can produce (rounded)\nperiodic h = {} s: {} samples, cost {:.4}{}",
        setup.trigger.period_s,
        base.samples,
        base.cost,
        if pendulum { " | paper: 1000 samples" } else { "" }
    );
    Ok(ExitCode::SUCCESS)
}

fn cmd_train(run: &RunArgs, json: bool) -> Result<ExitCode> {
    let mut cfg = run.to_config();
    cfg.critic = Some(kairos_core::critic::CriticLaw::Pi);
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
        println!(
            "kairos train: plant {}, {} states in ±{}, initial policy {}",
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

/// A progress bar on stderr for work that may last more than about a second. It is hidden with
/// --json or when stdout or stderr is not a terminal, and appears only once the work has run
/// for 0.8 s, so quick runs print nothing extra. Dropping it clears it.
fn progress(len: Option<u64>, msg: &str, json: bool) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(len, ProgressDrawTarget::hidden())
        .with_message(msg.to_string())
        .with_finish(ProgressFinish::AndClear);
    let template = if len.is_some() {
        "{spinner} {msg:28} [{bar:30}] {pos}/{len}  {elapsed}"
    } else {
        "{spinner} {msg}  {elapsed}"
    };
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style.progress_chars("=> "));
    }
    if json || !std::io::stdout().is_terminal() || !std::io::stderr().is_terminal() {
        return bar;
    }
    let weak = bar.downgrade();
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(800));
        if let Some(b) = weak.upgrade() {
            if !b.is_finished() {
                b.set_draw_target(ProgressDrawTarget::stderr());
                b.enable_steady_tick(Duration::from_millis(120));
                if b.is_finished() {
                    b.finish_and_clear();
                }
            }
        }
    });
    bar
}

/// `demo` with a progress bar. src/demo.rs prints its own header and table and has no progress
/// hook, so the bar is timed: it fills over the two runs' plant time at the demo's speed (a lower
/// bound on their wall time with the realtime clock) and clears itself before the table can
/// appear. No bar with the virtual clock, whose lockstep runs take as long as the machine needs.
fn demo_progress(run: &RunArgs, lp: &LoopArgs, json: bool, f: impl FnOnce() -> Result<ExitCode>) -> Result<ExitCode> {
    let plant_t_end_s = || kairos_core::Plant::load(&run.plant).ok().map(|p| p.defaults.t_end_s);
    let t_end_s = run.t_end.or_else(plant_t_end_s);
    let (Some(t_end_s), kairos_link::ClockMode::Realtime) = (t_end_s, lp.clock) else {
        return f();
    };
    // The demo's default speed (src/demo.rs): both runs in about 15 s of wall time.
    let speed = lp.speed.unwrap_or((2.0 * t_end_s / 14.0).max(1.0));
    let total_s = 2.0 * t_end_s / speed;
    if !(total_s.is_finite() && total_s > 1.0) {
        return f();
    }
    let total_ms = (total_s * 1000.0) as u64;
    let bar = progress(Some(total_ms), "demo: self-triggered, then periodic", json);
    if let Ok(style) = ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {percent:>3}%  {elapsed}") {
        bar.set_style(style.progress_chars("=> "));
    }
    let weak = bar.downgrade();
    let t0 = Instant::now();
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_millis(100));
        let Some(b) = weak.upgrade() else { break };
        if b.is_finished() {
            break;
        }
        let ms = t0.elapsed().as_millis() as u64;
        if ms * 100 >= total_ms * 97 {
            b.finish_and_clear();
            break;
        }
        b.set_position(ms);
    });
    let res = f();
    bar.finish_and_clear();
    res
}
