//! The messages, named by what flows. Fixed size, `#[repr(C)]`, `ZeroCopySend`, defined once.
//! Each carries a `seq` and CLOCK_MONOTONIC timestamps (ns), comparable across processes.
//! The `type_name` carries a wire version: a peer built from another kairos version fails to
//! open the service (iceoryx2 reports incompatible types) instead of misreading bytes.

use iceoryx2::prelude::*;
use kairos_core::integrate::MAX_MOMENTS;
use kairos_core::{MAX_M, MAX_N};

/// Sentinel for "none" in u64 fields.
pub const NONE_U64: u64 = u64::MAX;

/// [`PlantState::flags`] bit: the actuator is in its safe state (an observer such as
/// `kairos watch` sees safe-state events from it).
pub const PLANT_SAFE: u32 = 1;

/// [`PlantState::flags`] bit: the plant diverged and no longer moves (its actuator has ended):
/// a sensor waiting for a later step ends the run instead of waiting out its timeout.
pub const PLANT_DIVERGED: u32 = 2;

/// sensor → controller: the state x_k read at t_k.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kairos.sample.v3")]
pub struct Sample {
    /// k, from 0.
    pub seq: u64,
    /// t_k on the integration grid (steps of dt).
    pub step: u64,
    /// t_k, plant time, s.
    pub t_s: f64,
    /// x_k (first `n` entries).
    pub x: [f64; MAX_N],
    /// State dimension.
    pub n: u32,
    /// Reserved (0).
    pub flags: u32,
    /// When the sensor woke for this sample, ns.
    pub t_wake_ns: u64,
    /// When the sensor published it, ns.
    pub t_pub_ns: u64,
    /// The plant's cost integral ∫U dt at the reading (the plant state's).
    pub cost: f64,
    /// The plant's moments ∫x dt, ∫x_i x_j dt at the reading (`irl` only; zero otherwise;
    /// kairos_core::integrate::moments_len entries).
    pub moments: [f64; MAX_MOMENTS],
}

/// controller → actuator: u_k, to hold until the next command.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kairos.command.v2")]
pub struct Command {
    /// Sequence of commands (equals the sample's k).
    pub seq: u64,
    /// t_k in steps.
    pub step: u64,
    /// Δ_k in steps.
    pub interval_steps: u64,
    /// t_{k+1}, s.
    pub next_t_s: f64,
    /// u_k (first `m` entries); zero when refused.
    pub u: [f64; MAX_M],
    /// Input dimension.
    pub m: u32,
    /// 0: ok; otherwise the controller refused (1 + kairos_core::controller::Refusal index).
    pub refusal: u32,
    /// The sample's publish time, ns (latency is measured from here).
    pub t_sample_pub_ns: u64,
    /// When the controller published this command, ns.
    pub t_pub_ns: u64,
    /// How the controller's wait for the sample ended (`kairos_link::prewake::Catch` code:
    /// 0 not pre-woken, 1 caught by the spin, 2 woke late, 3 fell back to the event).
    pub wait: u32,
    /// Reserved (0).
    pub flags: u32,
}

/// controller → sensor: when to wake next, and the u_k now in force (the guarded sensor
/// integrates the model's prediction from x_k under it).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kairos.schedule.v2")]
pub struct Schedule {
    /// Equals the sample's k.
    pub seq: u64,
    /// t_{k+1} in steps.
    pub next_step: u64,
    /// t_{k+1}, s.
    pub next_t_s: f64,
    /// u_k (first `m` entries), as the command carries it.
    pub u: [f64; MAX_M],
    /// Input dimension.
    pub m: u32,
    /// Reserved (0).
    pub flags: u32,
    /// When the controller published it, ns.
    pub t_pub_ns: u64,
}

/// actuator → sensor (latest value): the physical plant's state.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kairos.plant.v3")]
pub struct PlantState {
    /// Updates written.
    pub seq: u64,
    /// Plant time in steps.
    pub step: u64,
    /// State.
    pub x: [f64; MAX_N],
    /// State dimension.
    pub n: u32,
    /// Bit 0 ([`PLANT_SAFE`]): the actuator applies its safe input. Other bits 0.
    pub flags: u32,
    /// ∫ xᵀQx + uᵀRu so far.
    pub cost: f64,
    /// CLOCK_MONOTONIC ns of plant time 0 (realtime clock), 0 before the loop started.
    pub epoch_ns: u64,
    /// When it was written, ns.
    pub t_pub_ns: u64,
    /// ∫x dt, ∫x_i x_j dt so far (kept for `irl` only; zero otherwise).
    pub moments: [f64; MAX_MOMENTS],
}

/// sensor → actuator, virtual clock only: advance the plant to `to_step` and report.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kairos.clock.v1")]
pub struct Tick {
    /// Ticks sent.
    pub seq: u64,
    /// Advance the plant to this step.
    pub to_step: u64,
    /// The command that must be in force first (its seq), or NONE_U64.
    pub after_command: u64,
}

/// [`WorldInput::flags`] bit: the run is over; the world may leave.
pub const WORLD_END: u32 = 1;

/// [`WorldInput::flags`] bit: realtime, the world paces itself. Hold `u` from now on and take
/// step k at the wall instant `due_ns + (k − to_step) · dt / speed` (CLOCK_MONOTONIC), publishing
/// each state as it is taken, until the next input; stop stepping when no input came for
/// [`WORLD_FREE_HOLD_MS`] (the actuator re-sends the input in force more often than that).
pub const WORLD_FREE: u32 = 2;

/// A self-paced world stops stepping after this long without an input ([`WORLD_FREE`]).
pub const WORLD_FREE_HOLD_MS: u64 = 500;

/// actuator → an external world process: advance to `to_step` under `u`, publishing a
/// [`WorldState`] after every step (lockstep), or, with [`WORLD_FREE`], hold `u` and step on
/// the world's own clock. The world protocol: docs/world.md.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kairos.world_input.v2")]
pub struct WorldInput {
    /// Inputs sent.
    pub seq: u64,
    /// Step to reach (plant time `to_step · dt`); the world's current step when only `flags`
    /// matter.
    pub to_step: u64,
    /// The integration step the run uses, s.
    pub dt: f64,
    /// The input to hold (first `m` entries).
    pub u: [f64; MAX_M],
    /// Input dimension.
    pub m: u32,
    /// Bit 0 ([`WORLD_END`]): the run is over; bit 1 ([`WORLD_FREE`]): pace yourself.
    pub flags: u32,
    /// When the actuator published it, ns.
    pub t_pub_ns: u64,
    /// [`WORLD_FREE`]: plant seconds per wall second (the run's `--speed`).
    pub speed: f64,
    /// [`WORLD_FREE`]: the wall instant (CLOCK_MONOTONIC ns) at which step `to_step` is due.
    pub due_ns: u64,
}

/// an external world process → actuator: its state after each step, and one answer to an
/// input that asks for no step (input 0 at start: the world's hello, its reset state).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kairos.world_state.v1")]
pub struct WorldState {
    /// States published before this one.
    pub seq: u64,
    /// Inputs the world has read (this one's included).
    pub inputs_read: u64,
    /// The input whose `u` it held over the step (the first answer to input 0 is the hello:
    /// step 0, its reset state).
    pub input_seq: u64,
    /// The world's step (plant time `step · dt`).
    pub step: u64,
    /// The state (first `n` entries).
    pub x: [f64; MAX_N],
    /// State dimension.
    pub n: u32,
    /// Input dimension.
    pub m: u32,
    /// The world's own integration step, s (0: it takes the run's `dt`).
    pub dt: f64,
    /// When the world took `input_seq` and applied it, ns (CLOCK_MONOTONIC).
    pub applied_ns: u64,
    /// When it published this state, ns.
    pub t_pub_ns: u64,
}

impl crate::channel::Payload for WorldInput {
    fn stamp(&mut self, t_pub_ns: u64) {
        self.t_pub_ns = t_pub_ns;
    }
}

impl crate::channel::Payload for WorldState {
    fn stamp(&mut self, t_pub_ns: u64) {
        self.t_pub_ns = t_pub_ns;
    }
}

impl Sample {
    /// A zeroed sample.
    pub fn zeroed() -> Sample {
        Sample {
            seq: 0,
            step: 0,
            t_s: 0.0,
            x: [0.0; MAX_N],
            n: 0,
            flags: 0,
            t_wake_ns: 0,
            t_pub_ns: 0,
            cost: 0.0,
            moments: [0.0; MAX_MOMENTS],
        }
    }
}

impl crate::channel::Payload for Sample {
    fn stamp(&mut self, t_pub_ns: u64) {
        self.t_pub_ns = t_pub_ns;
    }
}

impl crate::channel::Payload for Command {
    fn stamp(&mut self, t_pub_ns: u64) {
        self.t_pub_ns = t_pub_ns;
    }
}

impl crate::channel::Payload for Schedule {
    fn stamp(&mut self, t_pub_ns: u64) {
        self.t_pub_ns = t_pub_ns;
    }
}

impl crate::channel::Payload for PlantState {
    fn stamp(&mut self, t_pub_ns: u64) {
        self.t_pub_ns = t_pub_ns;
    }
}

impl crate::channel::Payload for Tick {}
