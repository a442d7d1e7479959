//! Schedule-aware wake-up: every party knows t_{k+1} in advance, so a consumer can sleep
//! (clock_nanosleep, absolute) to just before the message is due and then spin briefly for it
//! — latency near the busy-poll floor at near-sleeping CPU. The margin adapts to the measured
//! lateness of this process's own wake-ups and of the message's arrival, within a CPU budget
//! (a share of the interval); a spin that runs out falls back to blocking on the event (host
//! stalls of several ms happen). Each wait says how it ended ([`Catch`]): the tail's anatomy
//! (docs/tails.md).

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
        if q >= 1.0 {
            // The largest, without the copy and selection (1024 values at every wake-up).
            return self.v[..self.len].iter().copied().max();
        }
        let mut s = self.v;
        let s = &mut s[..self.len];
        let k = ((self.len - 1) as f64 * q).round() as usize;
        Some(*s.select_nth_unstable(k).1)
    }
}

/// How one pre-woken wait ended. The wire code (`Command::wait`) is the discriminant; a
/// cycle's kind is the larger of its two consumers' codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[repr(u32)]
pub enum Catch {
    /// Not pre-woken: blocked on the event from the start (the first message, a role
    /// without pre-wake, or no deadline known).
    #[default]
    Event = 0,
    /// Awake before the message came; the spin caught it.
    Caught = 1,
    /// The message was already there when the process woke (the wake-up came late).
    Late = 2,
    /// The spin ran out before the message came; the process then looked for it every 50 µs
    /// for up to 5 ms, then blocked on the event.
    FellBack = 3,
}

impl Catch {
    /// Every kind, in code order.
    pub const ALL: [Catch; 4] = [Catch::Event, Catch::Caught, Catch::Late, Catch::FellBack];

    /// The wire code.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// From a wire code (an unknown one, from a newer peer, counts as `Event`).
    pub fn from_code(c: u32) -> Catch {
        Catch::ALL.get(c as usize).copied().unwrap_or(Catch::Event)
    }

    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Catch::Event => "event",
            Catch::Caught => "caught",
            Catch::Late => "late",
            Catch::FellBack => "fell_back",
        }
    }
}

/// The default CPU budget of the pre-wake's spin: a share of each interval (the margin is
/// capped at it).
pub const DEFAULT_BUDGET: f64 = 0.02;

/// A gap between two polls of a spin longer than this means the process lost its CPU.
const PREEMPTED_NS: u64 = 50_000;

/// After a spin ran out: how long to sleep between looks (the message is late: its producer
/// woke late, or lost its CPU), and for how long at most (then the caller blocks on the
/// event). Polling rather than blocking at once: the producer does not notify a consumer it
/// believes is spinning until 1 ms later (sensor/src/driver.rs).
const SLOW_POLL_NS: u64 = 50_000;
const SLOW_POLL_FOR_NS: u64 = 5_000_000;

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
    /// Spins during which the process lost its CPU for over 50 µs between two polls (another
    /// task, or the hypervisor, ran instead).
    #[serde(default)]
    pub preempted: u64,
    /// The longest such gap, µs.
    #[serde(default)]
    pub max_gap_us: f64,
    /// Waits whose margin was cut to the CPU budget (the wake-up could have needed more).
    #[serde(default)]
    pub budget_capped: u64,
}

/// Adaptive pre-wake for one message stream.
///
/// The wake-up target is `deadline + early − margin`. `early` is a low quantile of the
/// observed arrival offsets (arrival − deadline: the producer's own lateness and the hop).
/// `margin` is the largest of this process's own lateness out of clock_nanosleep over its last
/// 1024 wake-ups, plus a guard, capped at 1 ms and at the CPU budget (a share of this
/// interval): a spin of a few hundred µs per 50 ms interval is under 1 % of a core, while a
/// wake-up that comes after the message costs the whole lateness. (Measured here: with the
/// 99.5th percentile of the last 256, 1–1.5 % of wake-ups came late and set the p99;
/// docs/tails.md has what the largest of 1024 gives.)
#[derive(Debug, Clone)]
pub struct Prewake {
    arrival: Ring<64>,
    lateness: Ring<1024>,
    guard_ns: i64,
    max_margin_ns: i64,
    max_spin_ns: i64,
    /// The spin's CPU budget: a share of each interval.
    budget: f64,
    last_deadline: Option<u64>,
    stats: PrewakeStats,
}

impl Default for Prewake {
    fn default() -> Self {
        Prewake {
            arrival: Ring::new(),
            lateness: Ring::new(),
            guard_ns: 50_000,
            max_margin_ns: 1_000_000,
            max_spin_ns: 3_000_000,
            budget: DEFAULT_BUDGET,
            last_deadline: None,
            stats: PrewakeStats::default(),
        }
    }
}

impl Prewake {
    /// For this thread, with the spin's CPU budget `share` of each interval (0 < share ≤ 1).
    /// Sets the thread's timer slack to 1 ns: clock_nanosleep's default slack of 50 µs would
    /// be lateness the margin has to cover (and spin through).
    pub fn new(share: f64) -> Prewake {
        crate::os::tight_timer_slack();
        Prewake {
            budget: share.clamp(1e-4, 1.0),
            ..Prewake::default()
        }
    }

    /// [`Prewake::new`] for a loop that pre-wakes (`on`), else an unused default (the thread's
    /// timer slack left as it is).
    pub fn for_loop(on: bool, share: f64) -> Prewake {
        if on {
            Prewake::new(share)
        } else {
            Prewake::default()
        }
    }

    /// The wake-ahead margin for an interval of `interval_ns` (None: not known yet), ns, and
    /// whether the budget cut it: before anything is measured, 300 µs (what clock_nanosleep's
    /// lateness needs on the machines measured).
    fn margin_ns(&self, interval_ns: Option<u64>) -> (i64, bool) {
        let hi = self.lateness.quantile(1.0).unwrap_or(270_000);
        let want = (hi + self.guard_ns).min(self.max_margin_ns);
        let cap = interval_ns.map_or(i64::MAX, |i| (i as f64 * self.budget) as i64);
        // (Capped only when it binds: intervals differ from the nominal by µs.)
        (want.min(cap), cap + 1_000 < want)
    }

    /// Sleep until shortly before a message due around `deadline_ns` (the instant the
    /// producer acts), then spin on `ready()`. Says how it ended and whether the message is
    /// there: [`Catch::Caught`] and [`Catch::Late`] with it; [`Catch::FellBack`] when the spin
    /// ran out — then it looks every 50 µs for up to 5 ms and says whether
    /// that found it (if not, the caller blocks on the event).
    pub fn wait(&mut self, deadline_ns: u64, mut ready: impl FnMut() -> bool) -> (Catch, bool) {
        self.stats.waits += 1;
        let interval = self
            .last_deadline
            .replace(deadline_ns)
            .and_then(|d| deadline_ns.checked_sub(d))
            .filter(|&i| i > 0);
        // At most the guard: arrivals recorded after fallbacks (ms late) must not move the
        // target past the deadline (every wake-up would then come late, and stay late).
        let early = self.arrival.quantile(0.1).unwrap_or(0).clamp(0, self.guard_ns);
        let late = self.arrival.quantile(0.99).unwrap_or(500_000).max(early);
        let (margin, capped) = self.margin_ns(interval);
        self.stats.budget_capped += capped as u64;
        self.stats.margin_us = margin as f64 / 1e3;
        let target = (deadline_ns as i64 + early - margin).max(0) as u64;
        if now_ns() < target {
            sleep_until_ns(target);
            // Past the largest margin there is, lateness is not the timer's but a stall
            // (SIGSTOP, a host pause): no margin covers it, and kept in the window it would
            // hold the margin at its cap for the next 1024 wake-ups.
            let late = now_ns() as i64 - target as i64;
            if late <= self.max_margin_ns {
                self.lateness.push(late);
            }
        }
        let spin_start = now_ns();
        if ready() {
            // Woke too late: the message was waiting for us. When it came is not known (only
            // that it was before now): recording the wake-up as its arrival would move the
            // next target later, and the next wake-up later still (at 1 ms intervals, where
            // most wake-ups come late, that ratchet held the latency at ≈ 460 µs).
            self.stats.late_wakes += 1;
            return (Catch::Late, true);
        }
        let max_spin = interval.map_or(self.max_spin_ns, |i| {
            self.max_spin_ns
                .min(((4.0 * self.budget * i as f64) as i64).max(50_000))
        });
        let end = (deadline_ns as i64 + late + margin).min(spin_start as i64 + max_spin) as u64;
        let (mut prev, mut gap) = (spin_start, 0u64);
        let caught = loop {
            let got = ready();
            let t = now_ns();
            gap = gap.max(t.saturating_sub(prev));
            prev = t;
            if got {
                self.arrival.push(t as i64 - deadline_ns as i64);
                self.stats.hits += 1;
                break Catch::Caught;
            }
            if t >= end.max(spin_start + 20_000) {
                self.stats.misses += 1;
                break Catch::FellBack;
            }
            // Yield rather than hint: on two cores a pure spinner keeps the sensor (whose
            // wake-up produces the message) off the CPU for a time slice.
            std::thread::yield_now();
        };
        self.stats.spin_s += (prev - spin_start) as f64 * 1e-9;
        if gap > PREEMPTED_NS {
            self.stats.preempted += 1;
            self.stats.max_gap_us = self.stats.max_gap_us.max(gap as f64 / 1e3);
        }
        if caught == Catch::Caught {
            return (caught, true);
        }
        // (5 ms even at 1 ms intervals: the sensor's notify may be 1 ms away.)
        let until = prev + SLOW_POLL_FOR_NS;
        while now_ns() < until {
            sleep_until_ns(now_ns() + SLOW_POLL_NS);
            if ready() {
                self.arrival.push(now_ns() as i64 - deadline_ns as i64);
                return (caught, true);
            }
        }
        (caught, false)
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
        // A message later than the longest spin is a stalled peer, not the hop: kept, it
        // would set the spin's end (the 0.99 quantile) for the next 64 waits.
        let late = now_ns() as i64 - deadline_ns as i64;
        if late <= self.max_spin_ns {
            self.arrival.push(late);
        }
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
