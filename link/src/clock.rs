//! Plant time, injected. A role's handlers never read a clock: its driver holds a [`Clock`]
//! and passes times in. Two implementations:
//!
//! - [`Monotonic`]: plant time follows CLOCK_MONOTONIC × speed from an epoch (the wall instant
//!   of plant time 0, fixed by the first sample). Every plant instant has a wall deadline.
//! - [`Virtual`]: lockstep. Plant time advances only when the loop moves it (the sensor's
//!   ticks), so no instant has a wall deadline and nothing is ever late — only absent.
//!
//! The wall-clock primitives (`now_ns`, `sleep_until_ns`, CPU time) live in [`crate::os`] and
//! are re-exported here.

pub use crate::os::{allowed_cpus, cpu_time_s, now_ns, pin_to_cpu, realtime_priority, secs, sleep_until_ns};

/// Plant time as a role's driver sees it.
pub trait Clock {
    /// Plant time now, s (lockstep: the last instant the loop reached; before the epoch: 0).
    fn now_s(&self) -> f64;
    /// The wall instant (CLOCK_MONOTONIC ns) at which plant time `t_s` is due, or `None` when
    /// plant time has no wall pace (lockstep) or no epoch yet.
    fn wall_of(&self, t_s: f64) -> Option<u64>;
    /// Wall ns a plant span of `span_s` lasts (0 in lockstep).
    fn wall_span_ns(&self, span_s: f64) -> u64;
    /// Whether plant time moves only when the loop moves it.
    fn lockstep(&self) -> bool;
    /// Anchor plant time 0 at the wall instant `epoch_ns` (realtime; kept once set).
    fn set_epoch(&mut self, epoch_ns: u64);
    /// The wall instant of plant time 0, if anchored (realtime).
    fn epoch_ns(&self) -> Option<u64>;
    /// Lockstep: the loop reached plant time `t_s` (ignored in realtime).
    fn advance_to(&mut self, t_s: f64);
}

/// Realtime: plant time = (CLOCK_MONOTONIC − epoch) × speed.
#[derive(Debug, Clone, Copy)]
pub struct Monotonic {
    speed: f64,
    epoch_ns: Option<u64>,
}

impl Monotonic {
    /// A clock running `speed` plant seconds per wall second, not yet anchored.
    pub fn new(speed: f64) -> Monotonic {
        Monotonic { speed, epoch_ns: None }
    }
}

impl Clock for Monotonic {
    fn now_s(&self) -> f64 {
        self.epoch_ns
            .map_or(0.0, |e| now_ns().saturating_sub(e) as f64 * 1e-9 * self.speed)
    }
    fn wall_of(&self, t_s: f64) -> Option<u64> {
        self.epoch_ns.map(|e| e.saturating_add(self.wall_span_ns(t_s)))
    }
    fn wall_span_ns(&self, span_s: f64) -> u64 {
        (span_s / self.speed * 1e9) as u64
    }
    fn lockstep(&self) -> bool {
        false
    }
    fn set_epoch(&mut self, epoch_ns: u64) {
        if self.epoch_ns.is_none() && epoch_ns != 0 {
            self.epoch_ns = Some(epoch_ns);
        }
    }
    fn epoch_ns(&self) -> Option<u64> {
        self.epoch_ns
    }
    fn advance_to(&mut self, _t_s: f64) {}
}

/// Lockstep: plant time is wherever the loop last moved it.
#[derive(Debug, Clone, Copy, Default)]
pub struct Virtual {
    now_s: f64,
}

impl Clock for Virtual {
    fn now_s(&self) -> f64 {
        self.now_s
    }
    fn wall_of(&self, _t_s: f64) -> Option<u64> {
        None
    }
    fn wall_span_ns(&self, _span_s: f64) -> u64 {
        0
    }
    fn lockstep(&self) -> bool {
        true
    }
    fn set_epoch(&mut self, _epoch_ns: u64) {}
    fn epoch_ns(&self) -> Option<u64> {
        None
    }
    fn advance_to(&mut self, t_s: f64) {
        self.now_s = self.now_s.max(t_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_maps_plant_time_to_wall_deadlines_at_its_speed() {
        let mut c = Monotonic::new(2.0);
        assert_eq!(c.wall_of(1.0), None, "no deadline before the epoch");
        c.set_epoch(1_000);
        c.set_epoch(5_000); // the first epoch stays
        assert_eq!(c.epoch_ns(), Some(1_000));
        assert_eq!(c.wall_of(1.0), Some(1_000 + 500_000_000));
        assert_eq!(c.wall_span_ns(0.5), 250_000_000);
        assert!(!c.lockstep());
    }

    #[test]
    fn virtual_time_moves_only_forward_and_has_no_deadlines() {
        let mut c = Virtual::default();
        c.advance_to(0.25);
        c.advance_to(0.1);
        assert_eq!(c.now_s(), 0.25);
        assert_eq!(c.wall_of(1.0), None);
        assert_eq!(c.wall_span_ns(1.0), 0);
        assert!(c.lockstep());
    }
}
