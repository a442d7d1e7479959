//! Schedule-aware wake-up: every party knows t_{k+1} in advance, so a consumer can sleep
//! (clock_nanosleep, absolute) to just before the message is due and then spin briefly for it
//! — latency near the busy-poll floor at near-sleeping CPU. The margin adapts to the measured
//! lateness of this process's own wake-ups and of the message's arrival; a spin that runs out
//! falls back to blocking on the event (host stalls of several ms happen).

use serde::Serialize;

use crate::clock::{now_ns, sleep_until_ns};

const WINDOW: usize = 64;

/// A ring of the last WINDOW values and its quantiles.
#[derive(Debug, Clone)]
struct Ring {
    v: [i64; WINDOW],
    len: usize,
    next: usize,
}

impl Ring {
    fn new() -> Ring {
        Ring {
            v: [0; WINDOW],
            len: 0,
            next: 0,
        }
    }
    fn push(&mut self, x: i64) {
        self.v[self.next] = x;
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
    }
    fn quantile(&self, q: f64) -> Option<i64> {
        if self.len == 0 {
            return None;
        }
        let mut s = self.v;
        let s = &mut s[..self.len];
        s.sort_unstable();
        Some(s[((self.len - 1) as f64 * q).round() as usize])
    }
}

/// Statistics of the pre-wake, reported per process.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct PrewakeStats {
    /// Messages awaited by pre-waking.
    pub waits: u64,
    /// Of these, found while spinning (we were awake before it came).
    pub hits: u64,
    /// Already there when we woke (we woke too late; the margin grows).
    pub late_wakes: u64,
    /// Spins that ran out (fell back to blocking).
    pub misses: u64,
    /// Total time spent spinning, s.
    pub spin_s: f64,
    /// The current wake-ahead margin, µs.
    pub margin_us: f64,
}

/// Adaptive pre-wake for one message stream.
///
/// The wake-up target is `deadline + early − margin`, where `early` is a low quantile of the
/// observed arrival offsets (arrival − deadline: the producer's own lateness and the hop) and
/// `margin` is adapted AIMD-style: a wake-up that finds the message already there grows it by
/// half (we woke too late), a spin longer than the aim shrinks it by an eighth of the excess.
#[derive(Debug, Clone)]
pub struct Prewake {
    arrival: Ring,
    margin_ns: i64,
    aim_spin_ns: i64,
    max_spin_ns: i64,
    stats: PrewakeStats,
}

impl Default for Prewake {
    fn default() -> Self {
        Prewake {
            arrival: Ring::new(),
            margin_ns: 300_000,
            aim_spin_ns: 40_000,
            max_spin_ns: 3_000_000,
            stats: PrewakeStats::default(),
        }
    }
}

impl Prewake {
    /// Sleep until shortly before a message due around `deadline_ns` (the instant the
    /// producer acts), then spin on `ready()`. Returns true if the message is there; false if
    /// the spin ran out (the caller then blocks on the event).
    pub fn wait(&mut self, deadline_ns: u64, mut ready: impl FnMut() -> bool) -> bool {
        self.stats.waits += 1;
        let early = self.arrival.quantile(0.1).unwrap_or(0);
        let late = self.arrival.quantile(0.99).unwrap_or(500_000).max(early);
        let target = (deadline_ns as i64 + early - self.margin_ns).max(0) as u64;
        if now_ns() < target {
            sleep_until_ns(target);
        }
        let spin_start = now_ns();
        if ready() {
            // Woke too late: the message was waiting for us.
            self.stats.late_wakes += 1;
            self.arrival.push(spin_start as i64 - deadline_ns as i64);
            self.margin_ns = (self.margin_ns * 3 / 2 + 20_000).min(self.max_spin_ns);
            self.stats.margin_us = self.margin_ns as f64 / 1e3;
            return true;
        }
        let end = (deadline_ns as i64 + late + self.margin_ns).min(spin_start as i64 + self.max_spin_ns) as u64;
        loop {
            if ready() {
                let t = now_ns();
                self.arrival.push(t as i64 - deadline_ns as i64);
                self.stats.hits += 1;
                let spun = (t - spin_start) as i64;
                self.stats.spin_s += spun as f64 * 1e-9;
                if spun > self.aim_spin_ns {
                    self.margin_ns = (self.margin_ns - (spun - self.aim_spin_ns) / 8).max(20_000);
                }
                self.stats.margin_us = self.margin_ns as f64 / 1e3;
                return true;
            }
            let t = now_ns();
            if t >= end.max(spin_start + 20_000) {
                self.stats.misses += 1;
                self.stats.spin_s += (t - spin_start) as f64 * 1e-9;
                return false;
            }
            // Yield rather than hint: on two cores a pure spinner keeps the sensor (whose
            // wake-up produces the message) off the CPU for a time slice.
            std::thread::yield_now();
        }
    }

    /// Record the arrival of a message that came while blocking (after a miss), so the
    /// window learns how late it can be.
    pub fn arrived_late(&mut self, deadline_ns: u64) {
        self.arrival.push(now_ns() as i64 - deadline_ns as i64);
    }

    /// The statistics.
    pub fn stats(&self) -> PrewakeStats {
        self.stats
    }
}
