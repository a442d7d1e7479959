//! A run across hosts: `kairos link`, one process per host, carries the run's three crossing
//! services (sample, command, schedule, each with its event service) between this host's
//! iceoryx2 system and the other host's, over iceoryx2's own link — its tunnel backend on
//! the zenoh carrier — so the roles run exactly as they do on one host (docs/hosts.md).
//!
//! What kairos adds around the tunnel:
//! - zenoh with the endpoints the user names and nothing else: no multicast or gossip
//!   scouting ([`Endpoints::zenoh_config`]);
//! - the crossing services created up front with the roles' own settings ([`Anchor`]), so the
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

use std::collections::BTreeMap;
use std::net::SocketAddr;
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
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::channel::{open_pubsub, Qos};
use crate::error::LinkError;
use crate::payload::{Command, Sample, Schedule};
use crate::{names, os, RunScope};
pub use count::{Flow, Stamps};

/// The services that cross between hosts (sensor and actuator share one host, so the plant
/// state and the virtual clock's ticks never leave it). Their event services do not cross:
/// the tunnel would carry a sample and its wake-up on two zenoh keys, which zenoh does not
/// order against each other, and a reader woken before its data came would sleep through it
/// (seen: a run stalled once in a few hundred samples). The link raises the wake-up itself,
/// on this host, once it has published what came (docs/hosts.md, "Wake-ups").
pub const CROSSING: [&str; 3] = [names::SAMPLE, names::COMMAND, names::SCHEDULE];

/// Where this link listens and whom it connects to: zenoh endpoints `tcp/ADDR:PORT`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Endpoints {
    /// `--listen`: addresses this host accepts the other on.
    pub listen: Vec<String>,
    /// `--connect`: the other host's listening address.
    pub connect: Vec<String>,
}

impl Endpoints {
    /// Each endpoint is `tcp/ADDR:PORT` with a literal address (no name to resolve, nothing
    /// scouted), and there is at least one. The error names the flag.
    pub fn validate(&self) -> Result<(), String> {
        if self.listen.is_empty() && self.connect.is_empty() {
            return Err("--listen / --connect: a link needs at least one endpoint (tcp/ADDR:PORT)".into());
        }
        for (flag, list) in [("--listen", &self.listen), ("--connect", &self.connect)] {
            for e in list {
                let addr = e.strip_prefix("tcp/").ok_or_else(|| {
                    format!("{flag}: '{e}' must be tcp/ADDR:PORT (the only transport kairos carries a run on)")
                })?;
                let a: SocketAddr = addr
                    .parse()
                    .map_err(|_| format!("{flag}: '{e}' must be tcp/ADDR:PORT with a literal IP address and a port"))?;
                if flag == "--connect" && (a.port() == 0 || a.ip().is_unspecified()) {
                    return Err(format!("{flag}: '{e}' must name a host and a port (not 0)"));
                }
            }
        }
        Ok(())
    }

    /// A zenoh configuration that reaches exactly these endpoints: peer mode, no multicast
    /// or gossip scouting, no batching (a control loop's messages go one at a time).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, LinkError> {
        let mut c = zenoh::Config::default();
        let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        for (key, value) in [
            ("mode", "\"peer\"".to_string()),
            ("listen/endpoints", json(&self.listen)),
            ("connect/endpoints", json(&self.connect)),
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
}

/// How a link runs.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    /// Where it listens and connects.
    pub endpoints: Endpoints,
    /// This host's name in reports (`--host`).
    pub host: String,
    /// Leave when no role of the run is left on this host, once one has been (the run ended).
    pub leave_with_run: bool,
    /// How long the other host's roster may be silent before its roles are taken as gone.
    pub peer_timeout: Duration,
}

/// What a link reports when it leaves (one JSON line on stdout).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LinkReport {
    /// "link".
    pub role: String,
    /// This host's name.
    pub host: String,
    /// The run.
    pub run_id: String,
    /// The other hosts seen (their names), and the roles each ran.
    pub peers: BTreeMap<String, Vec<String>>,
    /// The roles of this host seen.
    pub local_roles: Vec<String>,
    /// Frames and bytes per service, each way.
    pub services: BTreeMap<String, Flow>,
    /// When samples and commands crossed this host's edge, by seq.
    pub stamps: Stamps,
    /// Wall time, s.
    pub wall_s: f64,
    /// CPU time of the link process, s.
    pub cpu_s: f64,
    /// Discovery or propagation errors (counted: the link goes on), and why it stopped.
    pub errors: Vec<String>,
    /// "ok" | "interrupted" | "failed".
    pub status: String,
}

/// The crossing services, created (or opened) with the settings the roles open them with
/// (link/src/channel.rs), held for the link's life so the tunnel exports them at once; and a
/// notifier on each one's event service, to wake this host's reader of what came.
struct Anchor {
    _services: Vec<Box<dyn std::any::Any>>,
    hashes: Vec<ServiceHash>,
    notifiers: Vec<(&'static str, Notifier<crate::Ipc>, u64)>,
}

impl Anchor {
    fn open(node: &crate::IpcNode) -> Result<Anchor, LinkError> {
        let mut services: Vec<Box<dyn std::any::Any>> = Vec::new();
        let mut hashes = Vec::new();
        let mut notifiers = Vec::new();
        macro_rules! hold {
            ($t:ty, $name:expr) => {{
                let (ps, ev) = open_pubsub::<crate::Ipc, $t>(node, $name, Qos::QUEUE)?;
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
            listeners.push(crate::channel::open_listener(&node, name)?);
        }
        let ws = crate::channel::waitset()?;
        let _guards = listeners
            .iter()
            .map(|l| crate::channel::attach(&ws, l))
            .collect::<Result<Vec<_>, _>>()?;
        while !stop.load(Ordering::Relaxed) {
            if !crate::channel::wait_once(&ws, Duration::from_millis(50))? {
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
    let session = zenoh::open(opts.endpoints.zenoh_config()?)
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
