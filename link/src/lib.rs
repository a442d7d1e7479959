//! kairos-link: the wire between the sensor, controller and actuator processes.
//!
//! - [`payload`]: the `#[repr(C)]` + `ZeroCopySend` messages (`sample`, `command`,
//!   `schedule`, the plant state, the virtual clock's `tick`), defined once.
//! - [`RunScope`]: a run-specific iceoryx2 prefix and root path, so runs never collide, and
//!   removal of everything the run left in /dev/shm and the root path.
//! - [`Outbox`] / [`Inbox`]: a publish-subscribe service paired with an event service, so
//!   consumers sleep in a WaitSet and drain every pending sample when woken.
//! - [`clock`]: CLOCK_MONOTONIC timestamps, absolute-deadline sleep, CPU time.
//! - [`stats`]: bounded hdrhistograms reported with their counts.

pub mod clock;
pub mod payload;
pub mod prewake;
pub mod stats;

use std::cell::Cell;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    CallbackProgression, Config, FileName, Node, NodeBuilder, NodeName, NodeState, PortFactory, SemanticString,
    ServiceName, SignalHandlingMode, WaitSetBuilder, WaitSetGuard, ZeroCopySend,
};
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::ipc;
use thiserror::Error;

/// The iceoryx2 service type kairos uses: inter-process, shared memory.
pub type Ipc = ipc::Service;

/// Service names (under the run's prefix; the prefix separates runs, not the name).
pub mod names {
    /// sensor → controller.
    pub const SAMPLE: &str = "kairos/sample";
    /// controller → actuator.
    pub const COMMAND: &str = "kairos/command";
    /// controller → sensor.
    pub const SCHEDULE: &str = "kairos/schedule";
    /// actuator → sensor, latest value.
    pub const PLANT: &str = "kairos/plant";
    /// sensor → actuator, virtual clock only.
    pub const TICK: &str = "kairos/tick";
}

/// What can go wrong on the wire.
#[derive(Debug, Error)]
pub enum LinkError {
    /// The run id cannot form an iceoryx2 prefix or path.
    #[error("--run-id: '{0}' must be 1–24 characters of [A-Za-z0-9_-]")]
    BadRunId(String),
    /// The root path is unusable.
    #[error("--root: {0}")]
    BadRoot(String),
    /// A service exists with another payload type: a peer from a different kairos version.
    #[error(
        "service {service}: incompatible payload type on the wire (a peer built from a different kairos version?)"
    )]
    Incompatible {
        /// The service name.
        service: String,
    },
    /// Any other iceoryx2 failure.
    #[error("{what}: {reason}")]
    Ipc {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Peers did not show up in time.
    #[error("timed out after {0:.1} s waiting for {1}")]
    Timeout(f64, String),
}

fn ipc_err(what: impl Into<String>, e: impl Debug) -> LinkError {
    LinkError::Ipc {
        what: what.into(),
        reason: format!("{e:?}"),
    }
}

/// Longest run id (the prefix and root path must fit Unix socket paths).
pub const MAX_RUN_ID: usize = 24;

/// A run's iceoryx2 scope: its own file prefix and root path.
#[derive(Debug, Clone)]
pub struct RunScope {
    run_id: String,
    prefix: String,
    root: PathBuf,
    config: Config,
}

impl RunScope {
    /// Files of the run are named `kairos_<run_id>_…` in /dev/shm and live under `root`.
    pub fn new(run_id: &str, root: &Path) -> Result<RunScope, LinkError> {
        if run_id.is_empty()
            || run_id.len() > MAX_RUN_ID
            || !run_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(LinkError::BadRunId(run_id.into()));
        }
        let prefix = format!("kairos_{run_id}_");
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| ipc_err("prefix", e))?;
        let mut root_s = root
            .to_str()
            .ok_or_else(|| LinkError::BadRoot("not UTF-8".into()))?
            .to_string();
        if !root.is_absolute() {
            return Err(LinkError::BadRoot(format!("'{root_s}' must be an absolute path")));
        }
        if !root_s.ends_with('/') {
            root_s.push('/');
        }
        // iceoryx2's event sockets live at <root><prefix><30 digits>.event, and a Unix
        // socket path has at most 107 bytes.
        if root_s.len() + prefix.len() + 37 > 107 {
            return Err(LinkError::BadRoot(format!(
                "'{root_s}' is too long: with the run's prefix '{prefix}' it must stay within {} bytes (Unix socket paths)",
                70 - prefix.len()
            )));
        }
        std::fs::create_dir_all(root)
            .map_err(|e| LinkError::BadRoot(format!("cannot create '{}': {e}", root.display())))?;
        // Owner-only: nothing of the run is readable by others.
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(root, std::fs::Permissions::from_mode(0o700));
        }
        let path = iceoryx2::prelude::Path::new(root_s.as_bytes()).map_err(|e| LinkError::BadRoot(format!("{e:?}")))?;
        config.global.set_root_path(&path);
        Ok(RunScope {
            run_id: run_id.into(),
            prefix,
            root: root.to_path_buf(),
            config,
        })
    }

    /// The run id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The file prefix in /dev/shm.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The root path.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The iceoryx2 config of the run.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A node of this run. iceoryx2's own log is set to errors only: kairos reports what
    /// matters in its JSON.
    pub fn node(&self, name: &str) -> Result<Node<Ipc>, LinkError> {
        iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
        let node_name = NodeName::new(name).map_err(|e| ipc_err("node name", e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|e| ipc_err(format!("create node {name}"), e))?;
        self.tighten_permissions();
        Ok(node)
    }

    /// Make every file of the run in /dev/shm owner-only (0600). iceoryx2 creates its data
    /// segments 0600 but its global management segment world-writable (0666).
    pub fn tighten_permissions(&self) -> usize {
        use std::os::unix::fs::PermissionsExt;
        let mut changed = 0;
        for f in self.leftovers() {
            if let Ok(md) = std::fs::metadata(&f) {
                let mode = md.permissions().mode() & 0o777;
                if mode & 0o077 != 0 {
                    let _ = std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode & 0o700));
                    changed += 1;
                }
            }
        }
        changed
    }

    /// Find nodes of this run whose process died and remove their stale resources
    /// (iceoryx2 dead-node detection). Returns how many dead nodes were cleaned.
    pub fn remove_dead_nodes(&self) -> usize {
        let mut dead = Vec::new();
        let _ = Node::<Ipc>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                dead.push(view);
            }
            CallbackProgression::Continue
        });
        let n = dead.len();
        for view in dead {
            let _ = view.try_remove_stale_resources();
        }
        n
    }

    /// Names of the run's nodes that are alive now.
    pub fn alive_nodes(&self) -> Vec<String> {
        let mut alive = Vec::new();
        let _ = Node::<Ipc>::list(&self.config, |state| {
            if let NodeState::Alive(view) = state {
                if let Some(d) = view.details() {
                    alive.push(d.name().to_string());
                }
            }
            CallbackProgression::Continue
        });
        alive
    }

    /// Path of a role's checkpoint file (under the root, named with the run's prefix, so
    /// the run's cleanup removes it).
    pub fn checkpoint_path(&self, role: &str) -> PathBuf {
        self.root.join(format!("{}{role}.ckpt", self.prefix))
    }

    /// Write a role's checkpoint atomically (write, then rename), owner-only.
    pub fn write_checkpoint<T: serde::Serialize>(&self, role: &str, value: &T) -> std::io::Result<()> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let path = self.checkpoint_path(role);
        let tmp = path.with_extension("ckpt.tmp");
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(&tmp)?;
        f.write_all(&serde_json::to_vec(value).map_err(std::io::Error::other)?)?;
        drop(f);
        std::fs::rename(tmp, path)
    }

    /// Read a role's checkpoint, if one was written.
    pub fn read_checkpoint<T: serde::de::DeserializeOwned>(&self, role: &str) -> Option<T> {
        let bytes = std::fs::read(self.checkpoint_path(role)).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    /// Files of this run (named with its prefix) in /dev/shm and under the root path.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                    out.push(e.path());
                }
            }
        }
        fn walk(p: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
            if let Ok(rd) = std::fs::read_dir(p) {
                for e in rd.flatten() {
                    let path = e.path();
                    if path.is_dir() {
                        walk(&path, prefix, out);
                    } else if e.file_name().to_string_lossy().starts_with(prefix) {
                        out.push(path);
                    }
                }
            }
        }
        walk(&self.root, &self.prefix, &mut out);
        out
    }

    /// Remove everything the run left behind (after every process of it has ended).
    /// Returns how many files were removed.
    pub fn cleanup(&self) -> usize {
        let files = self.leftovers();
        for f in &files {
            let _ = std::fs::remove_file(f);
        }
        // Remove directories left empty (the root may be shared by other runs).
        fn prune(p: &Path) {
            if let Ok(rd) = std::fs::read_dir(p) {
                for e in rd.flatten() {
                    if e.path().is_dir() {
                        prune(&e.path());
                    }
                }
            }
            let _ = std::fs::remove_dir(p);
        }
        prune(&self.root);
        files.len()
    }
}

/// Quality of service of a channel.
#[derive(Debug, Clone, Copy)]
pub struct Qos {
    /// Subscriber buffer (samples queued per subscriber).
    pub buffer: usize,
    /// Overwrite the oldest when full (latest-value semantics) instead of refusing.
    pub latest_value: bool,
}

impl Qos {
    /// A lossless queue: a full buffer is a counted loss, never a silent overwrite.
    pub const QUEUE: Qos = Qos {
        buffer: 64,
        latest_value: false,
    };
    /// Latest value only (the plant state).
    pub const LATEST: Qos = Qos {
        buffer: 1,
        latest_value: true,
    };
}

type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;
type EventSvc = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

fn open_pubsub<T: ZeroCopySend + Debug + Copy + 'static>(
    node: &Node<Ipc>,
    name: &str,
    qos: Qos,
) -> Result<(PubSub<T>, EventSvc), LinkError> {
    let sname = ServiceName::new(name).map_err(|e| ipc_err("service name", e))?;
    let ps = node
        .service_builder(&sname)
        .publish_subscribe::<T>()
        .enable_safe_overflow(qos.latest_value)
        .history_size(if qos.latest_value { 1 } else { 0 })
        .subscriber_max_buffer_size(qos.buffer)
        .max_publishers(2)
        .max_subscribers(4)
        .open_or_create()
        .map_err(|e| {
            let s = format!("{e:?}");
            if s.contains("Incompatible") {
                LinkError::Incompatible { service: name.into() }
            } else {
                ipc_err(format!("open service {name}"), s)
            }
        })?;
    let ev_name = ServiceName::new(&format!("{name}/event")).map_err(|e| ipc_err("service name", e))?;
    let ev = node
        .service_builder(&ev_name)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .open_or_create()
        .map_err(|e| ipc_err(format!("open event {name}/event"), e))?;
    Ok((ps, ev))
}

/// The sending end of a channel: publish zero-copy, then notify.
pub struct Outbox<T: ZeroCopySend + Debug + Copy + 'static> {
    name: &'static str,
    /// A chunk loaned ahead of the next send ([`Outbox::preload`]); declared first so it is
    /// returned before the publisher goes.
    loaned: std::cell::RefCell<Option<SampleMutUninit<Ipc, std::mem::MaybeUninit<T>, ()>>>,
    service: PubSub<T>,
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    sent: Cell<u64>,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Outbox<T> {
    /// Open (or create) the channel `name` for sending.
    pub fn open(node: &Node<Ipc>, name: &'static str, qos: Qos) -> Result<Self, LinkError> {
        let (service, ev) = open_pubsub::<T>(node, name, qos)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| ipc_err(format!("publisher {name}"), e))?;
        let notifier = ev
            .notifier_builder()
            .create()
            .map_err(|e| ipc_err(format!("notifier {name}"), e))?;
        Ok(Outbox {
            name,
            service,
            publisher,
            notifier,
            sent: Cell::new(0),
            loaned: std::cell::RefCell::new(None),
        })
    }

    /// Loan the next message's chunk now, off the critical path, and touch it: after tens of
    /// ms idle the loan (the publisher's bookkeeping, the pool allocator) and the chunk's first
    /// write run from cold caches. The next send writes into this chunk. Calling it again
    /// keeps the chunk and touches it again (to re-warm it just before the send).
    pub fn preload(&self) -> Result<(), LinkError> {
        let mut l = self.loaned.borrow_mut();
        if l.is_none() {
            *l = Some(self.loan()?);
        }
        if let Some(s) = l.as_mut() {
            let p = s.payload_mut().as_mut_ptr() as *mut u8;
            // SAFETY: p points at size_of::<T>() bytes of a chunk held exclusively; any bytes
            // are a valid MaybeUninit<T>.
            unsafe { std::ptr::write_bytes(p, 0, std::mem::size_of::<T>()) };
        }
        Ok(())
    }

    fn loan(&self) -> Result<SampleMutUninit<Ipc, std::mem::MaybeUninit<T>, ()>, LinkError> {
        self.publisher
            .loan_uninit()
            .map_err(|e| ipc_err(format!("loan on {}", self.name), e))
    }

    /// Messages sent.
    pub fn sent(&self) -> u64 {
        self.sent.get()
    }

    /// Subscribers connected now.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Publish a value (written straight into shared memory) and wake the listeners.
    pub fn send(&self, value: T) -> Result<(), LinkError> {
        self.send_quiet(value)?;
        self.notify()
    }

    /// Publish without waking the listeners: for a consumer known to be spinning (pre-wake);
    /// call [`Outbox::notify`] afterwards for one that might be blocked.
    pub fn send_quiet(&self, value: T) -> Result<(), LinkError> {
        self.send_quiet_with(|_| {}, value)
    }

    /// Wake the listeners (after [`Outbox::send_quiet`]).
    pub fn notify(&self) -> Result<(), LinkError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| ipc_err(format!("notify on {}", self.name), e))
    }

    /// Publish with a payload filled in place (`fill` writes into the loaned shared memory,
    /// e.g. a timestamp taken at the last moment), then wake the listeners.
    pub fn send_with(&self, fill: impl FnOnce(&mut T), init: T) -> Result<(), LinkError> {
        self.send_quiet_with(fill, init)?;
        self.notify()
    }

    /// [`Outbox::send_with`] without waking the listeners (see [`Outbox::send_quiet`]).
    pub fn send_quiet_with(&self, fill: impl FnOnce(&mut T), init: T) -> Result<(), LinkError> {
        let held = self.loaned.borrow_mut().take();
        let sample = match held {
            Some(s) => s,
            None => self.loan()?,
        };
        let mut sample = sample.write_payload(init);
        fill(sample.payload_mut());
        sample
            .send()
            .map_err(|e| ipc_err(format!("send on {}", self.name), e))?;
        self.sent.set(self.sent.get() + 1);
        Ok(())
    }
}

/// The receiving end of a channel: a subscriber and the listener a WaitSet sleeps on.
pub struct Inbox<T: ZeroCopySend + Debug + Copy + 'static> {
    name: &'static str,
    service: PubSub<T>,
    subscriber: Subscriber<Ipc, T, ()>,
    /// Attach this to a WaitSet.
    pub listener: Listener<Ipc>,
    received: Cell<u64>,
    /// A message taken by [`Inbox::take_one`] and not yet handed to [`Inbox::drain`].
    stash: Cell<Option<T>>,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Inbox<T> {
    /// Open (or create) the channel `name` for receiving.
    pub fn open(node: &Node<Ipc>, name: &'static str, qos: Qos) -> Result<Self, LinkError> {
        let (service, ev) = open_pubsub::<T>(node, name, qos)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| ipc_err(format!("subscriber {name}"), e))?;
        let listener = ev
            .listener_builder()
            .create()
            .map_err(|e| ipc_err(format!("listener {name}"), e))?;
        Ok(Inbox {
            name,
            service,
            subscriber,
            listener,
            received: Cell::new(0),
            stash: Cell::new(None),
        })
    }

    /// Messages received.
    pub fn received(&self) -> u64 {
        self.received.get()
    }

    /// Publishers connected now.
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// Take one waiting message into the inbox's stash (the next [`Inbox::drain`] hands it
    /// over first); true if one is stashed. The pre-wake spin polls this rather than
    /// [`Inbox::has_pending`]: the receive path is then the code that was spinning, warm,
    /// when the message lands.
    pub fn take_one(&self) -> Result<bool, LinkError> {
        if self.stash.get().is_none() {
            self.stash.set(self.receive_one()?);
        }
        Ok(self.stash.get().is_some())
    }

    /// One message off the queue (copied out, counted), if any.
    fn receive_one(&self) -> Result<Option<T>, LinkError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => {
                self.received.set(self.received.get() + 1);
                Ok(Some(*s.payload()))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(ipc_err(format!("receive on {}", self.name), e)),
        }
    }

    /// Whether a message is waiting (without taking it).
    pub fn has_pending(&self) -> bool {
        self.stash.get().is_some() || self.subscriber.has_samples().unwrap_or(false)
    }

    /// Consume pending notifications (they coalesce) without blocking.
    pub fn clear_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Receive every pending message, oldest first.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> Result<usize, LinkError> {
        // What is there is handled first (no syscall before the message), then the coalesced
        // notifications are consumed, then anything that came in between — so no wake-up is lost.
        let mut k = self.receive_all(&mut f)?;
        self.clear_events();
        k += self.receive_all(&mut f)?;
        Ok(k)
    }

    fn receive_all(&self, f: &mut impl FnMut(&T)) -> Result<usize, LinkError> {
        let mut k = 0;
        if let Some(v) = self.stash.take() {
            k += 1;
            f(&v);
        }
        while let Some(v) = self.receive_one()? {
            k += 1;
            f(&v);
        }
        Ok(k)
    }

    /// The newest pending message, if any (older ones are consumed and counted).
    pub fn latest(&self) -> Result<Option<T>, LinkError> {
        let mut last = None;
        self.drain(|v| last = Some(*v))?;
        Ok(last)
    }
}

/// Poll (at startup only) until `ready()` holds, or fail after `timeout`.
pub fn wait_for(what: &str, timeout: Duration, mut ready: impl FnMut() -> bool) -> Result<(), LinkError> {
    let t0 = Instant::now();
    while !ready() {
        if t0.elapsed() > timeout {
            return Err(LinkError::Timeout(timeout.as_secs_f64(), what.into()));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// How plant time relates to wall time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Plant time runs with CLOCK_MONOTONIC, scaled by `speed`.
    Realtime,
    /// Lockstep: the sensor's ticks advance the plant exactly to each instant.
    Virtual,
}

impl std::str::FromStr for ClockMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "realtime" => Ok(ClockMode::Realtime),
            "virtual" => Ok(ClockMode::Virtual),
            o => Err(format!("unknown clock '{o}' (realtime, virtual)")),
        }
    }
}

/// What the actuator applies when commands stop coming.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SafeMode {
    /// u = 0.
    Zero,
    /// Keep the last u.
    Hold,
}

impl std::str::FromStr for SafeMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "zero" => Ok(SafeMode::Zero),
            "hold" => Ok(SafeMode::Hold),
            o => Err(format!("unknown safe mode '{o}' (zero, hold)")),
        }
    }
}

/// Options every loop process shares.
#[derive(Debug, Clone, Copy)]
pub struct LoopOptions {
    /// How late (wall time) a due message may be before its absence counts as a fault.
    pub margin: Duration,
    /// What the actuator applies in its safe state.
    pub safe: SafeMode,
    /// Write checkpoints (so a restarted process can resume) and resume from them.
    pub checkpoint: bool,
    /// This process replaces one that died: resume from its checkpoint.
    pub resume: bool,
    /// Dead processes are restarted by a supervisor: a peer leaving is not the end of the run.
    pub supervised: bool,
    /// Controller and actuator sleep to just before the next message is due and spin for it;
    /// the sensor wakes ahead of t_k and spins to it (realtime, scheduled triggers).
    pub prewake: bool,
    /// Realtime or virtual.
    pub clock: ClockMode,
    /// Plant seconds per wall second (realtime).
    pub speed: f64,
    /// How long to wait for peers at start-up.
    pub startup_timeout: Duration,
    /// How long a process waits for an expected message before it gives up (wall time).
    pub peer_timeout: Duration,
}

impl LoopOptions {
    /// Wall ns for a plant-time span in s.
    pub fn wall_ns(&self, plant_s: f64) -> u64 {
        match self.clock {
            ClockMode::Realtime => (plant_s / self.speed * 1e9) as u64,
            ClockMode::Virtual => 0,
        }
    }

    /// Plant seconds elapsed since the wall instant `epoch_ns` (realtime).
    pub fn plant_s_since(&self, epoch_ns: u64) -> f64 {
        crate::clock::now_ns().saturating_sub(epoch_ns) as f64 * 1e-9 * self.speed
    }
}

/// Attach a listener to a waitset, mapping the error.
pub fn attach<'w, 'a>(ws: &'w WaitSet<Ipc>, l: &'a Listener<Ipc>) -> Result<WaitSetGuard<'w, 'a, Ipc>, LinkError> {
    ws.attach_notification(l).map_err(|e| ipc_err("attach to waitset", e))
}

/// A waitset for a role.
pub fn waitset() -> Result<WaitSet<Ipc>, LinkError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| ipc_err("create waitset", e))
}

/// Sleep in the waitset until any attachment fires or `timeout` passes. Returns false when
/// a termination request (SIGINT/SIGTERM) arrived.
pub fn wait_once(ws: &WaitSet<Ipc>, timeout: Duration) -> Result<bool, LinkError> {
    match ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout) {
        Ok(WaitSetRunResult::TerminationRequest) | Ok(WaitSetRunResult::Interrupt) => Ok(false),
        Ok(_) => Ok(true),
        Err(e) => Err(ipc_err("wait", e)),
    }
}

pub use iceoryx2::waitset::{WaitSet, WaitSetRunResult};
