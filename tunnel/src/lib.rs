//! A run across hosts: `kairos link`, one process per host, carries the run's three crossing
//! services (sample, command, schedule, each with its event service) between this host's
//! iceoryx2 system and the other host's, over iceoryx2's own link — its tunnel backend on
//! the zenoh carrier — so the roles run exactly as they do on one host (docs/hosts.md).
//!
//! What kairos adds around the tunnel:
//! - zenoh with the endpoints the user names and nothing else: no multicast or gossip
//!   scouting ([`zenoh_config`]);
//! - the crossing services created up front with the roles' own settings (`Anchor`), so the
//!   tunnel exports them from the start and never mirrors one with other settings;
//! - wake-ups both ways: a thread sleeping on the three event services signals the link when
//!   a local role published (the tunnel wakes only for what arrives from the carrier), and
//!   the link notifies a service's local readers once it published what arrived ([`CROSSING`]
//!   says why the tunnel does not carry the events itself);
//! - the roster ([`roster`]): each link tells the other which roles its host runs, with their
//!   claims, and holds the claims of the other host's roles here, so membership (one process
//!   per role, the same configuration, link/src/membership.rs) holds across hosts;
//! - counts and stamps of every frame ([`count`]).

pub mod count;
pub mod ping;
pub mod roster;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::PortFactory as _;
use iceoryx2::service::service_hash::ServiceHash;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_backend::WakeHandle;
use iceoryx2_link_tunnel::Tunnel;
use zenoh::Wait;

use kairos_link::channel::{open_pubsub, Qos};
use kairos_link::error::LinkError;
pub use kairos_link::hosts::{Endpoints, Flow, LinkOptions, LinkReport, Stamps, CROSSING, TRACE};
use kairos_link::payload::{Command, Sample, Schedule};
use kairos_link::{names, os, RunScope};

/// A zenoh configuration that reaches exactly these endpoints: peer mode, no multicast
/// or gossip scouting, no batching (a control loop's messages go one at a time).
pub fn zenoh_config(ep: &Endpoints) -> Result<zenoh::Config, LinkError> {
    let mut c = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", json(&ep.listen)),
        ("connect/endpoints", json(&ep.connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("transport/link/tx/queue/batching/enabled", "false".into()),
        ("transport/unicast/lowlatency", "true".into()),
        ("transport/unicast/qos/enabled", "false".into()),
    ] {
        c.insert_json5(key, &value)
            .map_err(|e| LinkError::Net(format!("zenoh configuration {key}: {e}")))?;
    }
    Ok(c)
}

/// The crossing services, created (or opened) with the settings the roles open them with
/// (link/src/channel.rs), held for the link's life so the tunnel exports them at once; and a
/// notifier on each one's event service, to wake this host's reader of what came.
struct Anchor {
    _services: Vec<Box<dyn std::any::Any>>,
    hashes: Vec<ServiceHash>,
    notifiers: Vec<(&'static str, Notifier<kairos_link::Ipc>, u64)>,
}

impl Anchor {
    fn open(node: &kairos_link::IpcNode) -> Result<Anchor, LinkError> {
        let mut services: Vec<Box<dyn std::any::Any>> = Vec::new();
        let mut hashes = Vec::new();
        let mut notifiers = Vec::new();
        macro_rules! hold {
            ($t:ty, $name:expr) => {{
                let (ps, ev) = open_pubsub::<kairos_link::Ipc, $t>(node, $name, Qos::QUEUE)?;
                hashes.push(*ps.service_hash());
                let n = ev
                    .notifier_builder()
                    .create()
                    .map_err(|e| LinkError::ipc(format!("notifier {}", $name), e))?;
                notifiers.push(($name, n, 0));
                services.push(Box::new(ps));
                services.push(Box::new(ev));
            }};
        }
        hold!(Sample, names::SAMPLE);
        hold!(Command, names::COMMAND);
        hold!(Schedule, names::SCHEDULE);
        Ok(Anchor {
            _services: services,
            hashes,
            notifiers,
        })
    }

    /// Wake this host's readers of every service the tunnel published something on since
    /// the last call (the data is in their queues by now).
    fn wake_readers(&mut self, tally: &count::Tally) {
        for (name, n, seen) in &mut self.notifiers {
            let rx = tally.rx_frames(name);
            if rx > *seen {
                *seen = rx;
                let _ = n.notify();
            }
        }
    }
}

/// Signal `wake` whenever a local role notifies one of the crossing event services (the
/// tunnel's own wake covers only what arrives from the other host). Runs until `stop`.
fn local_wakes(scope: RunScope, wake: Arc<Mutex<Option<WakeHandle>>>, stop: Arc<AtomicBool>) {
    let run = || -> Result<(), LinkError> {
        let node = scope.node("link-wake")?;
        let mut listeners = Vec::new();
        for name in [names::SAMPLE, names::COMMAND, names::SCHEDULE] {
            listeners.push(kairos_link::channel::open_listener(&node, name)?);
        }
        let ws = kairos_link::channel::waitset()?;
        let _guards = listeners
            .iter()
            .map(|l| kairos_link::channel::attach(&ws, l))
            .collect::<Result<Vec<_>, _>>()?;
        while !stop.load(Ordering::Relaxed) {
            if !kairos_link::channel::wait_once(&ws, Duration::from_millis(50))? {
                break;
            }
            let mut any = false;
            for l in &listeners {
                let _ = l.try_wait(|_| any = true);
            }
            if any {
                if let Some(w) = wake.lock().ok().and_then(|w| w.clone()) {
                    w.signal();
                }
            }
        }
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("kairos link: local wake-ups stopped: {e}");
    }
}

/// Carry run `scope` to the other host until the run ends here (with `leave_with_run`) or a
/// termination signal. Errors opening zenoh or the link are returned; what goes wrong later
/// is counted in the report.
pub fn run(scope: &RunScope, opts: &LinkOptions) -> Result<LinkReport, LinkError> {
    let t0 = Instant::now();
    let cpu0 = os::cpu_time_s();
    let session = zenoh::open(zenoh_config(&opts.endpoints)?)
        .wait()
        .map_err(|e| LinkError::Net(format!("zenoh: cannot open the session: {}", one_line(&e.to_string()))))?;
    let tally = Arc::new(count::Tally::default());
    let carrier = ZenohCarrier::open(session.clone()).map_err(|e| LinkError::Net(format!("zenoh carrier: {e}")))?;
    let carrier = count::Counted::new(carrier, tally.clone());
    let wake = carrier.wake();
    let node = scope.node("link")?;
    // (The scope's nodes set iceoryx2's log level to errors only; the tunnel's warnings — a
    // dropped arrival, a refused service — are worth the link's stderr.)
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    let anchor_node = scope.node("link-anchor")?;
    let mut anchor = Anchor::open(&anchor_node)?;
    let tunnel = Tunnel::new(carrier, scope.config());
    let mut link = Link::new(node, tunnel).with_filter(|name| CROSSING.contains(&name.as_str()));
    let listener = link.listener().map_err(|e| LinkError::Net(format!("link wake: {e}")))?;
    let stop = Arc::new(AtomicBool::new(false));
    let waker = {
        let (scope, wake, stop) = (scope.clone(), wake.clone(), stop.clone());
        std::thread::spawn(move || local_wakes(scope, wake, stop))
    };
    let mut roster = roster::Roster::start(&session, scope, &opts.host, opts.peer_timeout)?;
    let mut report = LinkReport {
        role: "link".into(),
        host: opts.host.clone(),
        run_id: scope.run_id().into(),
        status: "ok".into(),
        ..LinkReport::default()
    };
    let mut last_discover: Option<Instant> = None;
    let mut last_roster: Option<Instant> = None;
    let mut ended_at: Option<Instant> = None;
    loop {
        if os::termination_requested() {
            report.status = "interrupted".into();
            break;
        }
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(20));
        if last_discover.is_none_or(|t| t.elapsed() >= Duration::from_millis(50)) {
            if let Err(e) = link.discover() {
                note(&mut report.errors, format!("discovery: {e}"));
            }
            last_discover = Some(Instant::now());
        }
        if let Err(e) = link.propagate() {
            note(&mut report.errors, format!("propagation: {e}"));
        }
        anchor.wake_readers(&tally);
        if last_roster.is_none_or(|t| t.elapsed() >= Duration::from_millis(100)) {
            let bridged = anchor.hashes.iter().all(|h| link.bridges().contains(h));
            roster.tick(bridged);
            last_roster = Some(Instant::now());
            // The run ended on this host: every role that was here left. Carry what is still
            // in flight for a moment, then leave.
            if opts.leave_with_run && roster.local_seen() && roster.local_live() == 0 {
                let t = *ended_at.get_or_insert_with(Instant::now);
                if t.elapsed() > Duration::from_millis(300) {
                    break;
                }
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    let _ = waker.join();
    report.local_roles = roster.local_roles();
    report.peers = roster.peers();
    report.errors.extend(roster.conflicts.iter().cloned());
    drop(roster);
    drop(link);
    drop(anchor);
    let _ = session.close().wait();
    report.services = tally.flows();
    report.stamps = tally.stamps();
    report.wall_s = t0.elapsed().as_secs_f64();
    report.cpu_s = os::cpu_time_s() - cpu0;
    Ok(report)
}

/// A message on one line (zenoh's errors span several).
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Keep one line per distinct error (a link down repeats the same one every cycle).
fn note(errors: &mut Vec<String>, e: String) {
    if !errors.contains(&e) && errors.len() < 20 {
        errors.push(e);
    }
}
