//! One controller process serving many loops (`kairos fleet`): each loop is a run of its own
//! (its scope, its sensor and actuator processes, its [`Controller`] state machine and
//! [`Driver`]), and one [`Waiter`] sleeps on every loop's samples at once. A wake-up looks at
//! the loops whose sample event fired, and at every loop's deadline; the rest cost nothing.
//! See docs/fleet.md.

use std::time::{Duration, Instant};

use kairos_core::Setup;
use kairos_link::clock::cpu_time_s;
use kairos_link::{Event, Ipc, LinkError, LoopOptions, RunScope, Waiter};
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
    /// Wall time of the serving loop (its loops' joining included) to the last answer, s.
    pub serve_wall_s: f64,
    /// Wake-ups of the waiter.
    pub wakeups: u64,
    /// Wall time until every loop's sensor and actuator process was up, s.
    pub gather_s: f64,
    /// Wall time then to open every loop's node and ports, s.
    pub open_s: f64,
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
    // No port opens before every loop's sensor and actuator process is up (has claimed its
    // role): a sensor starts its loop as soon as it sees the controller, and the first loops
    // would otherwise run while the last processes still start (hundreds, on two cores).
    if let Err(e) = gather(loops, opts.startup_timeout) {
        return Ok(FleetControllerReport::failed(loops.len(), e, t0));
    }
    let gather_s = t0.elapsed().as_secs_f64();
    let nodes = loops
        .iter()
        .map(|l| l.scope.node("controller"))
        .collect::<Result<Vec<_>, _>>()?;
    // Without their schedule senders: each is opened by the serving loop, so a sensor (which
    // starts when it sees it) starts only when its loop will be answered at once.
    let ports = nodes
        .iter()
        .map(Ports::open_but_schedule)
        .collect::<Result<Vec<Ports<Ipc>>, _>>()?;
    let waiter = Waiter::new()?;
    let attached = ports
        .iter()
        .map(|p| waiter.attach(p.samples()))
        .collect::<Result<Vec<_>, _>>()?;
    let open_s = t0.elapsed().as_secs_f64() - gather_s;
    let mut ctls: Vec<Controller> = loops.iter().map(|l| Controller::new(l.setup, None)).collect();
    let mut drivers: Vec<Driver<Ipc>> = ports
        .iter()
        .zip(loops)
        .map(|(p, l)| Driver::new(p, &waiter, l.setup, opts))
        .collect();
    let mut errors: Vec<Option<LinkError>> = (0..loops.len()).map(|_| None).collect();
    let fleet = Fleet {
        loops,
        nodes: &nodes,
        ports: &ports,
        waiter: &waiter,
        attached: &attached,
        startup: opts.startup_timeout,
    };
    let served = serve(&fleet, &mut ctls, &mut drivers, &mut errors);
    // A mismatch with a loop's peers is the caller's error, as for one controller.
    if let Some(e) = errors
        .iter()
        .flatten()
        .find(|e| matches!(e, LinkError::Mismatch { .. }))
    {
        return Err(e.clone());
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
        gather_s,
        open_s,
        cpu_s: served.cpu0.map(|c| cpu_time_s() - c),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: fleet_error,
    })
}

impl FleetControllerReport {
    /// A fleet that never started: `error` for each of its `n` loops.
    fn failed(n: usize, error: LinkError, t0: Instant) -> FleetControllerReport {
        FleetControllerReport {
            role: "fleet-controller".into(),
            loops: Vec::new(),
            busy: None,
            serve_wall_s: 0.0,
            wakeups: 0,
            gather_s: t0.elapsed().as_secs_f64(),
            open_s: 0.0,
            cpu_s: None,
            cpu_total_s: cpu_time_s(),
            wall_s: t0.elapsed().as_secs_f64(),
            error: Some(format!("{error} ({n} loops)")),
        }
    }
}

/// Wait until every loop's sensor and actuator process holds its claim (each loop looked at
/// until it has both, every 10 ms).
fn gather(loops: &[FleetLoop], timeout: Duration) -> Result<(), LinkError> {
    let mut up = vec![false; loops.len()];
    let t0 = Instant::now();
    loop {
        for (u, l) in up.iter_mut().zip(loops).filter(|(u, _)| !**u) {
            let live = l.scope.live_roles();
            *u = live.contains(&"sensor") && live.contains(&"actuator");
        }
        let missing = up.iter().filter(|u| !**u).count();
        if missing == 0 {
            return Ok(());
        }
        if kairos_link::os::termination_requested() {
            return Err(LinkError::Terminated);
        }
        if t0.elapsed() > timeout {
            let what = format!("the sensor and actuator of {missing} of {} loops to start", loops.len());
            return Err(LinkError::Timeout(timeout.as_secs_f64(), what));
        }
        std::thread::sleep(Duration::from_millis(10));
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

/// What the serving loop serves.
struct Fleet<'a, 'w, 'p> {
    loops: &'a [FleetLoop<'a>],
    nodes: &'a [iceoryx2::node::Node<Ipc>],
    ports: &'p [Ports<Ipc>],
    waiter: &'w Waiter<Ipc>,
    attached: &'a [kairos_link::channel::Attached<'w, 'p, Ipc>],
    startup: Duration,
}

/// Where a loop is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Its schedule sender is not open yet.
    Opening,
    /// Its sensor and actuator are not both connected yet.
    Joining,
    /// Answering its samples.
    Serving,
    /// Answered to its end, left, or failed.
    Done,
}

/// Join and answer every loop until each is done. Each loop starts when its own peers are
/// there (its sensor starts sampling then), its configuration compared with theirs; a loop's
/// error ends that loop only, a termination request ends them all.
fn serve(f: &Fleet, ctls: &mut [Controller], drivers: &mut [Driver<Ipc>], errors: &mut [Option<LinkError>]) -> Served {
    let t0 = Instant::now();
    let n = ctls.len();
    let mut s = Served {
        cpu0: Some(cpu_time_s()),
        ..Served::default()
    };
    let mut phase = vec![Phase::Opening; n];
    // Loops to look at (their event fired, or they just answered and may have more).
    let mut look = vec![true; n];
    let mut fired: Vec<usize> = Vec::new();
    loop {
        let (mut handled, mut opened) = (false, false);
        for i in 0..n {
            if phase[i] == Phase::Done {
                continue;
            }
            let looked = std::mem::take(&mut look[i]);
            let late = (t0.elapsed() > f.startup).then_some(f.startup);
            match visit(
                f,
                i,
                &mut phase[i],
                &mut ctls[i],
                &mut drivers[i],
                looked,
                (&mut opened, late),
            ) {
                Ok(Step::Idle) => {}
                Ok(Step::Handled) => {
                    handled = true;
                    look[i] = true;
                }
                Ok(Step::Done) => phase[i] = Phase::Done,
                Err(e) => {
                    errors[i] = Some(e);
                    phase[i] = Phase::Done;
                }
            }
        }
        if phase.iter().all(|p| *p == Phase::Done) {
            break;
        }
        // After an answer, or while loops are still being opened, only a look at what fired
        // (no sleep): the loops that answered are looked at again in any case.
        let timeout = match handled || opened {
            true => Duration::ZERO,
            false => sleep_for(&phase, drivers),
        };
        let t = Instant::now();
        let r = f.waiter.wait_which(timeout, f.attached, &mut fired);
        s.asleep += t.elapsed();
        s.wakeups += 1;
        if let Err(e) = r {
            for i in (0..n).filter(|&i| phase[i] != Phase::Done) {
                errors[i] = Some(e.clone());
            }
            break;
        }
        for &i in &fired {
            match phase[i] {
                // A loop that is over may still be notified (its sensor leaving): consume it,
                // or the waiter would wake at once, again and again.
                Phase::Done => drivers[i].clear_events(),
                // A joining loop's sensor sent its first sample: join it now.
                Phase::Opening | Phase::Joining | Phase::Serving => look[i] = true,
            }
        }
    }
    s.wall = t0.elapsed();
    s
}

/// How long to sleep: to the first serving loop's deadline (at most 100 ms), and at most 2 ms
/// while loops are still joining.
fn sleep_for(phase: &[Phase], drivers: &[Driver<Ipc>]) -> Duration {
    let joining = phase.iter().any(|p| matches!(p, Phase::Joining | Phase::Opening));
    let due = (0..phase.len())
        .filter(|&i| phase[i] == Phase::Serving)
        .map(|i| drivers[i].wait_timeout())
        .min()
        .unwrap_or(Duration::from_millis(100));
    match joining {
        true => due.min(Duration::from_millis(2)),
        false => due,
    }
}

/// One look at loop `i` in its phase. `opening`: whether a loop was opened in this pass (one
/// per pass, so the loops already joined are answered between), and the start-up timeout once
/// it has passed.
fn visit(
    f: &Fleet,
    i: usize,
    phase: &mut Phase,
    ctl: &mut Controller,
    driver: &mut Driver<Ipc>,
    looked: bool,
    opening: (&mut bool, Option<Duration>),
) -> Result<Step, LinkError> {
    let (opened, late) = opening;
    match *phase {
        Phase::Done => Ok(Step::Done),
        Phase::Opening if *opened => Ok(Step::Idle),
        Phase::Opening => {
            *opened = true;
            *phase = Phase::Joining;
            f.ports[i].open_schedule(&f.nodes[i]).map(|_| Step::Idle)
        }
        Phase::Joining => match join(&f.loops[i], driver, late)? {
            true => {
                *phase = Phase::Serving;
                Ok(Step::Handled)
            }
            false => Ok(Step::Idle),
        },
        Phase::Serving => step(ctl, driver, looked),
    }
}

/// A joining loop: true once its sensor and actuator are connected and on its configuration;
/// a timeout once `late` (past the start-up timeout).
fn join(l: &FleetLoop, driver: &mut Driver<Ipc>, late: Option<Duration>) -> Result<bool, LinkError> {
    if driver.peers_connected() {
        l.scope.verify_peers("controller")?;
        driver.joined();
        return Ok(true);
    }
    match late {
        Some(t) => Err(LinkError::Timeout(
            t.as_secs_f64(),
            "its sensor and actuator to connect".into(),
        )),
        None => Ok(false),
    }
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
