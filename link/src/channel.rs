//! The transport seam: a typed sending end [`Tx`], a receiving end [`Rx`] and a [`Waiter`]
//! that sleeps until any attached receiver has something. Each channel is an iceoryx2
//! publish-subscribe service (zero-copy) paired with an event service, so consumers sleep
//! in a WaitSet and drain every pending message when woken.
//!
//! All three are generic over the iceoryx2 service type `S`: `ipc::Service` between the
//! processes of a run, `local::Service` between the threads of one process (the roles'
//! in-process tests). The roles see only these types, never a port or a WaitSet.

use std::cell::{Cell, RefCell};
use std::fmt::Debug;
use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{
    BackpressureStrategy, CallbackProgression, Node, PortFactory, ServiceName, SignalHandlingMode, WaitSetBuilder,
    WaitSetGuard, ZeroCopySend,
};
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::builder::publish_subscribe::{PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError};
use iceoryx2::service::Service;
use iceoryx2::waitset::{WaitSet, WaitSetRunResult};

use crate::error::LinkError;
use crate::os::now_ns;

/// An iceoryx2 service type the roles can run over: `ipc` between processes, `local` between
/// the threads of one process. (The trait exists to carry the bound a WaitSet needs on the
/// service's listener, which Rust does not imply from `Service` alone.)
pub trait Transport: Service {
    /// Attach `l` to `ws`.
    fn attach_listener<'w, 'a>(
        ws: &'w WaitSet<Self>,
        l: &'a Listener<Self>,
    ) -> Result<WaitSetGuard<'w, 'a, Self>, LinkError>;
}

macro_rules! transport {
    ($t:ty) => {
        impl Transport for $t {
            fn attach_listener<'w, 'a>(
                ws: &'w WaitSet<Self>,
                l: &'a Listener<Self>,
            ) -> Result<WaitSetGuard<'w, 'a, Self>, LinkError> {
                ws.attach_notification(l)
                    .map_err(|e| LinkError::ipc("attach to waitset", e))
            }
        }
    };
}
transport!(iceoryx2::service::ipc::Service);
transport!(iceoryx2::service::local::Service);

/// A message type of the wire: fixed size, `#[repr(C)]`, and stamped with its publish time
/// in the loaned chunk just before it goes (the loan is not part of the hop).
pub trait Payload: ZeroCopySend + Debug + Copy + 'static {
    /// Write the publish time (CLOCK_MONOTONIC ns) into the message, if it carries one.
    fn stamp(&mut self, _t_pub_ns: u64) {}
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
    /// A lossless queue: a full buffer is a counted loss (the sender goes on, see [`Tx::open`]),
    /// never a silent overwrite. Deep enough for the heartbeats of a peer stalled for seconds
    /// (one per margin + period).
    pub const QUEUE: Qos = Qos {
        buffer: 256,
        latest_value: false,
    };
    /// Latest value only (the plant state).
    pub const LATEST: Qos = Qos {
        buffer: 1,
        latest_value: true,
    };
}

type PubSub<S, T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>;
type EventSvc<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

fn open_err(name: &str, e: PublishSubscribeOpenOrCreateError) -> LinkError {
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(PublishSubscribeOpenError::IncompatibleTypes) => {
            LinkError::Incompatible { service: name.into() }
        }
        other => LinkError::ipc(format!("open service {name}"), other),
    }
}

pub fn open_pubsub<S: Service, T: Payload>(
    node: &Node<S>,
    name: &str,
    qos: Qos,
) -> Result<(PubSub<S, T>, EventSvc<S>), LinkError> {
    let sname = ServiceName::new(name).map_err(|e| LinkError::ipc("service name", e))?;
    let ps = node
        .service_builder(&sname)
        .publish_subscribe::<T>()
        .enable_safe_overflow(qos.latest_value)
        .history_size(if qos.latest_value { 1 } else { 0 })
        .subscriber_max_buffer_size(qos.buffer)
        .max_publishers(2)
        .max_subscribers(4)
        .open_or_create()
        .map_err(|e| open_err(name, e))?;
    Ok((ps, open_event(node, name)?))
}

/// The event service of channel `name`, opened (or created) with the roles' settings.
fn open_event<S: Service>(node: &Node<S>, name: &str) -> Result<EventSvc<S>, LinkError> {
    let ev_name = ServiceName::new(&format!("{name}/event")).map_err(|e| LinkError::ipc("service name", e))?;
    node.service_builder(&ev_name)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .open_or_create()
        .map_err(|e| LinkError::ipc(format!("open event {name}/event"), e))
}

/// A listener on the event service of channel `name`, opened (or created) with the settings
/// the roles use (`kairos link`'s local wake-ups, tunnel/src/lib.rs).
pub fn open_listener(node: &Node<crate::Ipc>, name: &str) -> Result<Listener<crate::Ipc>, LinkError> {
    open_event(node, name)?
        .listener_builder()
        .create()
        .map_err(|e| LinkError::ipc(format!("listener {name}/event"), e))
}

/// Whether a send wakes the receivers at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Publish and notify.
    Now,
    /// Publish only: for a receiver known to be spinning (pre-wake); call [`Tx::notify`]
    /// afterwards in case it fell back to blocking.
    Later,
}

/// The sending end of a channel: publish zero-copy, then notify.
pub struct Tx<S: Service, T: Payload> {
    name: &'static str,
    /// A chunk loaned ahead of the next send ([`Tx::preload`]); declared first so it is
    /// returned before the publisher goes.
    loaned: RefCell<Option<SampleMutUninit<S, MaybeUninit<T>, ()>>>,
    service: PubSub<S, T>,
    publisher: Publisher<S, T, ()>,
    notifier: Notifier<S>,
    sent: Cell<u64>,
}

impl<S: Service, T: Payload> Tx<S, T> {
    /// Open (or create) the channel `name` for sending. A receiver whose queue is full misses
    /// the message (its count falls behind the sender's, a counted loss) instead of holding up
    /// the sender: iceoryx2's default would make the publisher wait until that receiver reads,
    /// so any stopped subscriber — a stalled role, or an observer such as `kairos watch` or the
    /// Python tap that was stopped — would stall the loop. A live role never has more than a
    /// few messages pending.
    pub fn open(node: &Node<S>, name: &'static str, qos: Qos) -> Result<Self, LinkError> {
        let (service, ev) = open_pubsub::<S, T>(node, name, qos)?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| LinkError::ipc(format!("publisher {name}"), e))?;
        let notifier = ev
            .notifier_builder()
            .create()
            .map_err(|e| LinkError::ipc(format!("notifier {name}"), e))?;
        Ok(Tx {
            name,
            service,
            publisher,
            notifier,
            sent: Cell::new(0),
            loaned: RefCell::new(None),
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

    fn loan(&self) -> Result<SampleMutUninit<S, MaybeUninit<T>, ()>, LinkError> {
        self.publisher
            .loan_uninit()
            .map_err(|e| LinkError::ipc(format!("loan on {}", self.name), e))
    }

    /// Messages sent.
    pub fn sent(&self) -> u64 {
        self.sent.get()
    }

    /// Subscribers connected now.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Publish `value` (written straight into shared memory, stamped just before it goes),
    /// waking the receivers now or not ([`Wake`]). Returns the publish stamp, ns.
    pub fn send(&self, value: T, wake: Wake) -> Result<u64, LinkError> {
        let held = self.loaned.borrow_mut().take();
        let sample = match held {
            Some(s) => s,
            None => self.loan()?,
        };
        let mut sample = sample.write_payload(value);
        let t_pub = now_ns();
        sample.payload_mut().stamp(t_pub);
        sample
            .send()
            .map_err(|e| LinkError::ipc(format!("send on {}", self.name), e))?;
        self.sent.set(self.sent.get() + 1);
        if wake == Wake::Now {
            self.notify()?;
        }
        Ok(t_pub)
    }

    /// Wake the receivers (after a [`Wake::Later`] send).
    pub fn notify(&self) -> Result<(), LinkError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| LinkError::ipc(format!("notify on {}", self.name), e))
    }
}

/// The receiving end of a channel: a subscriber and the listener a [`Waiter`] sleeps on.
pub struct Rx<S: Service, T: Payload> {
    name: &'static str,
    service: PubSub<S, T>,
    subscriber: Subscriber<S, T, ()>,
    listener: Listener<S>,
    received: Cell<u64>,
    /// A message taken by [`Rx::take_one`] and not yet handed to [`Rx::drain`].
    stash: Cell<Option<T>>,
}

impl<S: Service, T: Payload> Rx<S, T> {
    /// Open (or create) the channel `name` for receiving.
    pub fn open(node: &Node<S>, name: &'static str, qos: Qos) -> Result<Self, LinkError> {
        let (service, ev) = open_pubsub::<S, T>(node, name, qos)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| LinkError::ipc(format!("subscriber {name}"), e))?;
        let listener = ev
            .listener_builder()
            .create()
            .map_err(|e| LinkError::ipc(format!("listener {name}"), e))?;
        Ok(Rx {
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

    /// Publishers of the channel now, each connected to this receiver before this returns
    /// (the start-up checks use it). iceoryx2 connects a subscriber to the publishers that
    /// exist when it is created, and to later ones only at its next receive: a controller that
    /// opened its schedule sender after the sensor's receiver, answered a one-sample run's only
    /// sample and left before the sensor's first receive took its message with it (a virtual
    /// demo of one sample failed about one run in ten). Once connected, a publisher that
    /// leaves with messages pending leaves them for us. Counted first, connected after: a
    /// publisher counted is one that the connect sees.
    pub fn publishers_connected(&self) -> usize {
        let n = self.publishers();
        if n > 0 {
            let _ = self.subscriber.update_connections();
        }
        n
    }

    /// Take one waiting message into the receiver's stash (the next [`Rx::drain`] hands it
    /// over first); true if one is stashed. The pre-wake spin polls this rather than
    /// [`Rx::has_pending`]: the receive path is then the code that was spinning, warm, when
    /// the message lands.
    pub fn take_one(&self) -> Result<bool, LinkError> {
        if self.stash.get().is_none() {
            self.stash.set(self.receive_one()?);
        }
        Ok(self.stash.get().is_some())
    }

    /// The next message, oldest first (the stashed one, then the queue), without touching the
    /// notifications: a driver handles it before any syscall and calls [`Rx::clear_events`]
    /// only once the queue is empty.
    pub fn next(&self) -> Result<Option<T>, LinkError> {
        match self.stash.take() {
            Some(v) => Ok(Some(v)),
            None => self.receive_one(),
        }
    }

    /// One message off the queue (copied out, counted), if any.
    fn receive_one(&self) -> Result<Option<T>, LinkError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => {
                self.received.set(self.received.get() + 1);
                Ok(Some(*s.payload()))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(LinkError::ipc(format!("receive on {}", self.name), e)),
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

/// Sleeps until a message reaches any attached receiver, a timeout passes, or a termination
/// request (SIGINT, SIGTERM) arrives.
pub struct Waiter<S: Service> {
    ws: WaitSet<S>,
}

/// A receiver attached to a [`Waiter`] (detached when dropped).
pub struct Attached<'w, 'a, S: Service>(#[allow(dead_code)] WaitSetGuard<'w, 'a, S>);

impl<S: Transport> Waiter<S> {
    /// A waiter that returns on termination requests.
    pub fn new() -> Result<Waiter<S>, LinkError> {
        let ws = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<S>()
            .map_err(|e| LinkError::ipc("create waitset", e))?;
        Ok(Waiter { ws })
    }

    /// Wake on messages of `rx` while the returned guard lives.
    pub fn attach<'w, 'a, T: Payload>(&'w self, rx: &'a Rx<S, T>) -> Result<Attached<'w, 'a, S>, LinkError> {
        S::attach_listener(&self.ws, &rx.listener).map(Attached)
    }

    /// Sleep until an attached receiver is notified or `timeout` passes (both `Ok`);
    /// [`LinkError::Terminated`] on a termination request.
    pub fn wait(&self, timeout: Duration) -> Result<(), LinkError> {
        match self
            .ws
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
        {
            Ok(WaitSetRunResult::TerminationRequest) => Err(LinkError::Terminated),
            // EINTR: a signal without a termination request, or the process was stopped and
            // continued (epoll_wait fails with EINTR after SIGSTOP/SIGCONT even without a
            // handler). A spurious wake-up: the caller looks again. Treating it as the end
            // was why a controller paused for a second never recovered.
            Ok(_) => Ok(()),
            Err(e) => Err(LinkError::ipc("wait", e)),
        }
    }
}

impl<S: Transport> Waiter<S> {
    /// Sleep as [`Waiter::wait`], then say which of `attached` were notified (their indices,
    /// into `fired`): a process serving many receivers looks only at those.
    pub fn wait_which(
        &self,
        timeout: Duration,
        attached: &[Attached<S>],
        fired: &mut Vec<usize>,
    ) -> Result<(), LinkError> {
        fired.clear();
        let r = self.ws.wait_and_process_once_with_timeout(
            |id| {
                if let Some(i) = attached.iter().position(|a| id.has_event_from(&a.0)) {
                    fired.push(i);
                }
                CallbackProgression::Continue
            },
            timeout,
        );
        match r {
            Ok(WaitSetRunResult::TerminationRequest) => Err(LinkError::Terminated),
            Ok(_) => Ok(()),
            Err(e) => Err(LinkError::ipc("wait", e)),
        }
    }
}

/// Poll (at startup only) until `ready()` says yes, or fail with its error, or after `timeout`.
pub fn wait_until(
    what: &str,
    timeout: Duration,
    mut ready: impl FnMut() -> Result<bool, LinkError>,
) -> Result<(), LinkError> {
    let t0 = Instant::now();
    while !ready()? {
        if crate::os::termination_requested() {
            return Err(LinkError::Terminated);
        }
        if t0.elapsed() > timeout {
            return Err(LinkError::Timeout(timeout.as_secs_f64(), what.into()));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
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

/// A raw WaitSet over a listener (the transport floors of `kairos bench` use iceoryx2
/// directly, to measure it without kairos's own layer).
pub fn waitset() -> Result<WaitSet<crate::Ipc>, LinkError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<crate::Ipc>()
        .map_err(|e| LinkError::ipc("create waitset", e))
}

/// Attach a raw listener to a raw WaitSet (see [`waitset`]).
pub fn attach<'w, 'a>(
    ws: &'w WaitSet<crate::Ipc>,
    l: &'a Listener<crate::Ipc>,
) -> Result<WaitSetGuard<'w, 'a, crate::Ipc>, LinkError> {
    ws.attach_notification(l)
        .map_err(|e| LinkError::ipc("attach to waitset", e))
}

/// Sleep in a raw WaitSet (see [`waitset`]). Returns false on a termination request.
pub fn wait_once(ws: &WaitSet<crate::Ipc>, timeout: Duration) -> Result<bool, LinkError> {
    match ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout) {
        Ok(WaitSetRunResult::TerminationRequest) => Ok(false),
        Ok(_) => Ok(true),
        Err(e) => Err(LinkError::ipc("wait", e)),
    }
}

/// A passive receiving end for an observer of a run (`kairos watch`): it opens the service
/// (never creates it), subscribes, and copies out what comes. It opens no event service, so
/// no notifier or listener count of the run changes, and it publishes nothing.
pub struct Observer<T: Payload> {
    service: PubSub<crate::Ipc, T>,
    subscriber: Subscriber<crate::Ipc, T, ()>,
}

/// Why an [`Observer`] is not there yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotYet {
    /// The service does not exist (yet), or is being created.
    NoService,
    /// The service has no subscriber of its own yet (see [`Observer::join`]'s `needs_consumer`).
    NoConsumer,
    /// Every subscriber slot of the service is taken.
    Full,
}

impl<T: Payload> Observer<T> {
    /// Subscribe to `name` on `node` with a queue of `qos.buffer`. With `needs_consumer`, only
    /// once the service has a subscriber of its own: the roles count subscribers to see their
    /// peers (sensor/src/driver.rs `connected`, the controller's and actuator's `await_peers`),
    /// and an observer that came first would count as the missing peer. A type that differs
    /// from the run's is [`LinkError::Incompatible`].
    pub fn join(
        node: &Node<crate::Ipc>,
        name: &str,
        qos: Qos,
        needs_consumer: bool,
    ) -> Result<Result<Self, NotYet>, LinkError> {
        let sname = ServiceName::new(name).map_err(|e| LinkError::ipc("service name", e))?;
        let service = match node.service_builder(&sname).publish_subscribe::<T>().open() {
            Ok(s) => s,
            Err(PublishSubscribeOpenError::IncompatibleTypes) => {
                return Err(LinkError::Incompatible { service: name.into() })
            }
            Err(_) => return Ok(Err(NotYet::NoService)),
        };
        if needs_consumer && service.dynamic_config().number_of_subscribers() == 0 {
            return Ok(Err(NotYet::NoConsumer));
        }
        match service.subscriber_builder().buffer_size(qos.buffer).create() {
            Ok(subscriber) => Ok(Ok(Observer { service, subscriber })),
            Err(_) => Ok(Err(NotYet::Full)),
        }
    }

    /// Every pending message, oldest first.
    pub fn take(&self, mut f: impl FnMut(&T)) -> Result<usize, LinkError> {
        let mut k = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(s)) => {
                    k += 1;
                    f(s.payload());
                }
                Ok(None) => return Ok(k),
                Err(e) => return Err(LinkError::ipc("receive (observer)", e)),
            }
        }
    }

    /// Publishers connected now.
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// Publishers of the channel now, each connected to this receiver before this returns
    /// (the start-up checks use it). iceoryx2 connects a subscriber to the publishers that
    /// exist when it is created, and to later ones only at its next receive: a controller that
    /// opened its schedule sender after the sensor's receiver, answered a one-sample run's only
    /// sample and left before the sensor's first receive took its message with it (a virtual
    /// demo of one sample failed about one run in ten). Once connected, a publisher that
    /// leaves with messages pending leaves them for us. Counted first, connected after: a
    /// publisher counted is one that the connect sees.
    pub fn publishers_connected(&self) -> usize {
        let n = self.publishers();
        if n > 0 {
            let _ = self.subscriber.update_connections();
        }
        n
    }
}
