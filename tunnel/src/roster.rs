//! The roster: which roles each host of a run runs. Every 100 ms each link puts on zenoh the
//! claims its host's roles hold (link/src/membership.rs: pid, configuration, and whether the
//! role's ports are open), and whether its bridges for the crossing services are up. A link
//! holds here, in the run's directory, the claim of every role the other host runs once that
//! role is ready and both hosts' bridges are up: this host's roles then see all three roles
//! claimed, compare configurations with them as with a local peer, and start only when a
//! first sample can reach its reader (docs/hosts.md, "Membership across hosts").

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serde_json::Value;
use zenoh::Wait;

use kairos_link::error::LinkError;
use kairos_link::membership::{Claim, ROLES};
use kairos_link::RunScope;

/// What one link says of its host.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Entry {
    /// The host's name.
    host: String,
    /// The link's pid there.
    pid: u32,
    /// Its bridges for every crossing service are up.
    bridged: bool,
    /// The claims of the host's own roles (not the proxies it holds), by role.
    roles: BTreeMap<String, Value>,
}

/// The last entry heard from a link, when, and since when it has said its bridges are up.
struct Heard {
    at: Instant,
    entry: Entry,
    bridged_since: Option<Instant>,
}

/// How long the other link must have had its bridges up before its roles are taken in: a
/// zenoh publisher drops what it puts before it has learnt of the remote subscriber, and that
/// news travels apart from the roster (seen: the first schedule of a run lost, once in a few
/// runs, without it).
const SETTLE: Duration = Duration::from_millis(250);

/// This link's side of the roster.
pub struct Roster {
    session: zenoh::Session,
    key: String,
    scope: RunScope,
    host: String,
    peer_timeout: Duration,
    heard: Arc<Mutex<BTreeMap<String, Heard>>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    proxies: BTreeMap<&'static str, Claim>,
    local: BTreeSet<&'static str>,
    live_here: usize,
    peers: BTreeMap<String, BTreeSet<String>>,
    bridged: bool,
    /// Roles that run on this host and on another at once (each host's roles see their own;
    /// nothing refuses the second from here, so the link says so).
    pub conflicts: BTreeSet<String>,
}

impl Roster {
    /// Listen to the other links of run `scope` on `session`; this host is `host`.
    pub fn start(
        session: &zenoh::Session,
        scope: &RunScope,
        host: &str,
        peer_timeout: Duration,
    ) -> Result<Roster, LinkError> {
        let base = format!("kairos/{}/roster", scope.run_id());
        let own = session.zid().to_string();
        let heard: Arc<Mutex<BTreeMap<String, Heard>>> = Arc::default();
        let subscriber = {
            let (heard, own) = (heard.clone(), own.clone());
            session
                .declare_subscriber(format!("{base}/*"))
                .callback(move |sample| {
                    let from = sample.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
                    let bytes = sample.payload().to_bytes();
                    if from == own {
                        return;
                    }
                    if let (Ok(entry), Ok(mut h)) = (serde_json::from_slice::<Entry>(&bytes), heard.lock()) {
                        let now = Instant::now();
                        let since = h.get(&from).and_then(|p| p.bridged_since);
                        let bridged_since = entry.bridged.then(|| since.unwrap_or(now));
                        h.insert(
                            from,
                            Heard {
                                at: now,
                                entry,
                                bridged_since,
                            },
                        );
                    }
                })
                .wait()
                .map_err(|e| LinkError::Net(format!("zenoh: roster subscriber: {e}")))?
        };
        Ok(Roster {
            session: session.clone(),
            key: format!("{base}/{own}"),
            scope: scope.clone(),
            host: host.into(),
            peer_timeout,
            heard,
            _subscriber: subscriber,
            proxies: BTreeMap::new(),
            local: BTreeSet::new(),
            live_here: 0,
            peers: BTreeMap::new(),
            bridged: false,
            conflicts: BTreeSet::new(),
        })
    }

    /// Say what this host runs (`bridged`: this link's bridges are up), then hold the claims
    /// of the roles the other host runs and drop those it no longer does.
    pub fn tick(&mut self, bridged: bool) {
        self.bridged = bridged;
        let mut roles = BTreeMap::new();
        for role in ROLES {
            if self.proxies.contains_key(role) {
                continue;
            }
            if let Some(claim) = self.scope.held_claim(role) {
                roles.insert(role.to_string(), claim);
                self.local.insert(role);
            }
        }
        self.live_here = roles.len();
        let entry = Entry {
            host: self.host.clone(),
            pid: std::process::id(),
            bridged,
            roles,
        };
        if let Ok(bytes) = serde_json::to_vec(&entry) {
            let _ = self.session.put(&self.key, bytes).wait();
        }
        self.follow_remote();
    }

    /// The ready roles the other hosts run (heard within the peer timeout, bridges up on both
    /// sides), and the claims held for them here to match.
    fn follow_remote(&mut self) {
        let mut remote: BTreeMap<&'static str, (String, u32, Value)> = BTreeMap::new();
        if let Ok(mut heard) = self.heard.lock() {
            heard.retain(|_, h| h.at.elapsed() < self.peer_timeout);
            for h in heard.values() {
                let e = &h.entry;
                let roles = self.peers.entry(e.host.clone()).or_default();
                roles.extend(e.roles.keys().cloned());
                let settled = h.bridged_since.is_some_and(|t| t.elapsed() >= SETTLE);
                if !(settled && self.bridged) {
                    continue;
                }
                for role in ROLES {
                    if let Some(c) = e.roles.get(role).filter(|c| c["ready"] == Value::Bool(true)) {
                        remote.insert(role, (e.host.clone(), e.pid, c.clone()));
                    }
                }
            }
        }
        self.proxies.retain(|role, _| remote.contains_key(role));
        for (role, (host, pid, claim)) in remote {
            if self.proxies.contains_key(role) {
                continue;
            }
            if self.scope.held_claim(role).is_some() {
                if self
                    .conflicts
                    .insert(format!("the {role} runs on this host and on {host} (link pid {pid})"))
                {
                    eprintln!(
                        "kairos link: the {role} of run '{}' runs on this host and on {host}: one per run",
                        self.scope.run_id()
                    );
                }
                continue;
            }
            if let Ok(c) = self.scope.claim_proxy(role, &claim, &host, pid) {
                self.proxies.insert(role, c);
            }
        }
    }

    /// Whether a role of this host was seen.
    pub fn local_seen(&self) -> bool {
        !self.local.is_empty()
    }

    /// This host's roles alive at the last tick.
    pub fn local_live(&self) -> usize {
        self.live_here
    }

    /// This host's roles seen.
    pub fn local_roles(&self) -> Vec<String> {
        self.local.iter().map(|r| r.to_string()).collect()
    }

    /// The other hosts heard, with the roles each ran.
    pub fn peers(&self) -> BTreeMap<String, Vec<String>> {
        self.peers
            .iter()
            .map(|(h, r)| (h.clone(), r.iter().cloned().collect()))
            .collect()
    }
}
