//! What `kairos watch` counts of a run, from the payloads alone (link/src/payload.rs), and the
//! once-a-second snapshot it shows. The keys of [`Snapshot`] are documented in docs/watch.md.

use std::time::Instant;

use kairos_core::{MAX_M, MAX_N};
use kairos_link::payload::{Command, PlantState, Sample, Schedule};
use serde::Serialize;

/// PlantState.flags bit: the actuator applies its safe input (actuator/src/role.rs).
use kairos_link::payload::PLANT_SAFE as SAFE_FLAG;

/// Messages of one service: in the current window and since watch joined it.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Count {
    /// Whether watch subscribes to the service (it joins each once that cannot change the run,
    /// see src/cmd/watch/mod.rs).
    pub joined: bool,
    /// Messages in the last window (about one second).
    pub last_s: u64,
    /// Messages since watch joined.
    pub total: u64,
}

impl Count {
    fn add(&mut self) {
        self.last_s += 1;
        self.total += 1;
    }
}

/// The four services watch subscribes to (the virtual clock's tick is not watched).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Services {
    /// sensor → controller.
    pub sample: Count,
    /// controller → actuator.
    pub command: Count,
    /// controller → sensor.
    pub schedule: Count,
    /// actuator → sensor (latest value: watch sees at most one per look).
    pub plant: Count,
}

/// Percentiles of the window's latencies, µs, with their count.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Latency {
    /// Commands in the window.
    pub count: usize,
    /// Median, µs (null with no command).
    pub p50: Option<f64>,
    /// 99th percentile, µs (null with no command).
    pub p99: Option<f64>,
}

/// The plant as the actuator last published it.
#[derive(Debug, Clone, Serialize)]
pub struct Plant {
    /// Plant time in integration steps.
    pub step: u64,
    /// The physical state.
    pub x: Vec<f64>,
    /// ∫ xᵀQx + uᵀRu so far (the actuator's running integral).
    pub cost: f64,
    /// Whether the safe input is applied now.
    pub safe: bool,
}

/// Stays in the safe state and refused commands.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Safe {
    /// Whether the actuator applies its safe input (as of its last plant state).
    pub now: bool,
    /// Times watch saw the actuator enter its safe state.
    pub entered: u64,
    /// Commands the controller marked refused (the actuator goes safe on each).
    pub refused: u64,
}

/// One line of `kairos watch --json`.
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    /// "second" once a second, "end" once per run when it ends (or watch leaves).
    pub kind: &'static str,
    /// Why watch stopped watching this run (on "end"): "ended" or "interrupted".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<&'static str>,
    /// The run (a demo's are `<id>-st` and `<id>-pe`).
    pub run_id: String,
    /// Wall seconds since watch attached to the run.
    pub t_s: f64,
    /// Roles alive (holding their claim) at the last look.
    pub roles: Vec<&'static str>,
    /// Per service.
    pub services: Services,
    /// The sample service's counts (samples the sensor published that watch saw).
    pub samples: Count,
    /// All four services together.
    pub messages: Count,
    /// Sample published → command published (hop 1 with the controller's step: the demo's
    /// `hop1_us`), over the window's commands.
    pub latency_us: Latency,
    /// k of the first sample watch saw of this run: 0 when it was there from the start, more
    /// when it attached to a run already going (the samples before it were not seen).
    pub first_k: Option<u64>,
    /// Samples between `first_k` and `k` that watch did not see (gaps in k): its queue was full
    /// because it was stopped or starved of CPU, and the loop did not wait for it.
    pub missed_k: u64,
    /// k of the latest sample.
    pub k: Option<u64>,
    /// t_k of the latest sample, plant s.
    pub t_k_s: Option<f64>,
    /// x_k of the latest sample (what the controller saw).
    pub x: Option<Vec<f64>>,
    /// u_k of the latest command.
    pub u: Option<Vec<f64>>,
    /// t_{k+1} of the latest command: when the sensor wakes next, plant s.
    pub next_t_s: Option<f64>,
    /// The plant as last published by the actuator.
    pub plant: Option<Plant>,
    /// The cost so far: the plant's running integral (`plant.cost`).
    pub cost: Option<f64>,
    /// Safe-state events.
    pub safe: Safe,
}

/// What watch has seen of one run.
#[derive(Debug)]
pub struct Stats {
    run_id: String,
    t0: Instant,
    svc: Services,
    latency_ns: Vec<u64>,
    first_k: Option<u64>,
    missed_k: u64,
    sample: Option<Sample>,
    command: Option<Command>,
    plant: Option<PlantState>,
    safe: Safe,
}

impl Stats {
    /// Nothing seen yet of `run_id`.
    pub fn new(run_id: &str) -> Stats {
        Stats {
            run_id: run_id.into(),
            t0: Instant::now(),
            svc: Services::default(),
            latency_ns: Vec::new(),
            first_k: None,
            missed_k: 0,
            sample: None,
            command: None,
            plant: None,
            safe: Safe::default(),
        }
    }

    /// Which services watch subscribes to.
    pub fn joined(&mut self, sample: bool, command: bool, schedule: bool, plant: bool) {
        self.svc.sample.joined = sample;
        self.svc.command.joined = command;
        self.svc.schedule.joined = schedule;
        self.svc.plant.joined = plant;
    }

    /// A sample came.
    pub fn on_sample(&mut self, s: &Sample) {
        self.svc.sample.add();
        self.first_k.get_or_insert(s.seq);
        if let Some(prev) = self.sample.map(|p| p.seq) {
            self.missed_k += s.seq.saturating_sub(prev).saturating_sub(1);
        }
        self.sample = Some(*s);
    }

    /// A command came.
    pub fn on_command(&mut self, c: &Command) {
        self.svc.command.add();
        if c.refusal != 0 {
            self.safe.refused += 1;
        }
        if c.t_pub_ns >= c.t_sample_pub_ns && c.t_sample_pub_ns != 0 {
            self.latency_ns.push(c.t_pub_ns - c.t_sample_pub_ns);
        }
        self.command = Some(*c);
    }

    /// A schedule came.
    pub fn on_schedule(&mut self, _s: &Schedule) {
        self.svc.schedule.add();
    }

    /// A plant state came.
    pub fn on_plant(&mut self, p: &PlantState) {
        self.svc.plant.add();
        let safe = p.flags & SAFE_FLAG != 0;
        if safe && !self.safe.now {
            self.safe.entered += 1;
        }
        self.safe.now = safe;
        self.plant = Some(*p);
    }

    /// The snapshot of now, with the roles alive; then a new window starts.
    pub fn roll(&mut self, kind: &'static str, reason: Option<&'static str>, roles: Vec<&'static str>) -> Snapshot {
        let s = self.svc;
        let all = [s.sample, s.command, s.schedule, s.plant];
        let messages = Count {
            joined: all.iter().any(|c| c.joined),
            last_s: all.iter().map(|c| c.last_s).sum(),
            total: all.iter().map(|c| c.total).sum(),
        };
        let snap = Snapshot {
            kind,
            reason,
            run_id: self.run_id.clone(),
            t_s: self.t0.elapsed().as_secs_f64(),
            roles,
            services: s,
            samples: s.sample,
            messages,
            latency_us: percentiles(&mut self.latency_ns),
            first_k: self.first_k,
            missed_k: self.missed_k,
            k: self.sample.map(|s| s.seq),
            t_k_s: self.sample.map(|s| s.t_s),
            x: self.sample.map(|s| s.x[..(s.n as usize).min(MAX_N)].to_vec()),
            u: self.command.map(|c| c.u[..(c.m as usize).min(MAX_M)].to_vec()),
            next_t_s: self.command.map(|c| c.next_t_s),
            plant: self.plant.map(|p| Plant {
                step: p.step,
                x: p.x[..(p.n as usize).min(MAX_N)].to_vec(),
                cost: p.cost,
                safe: p.flags & SAFE_FLAG != 0,
            }),
            cost: self.plant.map(|p| p.cost),
            safe: self.safe,
        };
        for c in [
            &mut self.svc.sample,
            &mut self.svc.command,
            &mut self.svc.schedule,
            &mut self.svc.plant,
        ] {
            c.last_s = 0;
        }
        self.latency_ns.clear();
        snap
    }
}

/// p50 and p99 (nearest rank) of `ns`, in µs.
fn percentiles(ns: &mut [u64]) -> Latency {
    ns.sort_unstable();
    let rank = |p: f64| {
        let i = ((p * ns.len() as f64).ceil() as usize).clamp(1, ns.len()) - 1;
        ns[i] as f64 / 1e3
    };
    Latency {
        count: ns.len(),
        p50: (!ns.is_empty()).then(|| rank(0.50)),
        p99: (!ns.is_empty()).then(|| rank(0.99)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank_and_null_when_empty() {
        let mut v: Vec<u64> = (1..=100).map(|i| i * 1000).collect();
        let l = percentiles(&mut v);
        assert_eq!((l.count, l.p50, l.p99), (100, Some(50.0), Some(99.0)));
        let l = percentiles(&mut []);
        assert_eq!((l.count, l.p50, l.p99), (0, None, None));
    }

    #[test]
    fn every_message_is_in_exactly_one_window() {
        let mut st = Stats::new("r");
        let s = Sample::zeroed();
        st.on_sample(&s);
        st.on_sample(&s);
        let a = st.roll("second", None, vec![]);
        st.on_sample(&s);
        let b = st.roll("end", Some("ended"), vec![]);
        assert_eq!((a.samples.last_s, b.samples.last_s, b.samples.total), (2, 1, 3));
    }

    #[test]
    fn gaps_in_k_are_counted_as_missed() {
        let mut st = Stats::new("r");
        for k in [3, 4, 7, 8, 12] {
            let mut s = Sample::zeroed();
            s.seq = k;
            st.on_sample(&s);
        }
        let snap = st.roll("end", Some("ended"), vec![]);
        assert_eq!((snap.first_k, snap.missed_k, snap.samples.total), (Some(3), 5, 5));
    }

    #[test]
    fn a_hostile_dimension_does_not_panic() {
        let mut st = Stats::new("r");
        let mut s = Sample::zeroed();
        s.n = u32::MAX;
        st.on_sample(&s);
        assert_eq!(st.roll("second", None, vec![]).x.map(|x| x.len()), Some(MAX_N));
    }
}
