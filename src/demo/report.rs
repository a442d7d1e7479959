//! The demo's report of one run: typed, from the three roles' typed reports (no JSON lookups),
//! with the message counts per service, latency, CPU and what the simulator gives on the same
//! arguments.

use kairos_actuator::ActuatorReport;
use kairos_controller::ControllerReport;
use kairos_core::sim::simulate_world;
use kairos_core::Setup;
use kairos_link::prewake::PrewakeStats;
use kairos_link::stats::Percentiles;
use kairos_link::RunScope;
use kairos_sensor::SensorReport;
use serde::{Deserialize, Serialize};

use super::faults::{fault_reports, FaultRecord, FaultReport, Kind};
use super::supervisor::LoopResult;
use crate::cmd::role::{Printed, Role};

/// The roles' reports, as printed (a dead role's from its checkpoint).
#[derive(Debug, Default, Serialize, Deserialize)]
pub struct Roles {
    /// The sensor's.
    pub sensor: Option<Printed<SensorReport>>,
    /// The controller's.
    pub controller: Option<Printed<ControllerReport>>,
    /// The actuator's.
    pub actuator: Option<Printed<ActuatorReport>>,
}

fn last_line<R: for<'de> Deserialize<'de>>(out: &str) -> Option<R> {
    out.lines().rev().find_map(|l| serde_json::from_str(l).ok())
}

impl Roles {
    /// Take `role`'s report from its stdout. None: it printed none; Some(e): its error.
    pub fn parse(&mut self, role: Role, out: &str) -> Option<Option<String>> {
        match role {
            Role::Sensor => {
                let r: Printed<SensorReport> = last_line(out)?;
                let e = r.report.error.clone();
                self.sensor = Some(r);
                Some(e)
            }
            Role::Controller => {
                let r: Printed<ControllerReport> = last_line(out)?;
                let e = r.report.error.clone();
                self.controller = Some(r);
                Some(e)
            }
            Role::Actuator => {
                let r: Printed<ActuatorReport> = last_line(out)?;
                let e = r.report.error.clone();
                self.actuator = Some(r);
                Some(e)
            }
            // What the world process prints is its own; the actuator reports what it saw.
            Role::World => Some(None),
        }
    }

    /// A role that died and was not restarted printed no report: its checkpoint has its
    /// counters up to its death.
    pub fn fill_from_checkpoints(&mut self, scope: &RunScope) {
        let died = |layout: &str| format!("{layout} (died)");
        if self.sensor.is_none() {
            if let Some(c) = scope.read_checkpoint::<kairos_sensor::Checkpoint>("sensor") {
                self.sensor = Some(Printed {
                    report: super::died::sensor(c),
                    layout: died("unknown"),
                    pid: 0,
                });
            }
        }
        if self.controller.is_none() {
            if let Some(c) = scope.read_checkpoint::<kairos_controller::Checkpoint>("controller") {
                self.controller = Some(Printed {
                    report: super::died::controller(c),
                    layout: died("unknown"),
                    pid: 0,
                });
            }
        }
        if self.actuator.is_none() {
            if let Some(c) = scope.read_checkpoint::<kairos_actuator::Checkpoint>("actuator") {
                self.actuator = Some(Printed {
                    report: super::died::actuator(c),
                    layout: died("unknown"),
                    pid: 0,
                });
            }
        }
    }
}

/// Sent and received on one service; null where the role that counts it died and left
/// neither its report nor a checkpoint (never 0 for "not known").
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Count {
    /// Messages sent.
    pub sent: Option<u64>,
    /// Messages received.
    pub received: Option<u64>,
    /// Received but superseded by a newer one before it was handled (after a stall).
    pub skipped: Option<u64>,
}

impl Count {
    /// Nothing counted yet, all known (a sum's start).
    pub const ZERO: Count = Count {
        sent: Some(0),
        received: Some(0),
        skipped: Some(0),
    };
}

/// Counts per service.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Messages {
    /// sensor → controller.
    pub sample: Count,
    /// controller → actuator.
    pub command: Count,
    /// controller → sensor.
    pub schedule: Count,
    /// actuator → sensor (latest value: received ≤ sent by design).
    pub plant: Count,
    /// sensor → actuator (virtual clock).
    pub tick: Count,
}

impl Messages {
    /// Nothing counted yet, all known (a sum's start).
    pub const ZERO: Messages = Messages {
        sample: Count::ZERO,
        command: Count::ZERO,
        schedule: Count::ZERO,
        plant: Count::ZERO,
        tick: Count::ZERO,
    };

    /// Whether a lossless service lost a message (of those whose both ends are known).
    pub fn lost(&self) -> bool {
        [self.sample, self.command, self.schedule, self.tick]
            .iter()
            .any(|c| matches!((c.sent, c.received), (Some(s), Some(r)) if s != r))
    }
}

/// A value per role.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct PerRole<T> {
    /// The sensor's.
    pub sensor: T,
    /// The controller's.
    pub controller: T,
    /// The actuator's.
    pub actuator: T,
}

/// What `kairos sim` gives on the same arguments.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimSummary {
    /// Samples.
    pub samples: u64,
    /// FNV-1a of the trajectory.
    pub trajectory_hash: String,
    /// Cost.
    pub cost: f64,
}

impl SimSummary {
    /// What `kairos sim` gives on the same arguments.
    fn of(sim: kairos_core::SimReport) -> SimSummary {
        SimSummary {
            samples: sim.samples,
            trajectory_hash: sim.trajectory_hash,
            cost: sim.cost,
        }
    }
}

/// One run of the loop (one trigger).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunReport {
    pub plant: String,
    /// The plant the actuator integrated.
    pub world: String,
    /// Measurement noise σ_n.
    pub noise: f64,
    /// Its seed.
    pub seed: u64,
    /// The pushes, each with the time to the first sample after it (the sensor's count).
    pub pushes: Vec<kairos_core::world::PushReport>,
    /// The guarded sensor's looks at the plant between samples (guarded only).
    pub guard_wakeups: Option<u64>,
    /// Whether ‖x‖ ended within the settling band.
    pub settled: bool,
    pub trigger: String,
    pub critic: String,
    pub clock: String,
    pub speed: Option<f64>,
    pub run_id: String,
    pub samples: Option<u64>,
    pub interval_min_s: Option<f64>,
    pub interval_max_s: Option<f64>,
    /// Mean realised interval, s.
    #[serde(default)]
    pub interval_mean_s: Option<f64>,
    pub settling_time_s: Option<f64>,
    pub cost: Option<f64>,
    pub weights: Vec<f64>,
    pub hjb_residual: f64,
    pub final_state: Option<Vec<f64>>,
    pub trajectory_hash: Option<String>,
    /// ok, diverged, zeno, not_stabilised, failed or interrupted.
    pub status: String,
    pub diverged_at_s: Option<f64>,
    /// Where the inter-event times collapsed onto the rule's check period (`zeno`), s.
    #[serde(default)]
    pub zeno_at_s: Option<f64>,
    /// Why it diverged (the words of `kairos sim`'s `diverged_reason`).
    #[serde(default)]
    pub diverged_reason: Option<String>,
    pub messages: Messages,
    pub lost: bool,
    pub sensor_wakeups: Option<u64>,
    pub sensor_overruns: Option<u64>,
    pub stale_reads: Option<u64>,
    pub commands_applied: Option<u64>,
    pub latency_us: Option<Percentiles>,
    pub hop1_us: Option<Percentiles>,
    pub layout: PerRole<Option<String>>,
    /// Each role's process id (its last one), to find it in `perf sched` or tracefs records.
    pub pids: PerRole<Option<u32>>,
    /// CPU time the hypervisor took from this machine's CPUs during the run (all CPUs, /proc/stat
    /// steal, 10 ms ticks), s; null where not known.
    pub host_steal_s: Option<f64>,
    pub hop2_us: Option<Percentiles>,
    /// None with the virtual clock: the sensor wakes at ticks, not at deadlines.
    pub wake_jitter_us: Option<Percentiles>,
    pub controller_step_us: Option<Percentiles>,
    pub critic_prepared: Option<u64>,
    /// Critic updates that changed the weights (the last controller process's).
    pub critic_updates: Option<u64>,
    /// `irl`'s input map, as the controller reported it (into the `learning` object).
    #[serde(skip)]
    pub identification: Option<kairos_core::irl::Identification>,
    /// How far the learned weights are from the Riccati solutions (crate::report::learning).
    pub learning: serde_json::Value,
    /// Per role, with `--prewake`; None without it.
    pub prewake: Option<PerRole<Option<PrewakeStats>>>,
    /// The latency tail by kind of cycle (realtime; actuator/src/tail.rs). Its histogram
    /// buckets go to `--out` only.
    pub tail: Option<kairos_actuator::tail::TailReport>,
    pub cpu_s: PerRole<Option<f64>>,
    pub duration_s: f64,
    pub sim: SimSummary,
    pub matches_sim: bool,
    pub shm_files_removed: usize,
    pub errors: Vec<String>,
    pub faults: Vec<FaultReport>,
    pub restarts: u64,
    pub safe_events: Option<Vec<kairos_actuator::SafeEvent>>,
    pub saturated_commands: Option<u64>,
    /// Latency histogram (written to `--out`, not printed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latency_buckets: Option<Vec<(u64, u64)>>,
    /// What the actuator saw of the external world process (`--world-cmd`; null for the
    /// built-in world): its pid and counts (actuator/src/world.rs).
    #[serde(default)]
    pub world_process: Option<kairos_actuator::WorldReport>,
    /// `--hosts 2`: `hosts`, `network`, `net_faults` (src/demo/hosts.rs).
    #[serde(flatten)]
    pub hosted: Option<super::hosts::Hosted>,
    /// The periodic baseline (on the main run only).
    #[serde(skip_deserializing)]
    pub baseline: Option<Box<RunReport>>,
}

/// The counts per service from the three reports.
pub(crate) fn messages(r: &Roles) -> Messages {
    let s = r.sensor.as_ref().map(|p| &p.report);
    let c = r.controller.as_ref().map(|p| &p.report);
    let a = r.actuator.as_ref().map(|p| &p.report);
    // A role with no report (it died and left no checkpoint): its counts are not known.
    Messages {
        sample: Count {
            sent: s.map(|s| s.sample_sent),
            received: c.map(|c| c.sample_received),
            skipped: c.map(|c| c.sample_skipped),
        },
        command: Count {
            sent: c.map(|c| c.command_sent),
            received: a.map(|a| a.command_received),
            skipped: a.map(|a| a.command_skipped),
        },
        schedule: Count {
            sent: c.map(|c| c.schedule_sent),
            received: s.map(|s| s.schedule_received),
            skipped: s.map(|_| 0),
        },
        plant: Count {
            sent: a.map(|a| a.plant_sent),
            received: s.map(|s| s.plant_received),
            skipped: s.map(|_| 0),
        },
        tick: Count {
            sent: s.map(|s| s.tick_sent),
            received: a.map(|a| a.tick_received),
            skipped: a.map(|_| 0),
        },
    }
}

/// A restarted role resumes the loop (docs/faults.md): after a restart the actuator leaves
/// the safe state its death put the plant in. A safe stay that began after a restarted
/// fault and was never left, though it began more than `grace_s` (the run's longest interval
/// and the margin: time for the restarted loop to answer) before `t_end_s`, is a loop that
/// did not resume — whatever the plant did under the safe input. Returns the error saying so.
/// (Messages lost in the crash itself stay what `lost` reports, not an error.)
pub(crate) fn not_resumed(
    records: &[FaultRecord],
    safe: &[kairos_actuator::SafeEvent],
    t_end_s: f64,
    grace_s: f64,
) -> Option<String> {
    // A refusal or a non-finite input is the run's divergence, reported as such.
    let open = safe
        .iter()
        .filter(|e| e.until_s.is_none() && e.why != "refused" && e.why != "non-finite")
        .min_by(|a, b| a.at_s.total_cmp(&b.at_s))?;
    if t_end_s - open.at_s <= grace_s {
        return None;
    }
    // The restart it followed: the last one at most one grace after the stay began (a restarted
    // actuator's `resumed` stay begins at its checkpoint, before its kill), else the first.
    let restarted = || {
        records
            .iter()
            .filter(|r| r.kind != Kind::Stall && r.restarted_at_s.is_some())
    };
    let fault = restarted()
        .rev()
        .find(|r| r.at_s.is_some_and(|at| at <= open.at_s + grace_s))
        .or_else(|| restarted().next())?;
    Some(format!(
        "the loop did not resume after the {} was restarted at {:.3} s: the actuator stayed in its safe state from {:.3} s to the end ({:.0}% of the run)",
        fault.role.name(),
        fault.restarted_at_s.unwrap_or(f64::NAN),
        open.at_s,
        100.0 * (t_end_s - open.at_s) / t_end_s,
    ))
}

/// The run's status; `ended` is the actuator's final state, whether it settled and its peak ‖x‖;
/// `errors` are the supervisor's and the report's own ([`not_resumed`]).
fn status(
    res: &LoopResult,
    errors: &[String],
    diverged: bool,
    zeno: bool,
    ended: Option<(&[f64], bool, f64)>,
    world: &kairos_core::world::World,
) -> &'static str {
    if res.interrupted.is_some() {
        "interrupted"
    } else if diverged {
        "diverged"
    } else if !errors.is_empty() || ended.is_none() {
        "failed"
    } else if zeno {
        kairos_core::outcome::ZENO
    } else if ended.is_some_and(|(x, settled, peak)| !kairos_core::outcome::stabilised(world, x, settled, peak)) {
        kairos_core::outcome::NOT_STABILISED
    } else {
        "ok"
    }
}

fn layouts(r: &Roles) -> PerRole<Option<String>> {
    PerRole {
        sensor: r.sensor.as_ref().map(|p| p.layout.clone()),
        controller: r.controller.as_ref().map(|p| p.layout.clone()),
        actuator: r.actuator.as_ref().map(|p| p.layout.clone()),
    }
}

fn prewakes(r: &Roles) -> PerRole<Option<PrewakeStats>> {
    PerRole {
        sensor: r.sensor.as_ref().and_then(|p| p.report.prewake),
        controller: r.controller.as_ref().and_then(|p| p.report.prewake),
        actuator: r.actuator.as_ref().and_then(|p| p.report.prewake),
    }
}

fn pids(r: &Roles) -> PerRole<Option<u32>> {
    PerRole {
        sensor: r.sensor.as_ref().map(|p| p.pid).filter(|&p| p != 0),
        controller: r.controller.as_ref().map(|p| p.pid).filter(|&p| p != 0),
        actuator: r.actuator.as_ref().map(|p| p.pid).filter(|&p| p != 0),
    }
}

fn cpus(r: &Roles) -> PerRole<Option<f64>> {
    PerRole {
        sensor: r.sensor.as_ref().and_then(|p| p.report.cpu_s),
        controller: r.controller.as_ref().and_then(|p| p.report.cpu_s),
        actuator: r.actuator.as_ref().and_then(|p| p.report.cpu_s),
    }
}

/// Why the run diverged, in `kairos sim`'s words: the plant first (as `diverged_at_s`), else
/// the controller's refusal.
fn diverged_reason(a: Option<&ActuatorReport>, c: Option<&ControllerReport>) -> Option<String> {
    match a.and_then(|a| a.diverged_at_s) {
        Some(_) => Some(kairos_core::sim::Divergence::State.describe()),
        None => c.and_then(|c| c.refusal.clone()),
    }
}

/// The run's report.
pub fn build(setup: &Setup, sp: &super::spawn::Spawner, res: LoopResult, removed: usize) -> RunReport {
    let r = &res.roles;
    let s = r.sensor.as_ref().map(|p| &p.report);
    let c = r.controller.as_ref().map(|p| &p.report);
    let a = r.actuator.as_ref().map(|p| &p.report);
    let messages = messages(r);
    let weights = c.map(|c| c.weights.clone()).unwrap_or_default();
    let learning = crate::report::learning(setup, &weights, c.and_then(|c| c.identification.as_ref()));
    let diverged_at = a.and_then(|a| a.diverged_at_s).or(c.and_then(|c| c.refused_at_s));
    let zeno_at = c.and_then(|c| c.zeno_at_s);
    let sim = simulate_world(&mut setup.controller.clone(), setup.sim, &setup.world);
    let hash = c.map(|c| c.trajectory_hash.clone());
    let virt = sp.opts.clock == kairos_link::ClockMode::Virtual;
    let faults = fault_reports(r, &res.faults);
    let guarded = setup.trigger.kind == kairos_core::trigger::TriggerKind::Guarded;
    let settled = diverged_at.is_none() && a.is_some_and(|a| a.settling_time_s.is_some());
    let ended = a.map(|a| (a.final_state.as_slice(), settled, a.peak_norm));
    let mut errors = res.errors.clone();
    if let Some(a) = a {
        let longest = c.and_then(|c| c.interval_max_s).unwrap_or(0.0);
        let grace = longest.max(setup.trigger.max_interval_s) + sp.opts.margin_plant_s();
        errors.extend(not_resumed(&res.faults, &a.safe_events, setup.sim.t_end_s, grace));
    }
    RunReport {
        plant: setup.plant.name.clone(),
        world: setup.world.name().to_string(),
        noise: setup.world.noise.sigma,
        seed: setup.world.noise.seed,
        pushes: s.map(|s| s.pushes.clone()).unwrap_or_default(),
        guard_wakeups: s.and_then(|s| s.guard_wakeups).filter(|_| guarded),
        settled,
        trigger: setup.trigger.kind.name().into(),
        critic: setup.critic.name().into(),
        clock: sp.opts.clock.name().into(),
        speed: (!virt).then_some(sp.opts.speed),
        run_id: sp.run_id.clone(),
        samples: c.map(|c| c.samples),
        interval_min_s: c.and_then(|c| c.interval_min_s),
        interval_max_s: c.and_then(|c| c.interval_max_s),
        interval_mean_s: c.and_then(|c| c.interval_mean_s),
        settling_time_s: a.and_then(|a| a.settling_time_s),
        cost: a.map(|a| a.cost),
        hjb_residual: crate::report::residual_of(setup, &weights),
        weights,
        final_state: a.map(|a| a.final_state.clone()),
        status: status(
            &res,
            &errors,
            diverged_at.is_some(),
            zeno_at.is_some(),
            ended,
            &setup.world,
        )
        .into(),
        diverged_at_s: diverged_at,
        zeno_at_s: zeno_at,
        diverged_reason: diverged_reason(a, c),
        lost: messages.lost(),
        messages,
        sensor_wakeups: s.map(|s| s.wakeups),
        sensor_overruns: s.map(|s| s.overruns),
        stale_reads: s.map(|s| s.stale_reads),
        commands_applied: a.map(|a| a.applied),
        latency_us: a.map(|a| a.latency_us),
        hop1_us: a.map(|a| a.hop1_us),
        layout: layouts(r),
        host_steal_s: None,
        pids: pids(r),
        hop2_us: a.map(|a| a.hop2_us),
        wake_jitter_us: s.and_then(|s| s.wake_jitter_us).filter(|_| !virt),
        controller_step_us: c.map(|c| c.step_us),
        critic_prepared: c.map(|c| c.prepared_used),
        critic_updates: c.map(|c| c.critic_updates),
        identification: c.and_then(|c| c.identification.clone()),
        learning,
        prewake: sp.opts.prewake.then(|| prewakes(r)),
        tail: a.and_then(|a| a.tail.clone()).filter(|_| !virt),
        cpu_s: cpus(r),
        duration_s: res.wall_s,
        matches_sim: hash.as_deref() == Some(sim.trajectory_hash.as_str()),
        trajectory_hash: hash,
        sim: SimSummary::of(sim),
        shm_files_removed: removed,
        errors,
        faults,
        restarts: res.restarts,
        safe_events: a.map(|a| a.safe_events.clone()),
        saturated_commands: a.map(|a| a.saturated_commands),
        latency_buckets: a.map(|a| a.latency_buckets.clone()),
        world_process: a.and_then(|a| a.world_process.clone()),
        hosted: None,
        baseline: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kairos_actuator::SafeEvent;

    fn safe(at_s: f64, until_s: Option<f64>) -> SafeEvent {
        SafeEvent {
            at_s,
            why: "deadline".into(),
            until_s,
            last_sample_s: Some(at_s - 0.25),
        }
    }

    fn killed(role: Role, at_s: f64, restarted: Option<f64>) -> FaultRecord {
        let mut r = FaultRecord::new(role, Kind::Kill);
        r.at_s = Some(at_s);
        r.restarted_at_s = restarted;
        r
    }

    #[test]
    fn a_restart_whose_loop_never_resumed_is_an_error() {
        // kill-sensor@3 on the batch reactor (petc): restarted at 3.01, the actuator safe from
        // 3.18 to the end of a 10 s run.
        let f = [killed(Role::Sensor, 3.0, Some(3.01))];
        let e = not_resumed(&f, &[safe(3.18, None)], 10.0, 0.25).expect("not resumed");
        assert!(e.contains("sensor") && e.contains("3.180"), "{e}");
        // The restarted loop answered: the safe stay was left.
        assert_eq!(not_resumed(&f, &[safe(3.18, Some(3.2))], 10.0, 0.25), None);
        // Killed too near the end for the restarted loop to answer before it.
        assert_eq!(not_resumed(&f, &[safe(9.9, None)], 10.0, 0.25), None);
        // A restarted actuator that never got a command: safe ("resumed") from its checkpoint,
        // just before the kill.
        let ka = [killed(Role::Actuator, 3.0, Some(3.01))];
        let resumed = SafeEvent {
            why: "resumed".into(),
            ..safe(2.99, None)
        };
        assert!(not_resumed(&ka, &[resumed], 10.0, 0.25).is_some());
        // Without a restart the safe stay to the end is what --restart never promises.
        let never = [killed(Role::Sensor, 3.0, None)];
        assert_eq!(not_resumed(&never, &[safe(3.18, None)], 10.0, 0.25), None);
        // A refusal is the run's divergence, not a restart's failure.
        let refused = SafeEvent {
            why: "refused".into(),
            ..safe(5.0, None)
        };
        assert_eq!(not_resumed(&f, &[refused], 10.0, 0.25), None);
    }
}
