//! Schedule-aware wake-up: every party knows t_{k+1} in advance, so a consumer can sleep
//! (clock_nanosleep, absolute) to just before the message is due and then spin briefly for it
//! — latency near the busy-poll floor at near-sleeping CPU. The margin adapts to the measured
//! lateness of this process's own wake-ups and of the message's arrival; a spin that runs out
//! falls back to blocking on the event (host stalls of several ms happen).

use serde::{Deserialize, Serialize};

use crate::clock::{now_ns, sleep_until_ns};

/// A ring of the last W values and its quantiles.
#[derive(Debug, Clone)]
struct Ring<const W: usize> {
    v: [i64; W],
    len: usize,
    next: usize,
}

impl<const W: usize> Ring<W> {
    fn new() -> Self {
        Ring {
            v: [0; W],
            len: 0,
            next: 0,
        }
    }
    fn push(&mut self, x: i64) {
        self.v[self.next] = x;
        self.next = (self.next + 1) % W;
        self.len = (self.len + 1).min(W);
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PrewakeStats {
    /// Messages awaited by pre-waking.
    pub waits: u64,
    /// Of these, found while spinning (we were awake before it came).
    pub hits: u64,
    /// Already there when we woke (we woke too late; the lateness is in the margin's window).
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
/// The wake-up target is `deadline + early − margin`. `early` is a low quantile of the
/// observed arrival offsets (arrival − deadline: the producer's own lateness and the hop).
/// `margin` is a high quantile of this process's own lateness out of clock_nanosleep (the
/// 99.5th percentile of the last 256 — once the window is full, the second largest: one host
/// stall does not move it; before, the largest)
/// plus a guard, capped at 1 ms — a spin of a few hundred µs per interval is a fraction of a
/// percent of a core at 50 ms, while a wake-up that comes after the message costs the whole
/// lateness. (Measured here: with the 97th percentile of the last 64, 2–5 % of wake-ups came
/// late and set the p99; with this, 1–1.5 %, at about twice the spin — 0.6 % of a core.)
#[derive(Debug, Clone)]
pub struct Prewake {
    arrival: Ring<64>,
    lateness: Ring<256>,
    guard_ns: i64,
    max_margin_ns: i64,
    max_spin_ns: i64,
    stats: PrewakeStats,
}

impl Default for Prewake {
    fn default() -> Self {
        Prewake {
            arrival: Ring::new(),
            lateness: Ring::new(),
            guard_ns: 30_000,
            max_margin_ns: 1_000_000,
            max_spin_ns: 3_000_000,
            stats: PrewakeStats::default(),
        }
    }
}

impl Prewake {
    /// The current wake-ahead margin, ns: before anything is measured, 300 µs (what
    /// clock_nanosleep's lateness needs on the machines measured).
    fn margin_ns(&self) -> i64 {
        let hi = self.lateness.quantile(0.995).unwrap_or(270_000);
        (hi + self.guard_ns).min(self.max_margin_ns)
    }

    /// Sleep until shortly before a message due around `deadline_ns` (the instant the
    /// producer acts), then spin on `ready()`. Returns true if the message is there; false if
    /// the spin ran out (the caller then blocks on the event).
    pub fn wait(&mut self, deadline_ns: u64, mut ready: impl FnMut() -> bool) -> bool {
        self.stats.waits += 1;
        let early = self.arrival.quantile(0.1).unwrap_or(0);
        let late = self.arrival.quantile(0.99).unwrap_or(500_000).max(early);
        let margin = self.margin_ns();
        self.stats.margin_us = margin as f64 / 1e3;
        let target = (deadline_ns as i64 + early - margin).max(0) as u64;
        if now_ns() < target {
            sleep_until_ns(target);
            self.lateness.push(now_ns() as i64 - target as i64);
        }
        let spin_start = now_ns();
        if ready() {
            // Woke too late: the message was waiting for us.
            self.stats.late_wakes += 1;
            self.arrival.push(spin_start as i64 - deadline_ns as i64);
            return true;
        }
        let end = (deadline_ns as i64 + late + margin).min(spin_start as i64 + self.max_spin_ns) as u64;
        loop {
            if ready() {
                let t = now_ns();
                self.arrival.push(t as i64 - deadline_ns as i64);
                self.stats.hits += 1;
                self.stats.spin_s += (t - spin_start) as f64 * 1e-9;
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

    /// Wake at `deadline_ns` itself rather than late: sleep to the adaptive margin before it,
    /// run `warm` (bring the caches of the work due at the deadline back), then spin to the
    /// instant. Clock_nanosleep alone is late by 100–500 µs here; this is late by about one
    /// yield. Returns the lateness, ns.
    pub fn wake_at(&mut self, deadline_ns: u64, mut warm: impl FnMut()) -> u64 {
        let mut warmed = false;
        self.wait(deadline_ns, || {
            if !warmed {
                warm();
                warmed = true;
            }
            now_ns() >= deadline_ns
        });
        if now_ns() < deadline_ns {
            sleep_until_ns(deadline_ns);
        }
        now_ns().saturating_sub(deadline_ns)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_quantiles_cover_the_window_only() {
        let mut r = Ring::<4>::new();
        assert_eq!(r.quantile(0.5), None);
        for x in [10, 20, 30, 40, 50] {
            r.push(x);
        }
        // 10 fell out of the window of four.
        assert_eq!(r.quantile(0.0), Some(20));
        assert_eq!(r.quantile(1.0), Some(50));
    }

    #[test]
    fn wake_at_is_never_early_and_accounts_every_wait() {
        let mut pw = Prewake::default();
        for k in 1..=20u64 {
            let d = now_ns() + 2_000_000;
            let mut warmed = 0;
            let late = pw.wake_at(d, || warmed += 1);
            let t = now_ns();
            assert!(t >= d, "woke {} ns early", d - t);
            assert!(late <= t - d);
            assert_eq!(warmed, 1, "warm runs once per wake-up");
            let s = pw.stats();
            assert_eq!(s.waits, k);
            assert_eq!(s.hits + s.late_wakes + s.misses, k);
            // Its own clock cannot be missed.
            assert_eq!(s.misses, 0);
            assert!(s.margin_us > 0.0 && s.margin_us <= 1000.0, "{s:?}");
        }
    }
}
