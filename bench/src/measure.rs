//! What one measured loop is and what its three role processes share: the [`LoopSpec`]
//! (pacing and timeouts), each role's [`RoleReport`], the actuator's [`Meter`], and the stop
//! flag a role's loops check. Both the parent ([`crate::procs`]) and the roles
//! ([`crate::floor`], [`crate::uds`]) use it; it uses neither.

use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{bail, Result};
use kairos_link::clock::{now_ns, sleep_until_ns};
use kairos_link::payload::{Command, Sample};
use kairos_link::stats::{DurationHistogram, Percentiles};
use serde::{Deserialize, Serialize};

/// How often the sensor publishes and how many samples a run counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopSpec {
    /// Samples measured.
    pub samples: u64,
    /// Samples sent first and not measured (first page faults, connections).
    pub warmup: u64,
    /// Interval between the sensor's samples (absolute deadlines), ms.
    pub interval_ms: f64,
}

impl LoopSpec {
    /// The sensor's k-th sample of a measured loop: the pendulum's x0, stamped now (the
    /// first `warmup` flagged as not measured). Shared by every transport.
    pub fn probe_sample(&self, k: u64) -> Sample {
        let mut s = Sample::zeroed();
        s.t_wake_ns = now_ns();
        s.seq = k;
        s.step = k;
        s.t_s = k as f64 * self.interval_ms * 1e-3;
        s.x[0] = 1.0;
        s.x[1] = -1.0;
        s.n = 2;
        s.flags = u32::from(k < self.warmup);
        s.t_pub_ns = now_ns();
        s
    }

    /// The sensor's side of every transport: sleep to each absolute deadline (the first one
    /// interval from now), hand probe sample k to `send`, count it in `rep.sent`.
    pub fn pace(&self, rep: &mut RoleReport, mut send: impl FnMut(u64, Sample) -> Result<()>) -> Result<()> {
        let (total, step) = (self.total(), self.interval_ns());
        let t0 = now_ns() + step;
        for k in 0..total {
            if stop_requested() {
                bail!("stopped after {k} of {total} samples");
            }
            sleep_until_ns(t0 + k * step);
            send(k, self.probe_sample(k))?;
            rep.sent += 1;
        }
        Ok(())
    }

    /// Samples sent in all.
    pub fn total(&self) -> u64 {
        self.warmup + self.samples
    }
    /// The interval, ns.
    pub fn interval_ns(&self) -> u64 {
        (self.interval_ms * 1e6).round().max(1.0) as u64
    }
    /// How long the sensor publishes.
    pub fn expected(&self) -> Duration {
        Duration::from_nanos(self.interval_ns().saturating_mul(self.total()))
    }
    /// How long the peers may take to connect.
    pub fn startup_timeout(&self) -> Duration {
        Duration::from_secs(15)
    }
    /// How long a receiver waits for the next message once the run is going.
    pub fn idle_timeout(&self) -> Duration {
        Duration::from_secs(5).max(Duration::from_nanos(self.interval_ns().saturating_mul(50)))
    }
    /// When the parent kills the children: start-up, the run, and a quarter of it to spare.
    pub fn hard_timeout(&self) -> Duration {
        self.startup_timeout() + self.idle_timeout() + self.expected().mul_f64(1.25) + Duration::from_secs(10)
    }
}

/// What one role process reports (one JSON line on its stdout).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RoleReport {
    /// sensor | controller | actuator.
    pub role: String,
    /// Messages sent (the sensor's samples, the controller's commands).
    pub sent: u64,
    /// Messages received.
    pub received: u64,
    /// Messages whose seq was not the one expected next (the actuator; 0 on a sound wire).
    pub out_of_order: u64,
    /// First publish → final receive over the measured samples (the actuator).
    pub latency_us: Option<Percentiles>,
    /// Sensor publish → controller publish (hop 1 and the forward), the actuator.
    pub first_hop_us: Option<Percentiles>,
    /// Controller publish → actuator receive (hop 2), the actuator.
    pub second_hop_us: Option<Percentiles>,
    /// CPU time of the process (user + system), s.
    pub cpu_s: f64,
    /// Why the role gave up.
    pub error: Option<String>,
}

/// The actuator's measurement: every command counted and checked for order, the measured
/// ones (past the warm-up) timed end to end and per hop.
pub(crate) struct Meter {
    warmup: u64,
    next: u64,
    received: u64,
    out_of_order: u64,
    total: DurationHistogram,
    first: DurationHistogram,
    second: DurationHistogram,
}

impl Meter {
    pub(crate) fn new(warmup: u64) -> Meter {
        Meter {
            warmup,
            next: 0,
            received: 0,
            out_of_order: 0,
            total: DurationHistogram::default(),
            first: DurationHistogram::default(),
            second: DurationHistogram::default(),
        }
    }

    /// A command received at `t_ns`.
    #[inline]
    pub(crate) fn record(&mut self, c: &Command, t_ns: u64) {
        self.received += 1;
        if c.seq != self.next {
            self.out_of_order += 1;
        }
        self.next = c.seq + 1;
        if c.seq >= self.warmup {
            self.total.record_diff_ns(t_ns, c.t_sample_pub_ns);
            self.first.record_diff_ns(c.t_pub_ns, c.t_sample_pub_ns);
            self.second.record_diff_ns(t_ns, c.t_pub_ns);
        }
    }

    pub(crate) fn received(&self) -> u64 {
        self.received
    }

    pub(crate) fn report(&self, rep: &mut RoleReport) {
        rep.received = self.received;
        rep.out_of_order = self.out_of_order;
        rep.latency_us = Some(self.total.percentiles());
        rep.first_hop_us = Some(self.first.percentiles());
        rep.second_hop_us = Some(self.second.percentiles());
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

/// Set when this role's parent is gone (its stdin closed) or wants the run to end: the
/// role's loops check it and end, so nothing spins on after a killed or interrupted bench.
pub(crate) fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Set the stop flag once stdin closes (the parent is gone or ends the run).
pub(crate) fn watch_parent() {
    std::thread::spawn(|| {
        let mut b = [0u8; 64];
        let mut stdin = std::io::stdin();
        while matches!(stdin.read(&mut b), Ok(n) if n > 0) {}
        STOP.store(true, Ordering::Relaxed);
    });
}
