//! The latency tail's anatomy: every applied command's latency, by how the two waits of its
//! cycle ended — the controller's for the sample (carried in `Command::wait`) and the
//! actuator's for the command. A cycle's kind is the worse of the two ([`Catch`] order:
//! event < caught < late < fell back). With the overruns (commands later than the next
//! sample's instant) and the deadline misses (later than it plus the margin: the actuator
//! went safe) it says where a run's p99 and max come from (docs/tails.md).

use kairos_link::prewake::Catch;
use kairos_link::stats::{DurationHistogram, Percentiles};
use serde::{Deserialize, Serialize};

/// One kind's share of the cycles.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KindTail {
    /// Cycles of this kind.
    pub count: u64,
    /// Of all cycles recorded.
    pub share: f64,
    /// Their latency (sensor publish → actuator apply); null when none.
    pub latency_us: Option<Percentiles>,
    /// Histogram buckets (value ns, count), for `kairos plot` (`demo --out`'s
    /// latency_kinds.csv; not in the printed report).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub buckets: Vec<(u64, u64)>,
}

/// How many waits of one process ended each way.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Waits {
    /// Not pre-woken (blocked on the event).
    pub event: u64,
    /// Caught by the spin.
    pub caught: u64,
    /// The message was there when the process woke.
    pub late: u64,
    /// The spin ran out; blocked on the event.
    pub fell_back: u64,
}

impl TailReport {
    /// The kinds with their names, in [`Catch`] order.
    pub fn kinds(&self) -> [(&'static str, &KindTail); 4] {
        [
            ("event", &self.event),
            ("caught", &self.caught),
            ("late", &self.late),
            ("fell_back", &self.fell_back),
        ]
    }

    /// The same without the histogram buckets (the printed report).
    pub fn without_buckets(mut self) -> TailReport {
        for k in [&mut self.event, &mut self.caught, &mut self.late, &mut self.fell_back] {
            k.buckets.clear();
        }
        self
    }
}

impl Waits {
    fn add(&mut self, c: Catch) {
        *match c {
            Catch::Event => &mut self.event,
            Catch::Caught => &mut self.caught,
            Catch::Late => &mut self.late,
            Catch::FellBack => &mut self.fell_back,
        } += 1;
    }
}

/// The `tail` object of the actuator's report (and the demo's).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TailReport {
    /// Commands applied and recorded (realtime).
    pub cycles: u64,
    /// The cycles by kind.
    pub event: KindTail,
    /// Both waits caught by their spins.
    pub caught: KindTail,
    /// A wake-up came after its message (neither fell back).
    pub late: KindTail,
    /// A spin ran out.
    pub fell_back: KindTail,
    /// The controller's waits for the samples answered.
    pub controller: Waits,
    /// The actuator's waits for the commands applied.
    pub actuator: Waits,
    /// Commands applied after t_{k+1}: the next sample was due before this one's answer.
    pub overruns: u64,
    /// Commands not there by t_{k+1} + the margin (the actuator went safe: `safe_events`
    /// with why "deadline").
    pub deadline_misses: u64,
}

/// What the actuator records per cycle.
#[derive(Debug, Clone, Default)]
pub struct Tail {
    kinds: [DurationHistogram; 4],
    controller: Waits,
    actuator: Waits,
    overruns: u64,
}

impl Tail {
    /// One applied command: the controller's wait (`controller`, from the command), the
    /// actuator's own, its latency, and whether it came after the next sample's instant.
    pub fn record(&mut self, controller: Catch, actuator: Catch, latency_ns: u64, overrun: bool) {
        self.controller.add(controller);
        self.actuator.add(actuator);
        self.kinds[controller.max(actuator) as usize].record_ns(latency_ns);
        self.overruns += overrun as u64;
    }

    /// Cycles recorded.
    pub fn cycles(&self) -> u64 {
        self.kinds.iter().map(DurationHistogram::count).sum()
    }

    /// The report, with the deadline misses counted elsewhere (the safe events).
    pub fn report(&self, deadline_misses: u64) -> TailReport {
        let n = self.cycles();
        let kind = |c: Catch| {
            let h = &self.kinds[c as usize];
            KindTail {
                count: h.count(),
                share: if n == 0 { 0.0 } else { h.count() as f64 / n as f64 },
                latency_us: h.summary(),
                buckets: h.buckets(),
            }
        };
        TailReport {
            cycles: n,
            event: kind(Catch::Event),
            caught: kind(Catch::Caught),
            late: kind(Catch::Late),
            fell_back: kind(Catch::FellBack),
            controller: self.controller,
            actuator: self.actuator,
            overruns: self.overruns,
            deadline_misses,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cycle_is_the_worse_of_its_two_waits_and_every_count_adds_up() {
        let mut t = Tail::default();
        t.record(Catch::Caught, Catch::Caught, 20_000, false);
        t.record(Catch::Caught, Catch::Late, 300_000, false);
        t.record(Catch::FellBack, Catch::Caught, 900_000, true);
        t.record(Catch::Event, Catch::Event, 250_000, false);
        let r = t.report(2);
        assert_eq!(r.cycles, 4);
        assert_eq!(
            (r.event.count, r.caught.count, r.late.count, r.fell_back.count),
            (1, 1, 1, 1)
        );
        assert_eq!(r.controller.caught, 2);
        assert_eq!(r.actuator.caught, 2);
        assert_eq!(r.actuator.late, 1);
        assert_eq!(r.controller.fell_back, 1);
        assert_eq!(r.overruns, 1);
        assert_eq!(r.deadline_misses, 2);
        let fb = r.fell_back.latency_us.expect("one value");
        assert!((fb.max - 900.0).abs() < 1.0, "{fb:?}");
        assert!(r.late.buckets.iter().map(|b| b.1).sum::<u64>() == 1);
        assert!((r.caught.share - 0.25).abs() < 1e-12);
    }

    #[test]
    fn an_unknown_wire_code_is_an_event_wait() {
        assert_eq!(Catch::from_code(7), Catch::Event);
        for c in Catch::ALL {
            assert_eq!(Catch::from_code(c.code()), c);
        }
    }
}
