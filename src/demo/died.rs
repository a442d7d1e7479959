//! Reports of roles that died and were not restarted, from their last checkpoints (the
//! counters up to the death; what only the live process knew is absent or zero).

use kairos_actuator::ActuatorReport;
use kairos_controller::ControllerReport;
use kairos_link::stats::Percentiles;
use kairos_sensor::SensorReport;

/// The sensor's report from its checkpoint.
pub fn sensor(c: kairos_sensor::Checkpoint) -> SensorReport {
    SensorReport {
        role: "sensor".into(),
        sample_sent: c.sample_sent,
        schedule_received: c.schedule_received,
        plant_received: c.plant_received,
        tick_sent: 0,
        wakeups: c.wakeups,
        overruns: c.overruns,
        stale_reads: c.stale,
        wake_jitter_us: None,
        prewake: None,
        controller_silent_at_s: c.controller_silent_at_s,
        actuator_silent_at_s: c.actuator_silent_at_s,
        guard_wakeups: Some(c.guard_wakeups),
        pushes: c.reactions.report(),
        resumed: false,
        checkpoint_error: None,
        cpu_s: None,
        cpu_total_s: 0.0,
        wall_s: 0.0,
        error: None,
    }
}

/// The controller's report from its checkpoint.
pub fn controller(c: kairos_controller::Checkpoint) -> ControllerReport {
    ControllerReport {
        role: "controller".into(),
        sample_received: c.sample_received,
        sample_skipped: c.sample_skipped,
        command_sent: c.command_sent,
        schedule_sent: c.schedule_sent,
        samples: c.log.samples,
        interval_min_s: None,
        interval_max_s: None,
        interval_mean_s: None,
        trajectory_hash: c.log.hash_hex(),
        weights: c.weights,
        refused_at_s: c.refused.as_ref().map(|r| r.0),
        refusal: c.refused.map(|r| r.1),
        // The Zeno watch is in the log a replacement resumes; a controller that died for good
        // leaves it unread (its log counts steps, and dt is not in the checkpoint).
        zeno_at_s: None,
        step_us: Percentiles::default(),
        sensor_silent_at_s: c.sensor_silent_at_s,
        resumed: false,
        prepared_used: 0,
        critic_updates: 0,
        identification: None,
        prewake: None,
        checkpoint_error: None,
        trace_error: None,
        cpu_s: None,
        cpu_total_s: 0.0,
        wall_s: 0.0,
        error: None,
    }
}

/// The actuator's report from its checkpoint.
pub fn actuator(c: kairos_actuator::Checkpoint) -> ActuatorReport {
    ActuatorReport {
        role: "actuator".into(),
        command_received: c.command_received,
        command_skipped: c.command_skipped,
        applied: c.applied,
        tick_received: 0,
        plant_sent: c.plant_sent,
        latency_us: Percentiles::default(),
        hop1_us: Percentiles::default(),
        hop2_us: Percentiles::default(),
        latency_buckets: c.latency_buckets,
        cost: c.plant.cost,
        peak_norm: c.plant.peak_norm,
        final_state: c.plant.x,
        t_end_s: 0.0,
        settling_time_s: None,
        diverged_at_s: None,
        refused_commands: c.refused,
        saturated_commands: c.saturated,
        safe_events: c.safe_events,
        resumed: false,
        prewake: None,
        tail: None,
        checkpoint_error: None,
        trace_error: None,
        cpu_s: None,
        cpu_total_s: 0.0,
        wall_s: 0.0,
        error: None,
        world_process: None,
    }
}
