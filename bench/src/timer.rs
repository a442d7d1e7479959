//! The timer floor: kairos's own cyclictest, in the same `kairos bench` run as the loops it
//! judges. A thread of its own sleeps to absolute deadlines on CLOCK_MONOTONIC
//! (`clock_nanosleep(TIMER_ABSTIME)`, the sensor's own sleep: link/src/os.rs) at a fixed
//! interval and records how late each wake-up came — at normal priority (as the loop's roles
//! run, the default 50 µs timer slack included) and, where the process may, at SCHED_FIFO.
//! On a shared VM the floor moves from hour to hour (docs/tails.md); a loop's tail is judged
//! against the floor measured beside it, never against a number from another run.

use std::time::Duration;

use kairos_link::clock::now_ns;
use kairos_link::os::sleep_until_ns;
use kairos_link::stats::{DurationHistogram, Percentiles};
use serde_json::{json, Value};

/// The SCHED_FIFO priority of the real-time floor (cyclictest's customary 80).
pub const RT_PRIO: i32 = 80;

/// At which priority a floor runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Priority {
    /// SCHED_OTHER, nice 0, the timer slack inherited (the loop's roles as they run).
    Normal,
    /// SCHED_FIFO at this priority (the thread only), timer slack 1 ns.
    Fifo(i32),
}

/// One timer floor: `count` wake-ups every `interval_ms`, their lateness.
#[derive(Debug, Clone)]
pub struct TimerRun {
    /// The interval between deadlines, ms.
    pub interval_ms: f64,
    /// Wake-up − deadline, µs.
    pub latency: Percentiles,
}

impl TimerRun {
    /// `{interval_ms, latency_us}`.
    pub fn json(&self) -> Value {
        json!({"interval_ms": self.interval_ms, "latency_us": self.latency})
    }
}

/// Sleep `warmup + count` times to deadlines `interval` apart (the grid kept: a late wake-up
/// does not move the next deadline), in a new thread at `prio`, and record the lateness of
/// the last `count`. Err names what refused the priority.
pub fn measure(interval: Duration, count: u64, warmup: u64, prio: Priority) -> Result<TimerRun, String> {
    let step = interval.as_nanos().max(1) as u64;
    let t = std::thread::spawn(move || -> Result<Percentiles, String> {
        if let Priority::Fifo(p) = prio {
            kairos_link::os::fifo_this_thread(p)?;
        }
        let mut h = DurationHistogram::default();
        let mut next = now_ns() + step;
        for i in 0..warmup + count {
            sleep_until_ns(next);
            let late = now_ns().saturating_sub(next);
            if i >= warmup {
                h.record_ns(late);
            }
            next += step;
        }
        Ok(h.percentiles())
    });
    let latency = t.join().map_err(|_| "the timer thread panicked".to_string())??;
    Ok(TimerRun {
        interval_ms: interval.as_secs_f64() * 1e3,
        latency,
    })
}

/// The floors of a bench run: at the loop's interval and at the dense one (when the run has
/// one), each at normal priority and at [`RT_PRIO`].
#[derive(Debug, Clone)]
pub struct TimerFloors {
    /// Normal priority: the loop's interval first, then the dense one.
    pub normal: Vec<TimerRun>,
    /// SCHED_FIFO [`RT_PRIO`]: the same runs, or why the priority was refused.
    pub rt: Result<Vec<TimerRun>, String>,
}

impl TimerFloors {
    /// Measure at each (interval ms, count) of `specs`, `warmup` wake-ups first: every run at
    /// normal priority, then every run at SCHED_FIFO (none if the first is refused).
    pub fn measure(specs: &[(f64, u64)], warmup: u64, progress: bool) -> TimerFloors {
        let run = |prio: Priority| -> Result<Vec<TimerRun>, String> {
            specs
                .iter()
                .map(|&(ms, n)| {
                    if progress {
                        eprintln!("kairos bench: timer floor {} at {ms} ms, {n} wake-ups", name(prio));
                    }
                    measure(Duration::from_secs_f64(ms / 1e3), n, warmup, prio)
                })
                .collect()
        };
        TimerFloors {
            normal: run(Priority::Normal).unwrap_or_default(),
            rt: run(Priority::Fifo(RT_PRIO)),
        }
    }

    /// The run at `interval_ms` of `prio`'s floors, if measured.
    pub fn at(&self, prio: Priority, interval_ms: f64) -> Option<&TimerRun> {
        let runs = match prio {
            Priority::Normal => Some(&self.normal),
            Priority::Fifo(_) => self.rt.as_ref().ok(),
        };
        runs?.iter().find(|r| (r.interval_ms - interval_ms).abs() < 1e-9)
    }

    /// `floor.timer`: {`normal`, `rt`}, each the loop interval's run {`interval_ms`,
    /// `latency_us`} with the dense one as `dense`, and `prio`; `rt` is {`refused`, `prio`}
    /// where the priority was refused.
    pub fn json(&self) -> Value {
        let side = |runs: &[TimerRun], prio: Value| {
            let mut v = runs.first().map_or(json!({}), TimerRun::json);
            if let Some(d) = runs.get(1) {
                v["dense"] = d.json();
            }
            v["prio"] = prio;
            v
        };
        json!({
            "normal": side(&self.normal, Value::Null),
            "rt": match &self.rt {
                Ok(runs) => side(runs, json!(RT_PRIO)),
                Err(why) => json!({"refused": why, "prio": RT_PRIO}),
            },
        })
    }

    /// The table's rows, one per run (a refused priority says so).
    pub fn rows(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .normal
            .iter()
            .map(|r| crate::percentiles_row("timer floor (normal)", Some(r.interval_ms), &r.latency, None))
            .collect();
        match &self.rt {
            Ok(runs) => out.extend(runs.iter().map(|r| {
                crate::percentiles_row(
                    &format!("timer floor (FIFO {RT_PRIO})"),
                    Some(r.interval_ms),
                    &r.latency,
                    None,
                )
            })),
            Err(why) => out.push(format!("timer floor (FIFO {RT_PRIO}): not measured, {why}")),
        }
        out
    }
}

fn name(p: Priority) -> String {
    match p {
        Priority::Normal => "normal".into(),
        Priority::Fifo(n) => format!("SCHED_FIFO {n}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_floor_counts_every_wake_up_after_the_warmup_in_microseconds() {
        let r = measure(Duration::from_micros(500), 200, 5, Priority::Normal).unwrap();
        assert_eq!(r.latency.count, 200);
        assert!((r.interval_ms - 0.5).abs() < 1e-12);
        // Lateness in µs: never negative, ordered, below the whole run's length.
        let p = &r.latency;
        assert!(0.0 <= p.p50 && p.p50 <= p.p99 && p.p99 <= p.max, "{p:?}");
        assert!(p.max < 205.0 * 500.0, "{p:?}");
        assert!(p.p999.is_none(), "p99.9 is not quoted below 10^5 wake-ups");
    }

    #[test]
    fn a_refused_priority_is_reported_by_name_and_the_json_keeps_both_sides() {
        let f = TimerFloors {
            normal: vec![
                measure(Duration::from_millis(1), 20, 0, Priority::Normal).unwrap(),
                measure(Duration::from_micros(200), 30, 0, Priority::Normal).unwrap(),
            ],
            rt: Err("SCHED_FIFO 80: Operation not permitted".into()),
        };
        let v = f.json();
        assert_eq!(v["normal"]["interval_ms"], 1.0);
        assert_eq!(v["normal"]["latency_us"]["count"], 20);
        assert_eq!(v["normal"]["dense"]["latency_us"]["count"], 30);
        assert_eq!(v["rt"]["prio"], RT_PRIO);
        assert!(v["rt"]["refused"].as_str().unwrap().contains("SCHED_FIFO 80"));
        assert_eq!(f.rows().len(), 3);
        assert!(f.at(Priority::Normal, 0.2).is_some());
        assert!(f.at(Priority::Fifo(RT_PRIO), 1.0).is_none());
    }
}
