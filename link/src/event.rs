//! What a role's driver hands its role: one message, or one thing that happened in time.
//! A role's `run` is a loop of "driver: next event → role: handle it → driver: send what it
//! answered", so the role itself never touches a port or a clock (see docs/architecture.md).

use crate::payload::{Command, PlantState, Sample, Schedule, Tick};

/// One input of a role.
#[derive(Debug, Clone, Copy)]
pub enum Event {
    /// sensor → controller.
    Sample(Sample),
    /// controller → sensor.
    Schedule(Schedule),
    /// controller → actuator.
    Command(Command),
    /// Lockstep: advance the plant (sensor → actuator).
    Tick(Tick),
    /// The plant state, read at a wake-up the role asked for.
    Plant(PlantState),
    /// A wall deadline passed: a message due by now did not come.
    Deadline,
    /// The run reached its end (plant time t_end, or the plant diverged).
    End,
    /// A peer left the run (its port closed).
    PeerGone,
    /// A termination request (SIGINT, SIGTERM) arrived.
    Terminate,
}
