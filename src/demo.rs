//! `kairos demo`: the three processes, the chosen trigger and then the periodic baseline,
//! side by side; and the stand-alone role entry points `kairos sensor|controller|actuator`.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use kairos_core::trigger::TriggerKind;
use kairos_core::{simulate, Setup};
use kairos_link::{ClockMode, LinkError, LoopOptions, RunScope};
use serde_json::{json, Value};

use crate::args::{LoopArgs, RunArgs};
use crate::{report, user_msg};

/// The three roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Wakes at t_k, reads the plant, publishes the sample.
    Sensor,
    /// Runs the controller step, publishes command and schedule.
    Controller,
    /// Holds u, integrates the plant.
    Actuator,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Sensor => "sensor",
            Role::Controller => "controller",
            Role::Actuator => "actuator",
        }
    }
}

fn link_err(e: LinkError) -> anyhow::Error {
    match e {
        LinkError::BadRunId(_) | LinkError::BadRoot(_) | LinkError::Incompatible { .. } => user_msg(e.to_string()),
        other => anyhow!(other),
    }
}

/// The default root path of iceoryx2's files; runs share it, their prefixes keep them apart.
fn default_root() -> PathBuf {
    std::env::temp_dir().join("kairos")
}

fn loop_options(lp: &LoopArgs, default_speed: f64) -> Result<LoopOptions> {
    let speed = lp.speed.unwrap_or(default_speed);
    if !(speed.is_finite() && speed > 0.0 && speed <= 1e4) {
        return Err(user_msg(format!("--speed: must be in (0, 1e4], got {speed}")));
    }
    for (name, v) in [
        ("--startup-timeout", lp.startup_timeout),
        ("--peer-timeout", lp.peer_timeout),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
            return Err(user_msg(format!("{name}: must be in (0, 3600] s, got {v}")));
        }
    }
    Ok(LoopOptions {
        clock: lp.clock,
        speed,
        startup_timeout: Duration::from_secs_f64(lp.startup_timeout),
        peer_timeout: Duration::from_secs_f64(lp.peer_timeout),
    })
}

/// `kairos sensor|controller|actuator`: one role of the loop, in this process. Prints its
/// report as one JSON line on stdout when the run ends.
pub fn cmd_role(role: Role, run: &RunArgs, lp: &LoopArgs) -> Result<ExitCode> {
    let setup = Setup::build(&run.to_config()).map_err(crate::user)?;
    let run_id = lp.run_id.clone().unwrap_or_else(|| "manual".into());
    let root = lp.root.clone().unwrap_or_else(default_root);
    let opts = loop_options(lp, 1.0)?;
    let scope = RunScope::new(&run_id, &root).map_err(link_err)?;
    let (value, error) = match role {
        Role::Sensor => {
            let r = kairos_sensor::run(&scope, &setup, opts).map_err(link_err)?;
            (serde_json::to_value(&r)?, r.error)
        }
        Role::Controller => {
            let r = kairos_controller::run(&scope, &setup, opts).map_err(link_err)?;
            (serde_json::to_value(&r)?, r.error)
        }
        Role::Actuator => {
            let r = kairos_actuator::run(&scope, &setup, opts).map_err(link_err)?;
            (serde_json::to_value(&r)?, r.error)
        }
    };
    println!("{}", serde_json::to_string(&value)?);
    if let Some(e) = error {
        if e.contains("incompatible payload") {
            eprintln!("kairos {}: {e}", role.name());
            return Ok(ExitCode::from(2));
        }
        eprintln!("kairos {}: {e}", role.name());
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// One loop run's processes.
struct Loop {
    children: Vec<(Role, Child)>,
}

impl Drop for Loop {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn spawn_loop(run: &RunArgs, lp: &LoopArgs, run_id: &str, root: &std::path::Path, speed: f64) -> Result<Loop> {
    let exe = std::env::current_exe().context("cannot find the kairos executable")?;
    let mut l = Loop { children: Vec::new() };
    // The actuator (the plant) first, the sensor last: start-up order does not matter for
    // correctness (each waits for its peers) but this one connects fastest.
    for role in [Role::Actuator, Role::Controller, Role::Sensor] {
        let mut cmd = Command::new(&exe);
        cmd.arg(role.name())
            .args(["--run-id", run_id])
            .arg("--root")
            .arg(root)
            .args([
                "--clock",
                if lp.clock == ClockMode::Virtual {
                    "virtual"
                } else {
                    "realtime"
                },
            ])
            .args(["--speed", &speed.to_string()])
            .args(["--startup-timeout", &lp.startup_timeout.to_string()])
            .args(["--peer-timeout", &lp.peer_timeout.to_string()])
            .args(run.to_argv())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start the {}", role.name()))?;
        l.children.push((role, child));
    }
    Ok(l)
}

/// Reports of the three roles, keyed by role name.
struct LoopResult {
    reports: serde_json::Map<String, Value>,
    errors: Vec<String>,
    wall_s: f64,
}

fn wait_loop(mut l: Loop, timeout: Duration) -> Result<LoopResult> {
    let t0 = Instant::now();
    let mut done = vec![false; l.children.len()];
    let mut failed = vec![false; l.children.len()];
    let mut errors = Vec::new();
    while done.iter().any(|d| !d) {
        for (i, (role, c)) in l.children.iter_mut().enumerate() {
            if !done[i] {
                if let Some(status) = c.try_wait()? {
                    done[i] = true;
                    if !status.success() {
                        failed[i] = true;
                        errors.push(format!("{} exited with {status}", role.name()));
                    }
                }
            }
        }
        if t0.elapsed() > timeout {
            errors.push(format!(
                "timed out after {:.0} s; killed the loop",
                timeout.as_secs_f64()
            ));
            for (i, (_, c)) in l.children.iter_mut().enumerate() {
                if !done[i] {
                    failed[i] = true;
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let mut reports = serde_json::Map::new();
    for (i, (role, c)) in l.children.iter_mut().enumerate() {
        let mut out = String::new();
        if let Some(mut s) = c.stdout.take() {
            let _ = s.read_to_string(&mut out);
        }
        let mut err = String::new();
        if let Some(mut s) = c.stderr.take() {
            let _ = s.read_to_string(&mut err);
        }
        // What a failed process said is an error; a healthy one's log lines are not.
        if failed[i] {
            for line in err.lines().filter(|l| !l.trim().is_empty()) {
                errors.push(format!("{}: {line}", role.name()));
            }
        }
        match out
            .lines()
            .rev()
            .find_map(|line| serde_json::from_str::<Value>(line).ok())
        {
            Some(v) => {
                if let Some(e) = v.get("error").and_then(Value::as_str) {
                    errors.push(format!("{}: {e}", role.name()));
                }
                reports.insert(role.name().into(), v);
            }
            None => errors.push(format!("{} printed no report", role.name())),
        }
    }
    errors.dedup();
    Ok(LoopResult {
        reports,
        errors,
        wall_s,
    })
}

fn get(v: &Value, role: &str, key: &str) -> Value {
    v.get(role).and_then(|r| r.get(key)).cloned().unwrap_or(Value::Null)
}

fn counter(v: &Value, role: &str, key: &str) -> u64 {
    get(v, role, key).as_u64().unwrap_or(0)
}

/// One run of the loop (one trigger): its report object (SPEC section 4 keys).
fn run_once(run: &RunArgs, lp: &LoopArgs, run_id: &str, speed: f64) -> Result<Value> {
    let setup = Setup::build(&run.to_config()).map_err(crate::user)?;
    let root = lp.root.clone().unwrap_or_else(default_root);
    let scope = RunScope::new(run_id, &root).map_err(link_err)?;
    let plant_s = setup.sim.t_end_s;
    let expected = match lp.clock {
        ClockMode::Realtime => plant_s / speed,
        ClockMode::Virtual => 0.0,
    };
    let timeout = Duration::from_secs_f64(expected + 2.0 * lp.startup_timeout + lp.peer_timeout + 30.0);
    let l = spawn_loop(run, lp, run_id, &root, speed)?;
    let res = wait_loop(l, timeout);
    let removed = scope.cleanup();
    let res = res?;
    let v = Value::Object(res.reports);
    let lost = |a: u64, b: u64| a != b;
    let messages = json!({
        "sample": {"sent": counter(&v, "sensor", "sample_sent"), "received": counter(&v, "controller", "sample_received")},
        "command": {"sent": counter(&v, "controller", "command_sent"), "received": counter(&v, "actuator", "command_received")},
        "schedule": {"sent": counter(&v, "controller", "schedule_sent"), "received": counter(&v, "sensor", "schedule_received")},
        "plant": {"sent": counter(&v, "actuator", "plant_sent"), "received": counter(&v, "sensor", "plant_received")},
        "tick": {"sent": counter(&v, "sensor", "tick_sent"), "received": counter(&v, "actuator", "tick_received")},
    });
    let any_lost = ["sample", "command", "schedule", "tick"].iter().any(|k| {
        lost(
            messages[k]["sent"].as_u64().unwrap_or(0),
            messages[k]["received"].as_u64().unwrap_or(0),
        )
    });
    let weights: Vec<f64> = serde_json::from_value(get(&v, "controller", "weights")).unwrap_or_default();
    let diverged_at = get(&v, "actuator", "diverged_at_s");
    let refused_at = get(&v, "controller", "refused_at_s");
    let status = if !diverged_at.is_null() || !refused_at.is_null() {
        "diverged"
    } else if !res.errors.is_empty() {
        "failed"
    } else {
        "ok"
    };
    // The single-process simulator on the same arguments, for comparison.
    let sim = simulate(&mut setup.controller.clone(), setup.sim);
    Ok(json!({
        "plant": setup.plant.name,
        "trigger": setup.trigger.kind.name(),
        "critic": setup.critic.name(),
        "clock": if lp.clock == ClockMode::Virtual { "virtual" } else { "realtime" },
        "speed": if lp.clock == ClockMode::Virtual { Value::Null } else { json!(speed) },
        "run_id": run_id,
        "samples": get(&v, "controller", "samples"),
        "interval_min_s": get(&v, "controller", "interval_min_s"),
        "interval_max_s": get(&v, "controller", "interval_max_s"),
        "settling_time_s": get(&v, "actuator", "settling_time_s"),
        "cost": get(&v, "actuator", "cost"),
        "weights": weights,
        "hjb_residual": report::residual_of(&setup, &weights),
        "final_state": get(&v, "actuator", "final_state"),
        "trajectory_hash": get(&v, "controller", "trajectory_hash"),
        "status": status,
        "diverged_at_s": if diverged_at.is_null() { refused_at } else { diverged_at },
        "messages": messages,
        "lost": any_lost,
        "sensor_wakeups": get(&v, "sensor", "wakeups"),
        "sensor_overruns": get(&v, "sensor", "overruns"),
        "stale_reads": get(&v, "sensor", "stale_reads"),
        "commands_applied": get(&v, "actuator", "applied"),
        "latency_us": get(&v, "actuator", "latency_us"),
        "wake_jitter_us": get(&v, "sensor", "wake_jitter_us"),
        "controller_step_us": get(&v, "controller", "step_us"),
        "cpu_s": {"sensor": get(&v, "sensor", "cpu_s"), "controller": get(&v, "controller", "cpu_s"), "actuator": get(&v, "actuator", "cpu_s")},
        "duration_s": res.wall_s,
        "sim": {"samples": sim.samples, "trajectory_hash": sim.trajectory_hash, "cost": sim.cost},
        "matches_sim": sim.trajectory_hash == get(&v, "controller", "trajectory_hash").as_str().unwrap_or(""),
        "shm_files_removed": removed,
        "errors": res.errors,
        "latency_buckets": get(&v, "actuator", "latency_buckets"),
    }))
}

/// `kairos demo`.
pub fn cmd_demo(run: &RunArgs, lp: &LoopArgs, json_out: bool, out: Option<PathBuf>) -> Result<ExitCode> {
    // Validate everything before anything is started.
    let setup = Setup::build(&run.to_config()).map_err(crate::user)?;
    let mut base = run.clone();
    base.trigger = Some(TriggerKind::Periodic);
    Setup::build(&base.to_config()).map_err(crate::user)?;
    // Default speed: both runs in about 15 s of wall time.
    let speed_default = (2.0 * setup.sim.t_end_s / 14.0).max(1.0);
    let opts = loop_options(lp, speed_default)?;
    let run_id = lp
        .run_id
        .clone()
        .unwrap_or_else(|| format!("demo{}", std::process::id()));
    if run_id.len() + 3 > kairos_link::MAX_RUN_ID {
        return Err(user_msg(format!(
            "--run-id: '{run_id}' must be at most {} characters for a demo",
            kairos_link::MAX_RUN_ID - 3
        )));
    }
    RunScope::new(&format!("{run_id}-st"), &lp.root.clone().unwrap_or_else(default_root)).map_err(link_err)?;
    if !json_out {
        eprintln!(
            "kairos demo: {} with {} then the periodic baseline, {} clock{} …",
            setup.plant.name,
            setup.trigger.kind.name(),
            if opts.clock == ClockMode::Virtual {
                "virtual"
            } else {
                "realtime"
            },
            if opts.clock == ClockMode::Realtime {
                format!(" at {:.2}× speed", opts.speed)
            } else {
                String::new()
            }
        );
    }
    let mut main = run_once(run, lp, &format!("{run_id}-st"), opts.speed)?;
    let baseline = run_once(&base, lp, &format!("{run_id}-pe"), opts.speed)?;
    if let Some(dir) = &out {
        std::fs::create_dir_all(dir).with_context(|| format!("--out: cannot create {}", dir.display()))?;
        std::fs::write(
            dir.join("demo.json"),
            serde_json::to_string_pretty(&json!({"run": main, "baseline": baseline}))?,
        )?;
        for (tag, v) in [("latency_st", &main), ("latency_pe", &baseline)] {
            let mut s = String::from("latency_ns,count\n");
            for b in v["latency_buckets"].as_array().into_iter().flatten() {
                s.push_str(&format!("{},{}\n", b[0], b[1]));
            }
            std::fs::write(dir.join(format!("{tag}.csv")), s)?;
        }
    }
    let failed = main["status"] == "failed" || baseline["status"] == "failed";
    if let Some(o) = main.as_object_mut() {
        o.remove("latency_buckets");
    }
    let mut baseline = baseline;
    if let Some(o) = baseline.as_object_mut() {
        o.remove("latency_buckets");
    }
    main["baseline"] = baseline;
    if json_out {
        println!("{}", serde_json::to_string(&main)?);
    } else {
        print_table(&main);
    }
    Ok(if failed { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn f(v: &Value, prec: usize) -> String {
    match v.as_f64() {
        Some(x) => format!("{x:.prec$}"),
        None => "-".into(),
    }
}

fn print_table(r: &Value) {
    let b = &r["baseline"];
    let row = |name: &str, a: String, c: String| println!("  {name:<28} {a:>18} {c:>18}");
    println!(
        "kairos demo — plant {}, critic {}, {} clock{}",
        r["plant"].as_str().unwrap_or("?"),
        r["critic"].as_str().unwrap_or("?"),
        r["clock"].as_str().unwrap_or("?"),
        r["speed"].as_f64().map_or(String::new(), |s| format!(" at {s:.2}×"))
    );
    row("", r["trigger"].as_str().unwrap_or("").to_string(), "periodic".into());
    row(
        "status",
        r["status"].as_str().unwrap_or("").into(),
        b["status"].as_str().unwrap_or("").into(),
    );
    row("samples", r["samples"].to_string(), b["samples"].to_string());
    for svc in ["sample", "command", "schedule"] {
        let m = |v: &Value| format!("{}/{}", v["messages"][svc]["sent"], v["messages"][svc]["received"]);
        row(&format!("{svc} sent/received"), m(r), m(b));
    }
    row("lost messages", r["lost"].to_string(), b["lost"].to_string());
    row(
        "sensor wake-ups",
        r["sensor_wakeups"].to_string(),
        b["sensor_wakeups"].to_string(),
    );
    let lat = |v: &Value, k: &str| f(&v["latency_us"][k], 1);
    row("latency p50 / µs", lat(r, "p50"), lat(b, "p50"));
    row("latency p99 / µs", lat(r, "p99"), lat(b, "p99"));
    row("latency max / µs", lat(r, "max"), lat(b, "max"));
    row(
        "latency count",
        r["latency_us"]["count"].to_string(),
        b["latency_us"]["count"].to_string(),
    );
    let jit = |v: &Value, k: &str| f(&v["wake_jitter_us"][k], 1);
    row("wake jitter p50 / µs", jit(r, "p50"), jit(b, "p50"));
    row("wake jitter p99 / µs", jit(r, "p99"), jit(b, "p99"));
    for p in ["sensor", "controller", "actuator"] {
        row(
            &format!("CPU {p} / ms"),
            f(&json!(r["cpu_s"][p].as_f64().map(|x| x * 1e3)), 1),
            f(&json!(b["cpu_s"][p].as_f64().map(|x| x * 1e3)), 1),
        );
    }
    row("cost", f(&r["cost"], 4), f(&b["cost"], 4));
    row(
        "settling time / s",
        f(&r["settling_time_s"], 3),
        f(&b["settling_time_s"], 3),
    );
    row("wall time / s", f(&r["duration_s"], 2), f(&b["duration_s"], 2));
    for e in r["errors"]
        .as_array()
        .into_iter()
        .flatten()
        .chain(b["errors"].as_array().into_iter().flatten())
    {
        println!("  ! {}", e.as_str().unwrap_or(""));
    }
}
