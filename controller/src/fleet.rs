//! One controller process serving many loops (`kairos fleet`): each loop is a run of its own
//! (its scope, its sensor and actuator processes, its [`Controller`] state machine and
//! [`Driver`]), and one [`Waiter`] sleeps on every loop's samples at once. A wake-up looks at
//! the loops whose sample event fired, and at every loop's deadline; the rest cost nothing.
//! See docs/fleet.md.

use std::time::{Duration, Instant};

use kairos_core::Setup;
use kairos_link::clock::cpu_time_s;
use kairos_link::{wait_until, Event, Ipc, LinkError, LoopOptions, RunScope, Waiter};
use serde::{Deserialize, Serialize};

use crate::driver::{Driver, Ports};
use crate::{report, Controller, ControllerReport};

/// One loop the fleet controller serves.
pub struct FleetLoop<'s> {
    /// The loop's run.
    pub scope: &'s RunScope,
    /// Its setup (the loops of a fleet may share one: they differ in the world's x0 only).
    pub setup: &'s Setup,
}

/// What a fleet controller measured: each loop's report, and how busy the process was.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FleetControllerReport {
    /// Always "fleet-controller".
    pub role: String,
    /// One report per loop, in the order given.
    pub loops: Vec<ControllerReport>,
    /// Share of the serving loop's wall time spent handling (not sleeping in the waiter).
    pub busy: Option<f64>,
    /// Wall time from the first loop joined to the last loop answered, s.
    pub serve_wall_s: f64,
    /// Wake-ups of the waiter.
    pub wakeups: u64,
    /// user + sys CPU of the serving loop, s (None if it never started).
    pub cpu_s: Option<f64>,
    /// user + sys CPU of the whole process, s.
    pub cpu_total_s: f64,
    /// Wall time of the process, s.
    pub wall_s: f64,
    /// Why the fleet ended early (every loop), if it did.
    pub error: Option<String>,
}

/// Whether a loop goes on.
enum Step {
    Idle,
    Handled,
    Done,
}

/// Serve every loop of `loops` until each has been answered to its end (or left, or failed).
/// A configuration mismatch with any loop's peers is the caller's error; anything else that
/// ends a loop is in its report.
pub fn run_fleet(loops: &[FleetLoop], opts: LoopOptions) -> Result<FleetControllerReport, LinkError> {
    let t0 = Instant::now();
    let nodes = loops
        .iter()
        .map(|l| l.scope.node("controller"))
        .collect::<Result<Vec<_>, _>>()?;
    let ports = nodes.iter().map(Ports::open).collect::<Result<Vec<Ports<Ipc>>, _>>()?;
    let waiter = Waiter::new()?;
    let attached = ports
        .iter()
        .map(|p| waiter.attach(p.samples()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut ctls: Vec<Controller> = loops.iter().map(|l| Controller::new(l.setup, None)).collect();
    let mut drivers: Vec<Driver<Ipc>> = ports
        .iter()
        .zip(loops)
        .map(|(p, l)| Driver::new(p, &waiter, l.setup, opts))
        .collect();
    let joined = join_all(loops, &drivers, opts.startup_timeout)?;
    let mut errors: Vec<Option<LinkError>> = (0..loops.len()).map(|_| None).collect();
    let mut served = Served::default();
    match joined {
        Ok(()) => served = serve(&mut ctls, &mut drivers, &waiter, &attached, &mut errors),
        Err(e) => errors.iter_mut().for_each(|x| *x = Some(e.clone())),
    }
    let fleet_error = errors
        .iter()
        .flatten()
        .find(|e| matches!(e, LinkError::Terminated))
        .map(|e| e.to_string());
    let reports = ctls
        .iter()
        .zip(&drivers)
        .zip(loops)
        .zip(errors)
        .map(|(((c, d), l), e)| report(c, d, l.setup.sim.dt_s, t0, e))
        .collect();
    Ok(FleetControllerReport {
        role: "fleet-controller".into(),
        loops: reports,
        busy: served.busy(),
        serve_wall_s: served.wall.as_secs_f64(),
        wakeups: served.wakeups,
        cpu_s: served.cpu0.map(|c| cpu_time_s() - c),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: fleet_error,
    })
}

/// Wait until every loop's sensor and actuator are there, comparing configurations at every
/// poll (a mismatch: `Err`; a timeout or a signal: `Ok(Err(..))`).
fn join_all(
    loops: &[FleetLoop],
    drivers: &[Driver<Ipc>],
    timeout: Duration,
) -> Result<Result<(), LinkError>, LinkError> {
    let verify = || loops.iter().try_for_each(|l| l.scope.verify_peers("controller"));
    let joined = wait_until("every loop's sensor and actuator to connect", timeout, || {
        verify()?;
        Ok(drivers.iter().all(|d| d.peers_connected()))
    })
    .and_then(|_| verify());
    match joined {
        Err(e @ LinkError::Mismatch { .. }) => Err(e),
        other => Ok(other),
    }
}

/// The serving loop's time.
#[derive(Default)]
struct Served {
    wall: Duration,
    asleep: Duration,
    wakeups: u64,
    cpu0: Option<f64>,
}

impl Served {
    fn busy(&self) -> Option<f64> {
        (self.wall > Duration::ZERO).then(|| 1.0 - self.asleep.as_secs_f64() / self.wall.as_secs_f64())
    }
}

/// Answer every loop until each is done; a loop's error ends that loop only, a termination
/// request ends them all.
fn serve(
    ctls: &mut [Controller],
    drivers: &mut [Driver<Ipc>],
    waiter: &Waiter<Ipc>,
    attached: &[kairos_link::channel::Attached<Ipc>],
    errors: &mut [Option<LinkError>],
) -> Served {
    let t0 = Instant::now();
    let mut s = Served {
        cpu0: Some(cpu_time_s()),
        ..Served::default()
    };
    let mut done = vec![false; ctls.len()];
    let mut left = ctls.len();
    // Every loop is looked at once; after that, those whose event fired or that just
    // answered, and every loop's deadline and sensor at each wake-up.
    let mut fired: Vec<usize> = (0..ctls.len()).collect();
    let mut look = vec![true; ctls.len()];
    while left > 0 {
        let mut handled = false;
        for i in 0..ctls.len() {
            if done[i] {
                continue;
            }
            let looked = std::mem::take(&mut look[i]);
            match step(&mut ctls[i], &mut drivers[i], looked) {
                Ok(Step::Idle) => {}
                Ok(Step::Handled) => {
                    // Its queue may hold more: look at it again before sleeping.
                    handled = true;
                    look[i] = true;
                }
                Ok(Step::Done) => {
                    done[i] = true;
                    left -= 1;
                }
                Err(e) => {
                    errors[i] = Some(e);
                    done[i] = true;
                    left -= 1;
                }
            }
        }
        if handled || left == 0 {
            continue;
        }
        let timeout = (0..ctls.len())
            .filter(|&i| !done[i])
            .map(|i| drivers[i].wait_timeout())
            .min()
            .unwrap_or(Duration::from_millis(100));
        let t = Instant::now();
        let r = waiter.wait_which(timeout, attached, &mut fired);
        s.asleep += t.elapsed();
        s.wakeups += 1;
        if let Err(e) = r {
            for i in (0..ctls.len()).filter(|&i| !done[i]) {
                errors[i] = Some(e.clone());
            }
            break;
        }
        fired.iter().for_each(|&i| look[i] = true);
    }
    s.wall = t0.elapsed();
    s
}

/// One look at one loop: its sample (when its event fired), its deadline, its sensor.
fn step(ctl: &mut Controller, driver: &mut Driver<Ipc>, look: bool) -> Result<Step, LinkError> {
    let event = match look {
        true => driver.poll(ctl)?,
        false => driver.sensor_gone(ctl).then_some(Event::PeerGone),
    };
    match event.map_or_else(|| driver.overdue(), |e| Ok(Some(e)))? {
        Some(Event::Sample(smp)) => {
            let a = driver.answer(ctl, &smp)?;
            Ok(if ctl.done_after(&a) { Step::Done } else { Step::Handled })
        }
        Some(Event::Deadline) => {
            ctl.on_deadline(driver.late_t_s(), driver.margin_s());
            Ok(Step::Handled)
        }
        Some(_) => Ok(Step::Done),
        None => Ok(Step::Idle),
    }
}
