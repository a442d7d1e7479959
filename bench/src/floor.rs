//! The transport floor: the loop's two iceoryx2 hops between three processes, with the
//! loop's payloads (`Sample` sensor → controller, `Command` controller → actuator) and no
//! kairos logic. The controller forwards each sample as a command.
//!
//! - event: publish + notify; each receiver sleeps in a WaitSet, wakes, drains every pending
//!   sample, forwards (what the loop's consumers do).
//! - spin: publish only; each receiver spins on `receive()` and never sleeps.
//!
//! The sensor sleeps to absolute deadlines (clock_nanosleep, CLOCK_MONOTONIC) in both.
//! Latency = the sensor's timestamp written into the chunk just before `send()` → the
//! actuator's timestamp just after `receive()` returns it, CLOCK_MONOTONIC. Like the kairos
//! loop, each sender loans (and touches) its next chunk ahead, right after a send, so the loan
//! is on no hop's path: the floor is the best raw use of the transport, not a handicapped one.
//!
//! The services mirror the loop's lossless queue (kairos_link::Qos::QUEUE): buffer 64, no
//! overflow, no history.

use std::cell::RefCell;
use std::fmt::Debug;
use std::mem::MaybeUninit;
use std::time::Duration;

use anyhow::{anyhow, bail, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, PortFactory, ServiceName, ZeroCopySend};
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use kairos_link::clock::now_ns;
use kairos_link::payload::{Command, Sample};
use kairos_link::{Ipc, RunScope};

use crate::measure::{stop_requested, LoopSpec, Meter, RoleReport};
use crate::procs::{run_loop, LoopResult, Spawn};
use crate::{codec, Part, Transport};

/// sensor → controller.
pub const SAMPLE_SERVICE: &str = "bench/sample";
/// controller → actuator.
pub const COMMAND_SERVICE: &str = "bench/command";

/// Which floor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FloorKind {
    /// Publish + notify, receivers sleep in a WaitSet.
    Event,
    /// Publish, receivers busy-poll.
    Spin,
}

/// Measure one floor: three processes started by `spawn`, `spec.samples` samples counted.
pub fn run(kind: FloorKind, spec: &LoopSpec, spawn: &Spawn) -> Result<LoopResult> {
    let t = match kind {
        FloorKind::Event => Transport::Event,
        FloorKind::Spin => Transport::Spin,
    };
    run_loop(t, spec, spawn)
}

fn ipc<E: Debug>(what: &'static str) -> impl FnOnce(E) -> anyhow::Error {
    move |e| anyhow!("{what}: {e:?}")
}

type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;

fn pubsub<T: ZeroCopySend + Debug + Copy + 'static>(node: &Node<Ipc>, name: &str) -> Result<PubSub<T>> {
    node.service_builder(&ServiceName::new(name).map_err(ipc("service name"))?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(false)
        .history_size(0)
        .subscriber_max_buffer_size(64)
        .max_publishers(2)
        .max_subscribers(4)
        .open_or_create()
        .map_err(ipc("open publish-subscribe service"))
}

type EventSvc = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

fn event(node: &Node<Ipc>, name: &str) -> Result<EventSvc> {
    node.service_builder(&ServiceName::new(&format!("{name}/event")).map_err(ipc("service name"))?)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .open_or_create()
        .map_err(ipc("open event service"))
}

/// Sending end: a publisher, and a notifier when event-driven.
struct Tx<T: ZeroCopySend + Debug + Copy + 'static> {
    /// The next message's chunk, loaned ahead (declared first: returned before the publisher).
    loaned: RefCell<Option<SampleMutUninit<Ipc, MaybeUninit<T>, ()>>>,
    service: PubSub<T>,
    publisher: Publisher<Ipc, T, ()>,
    notifier: Option<Notifier<Ipc>>,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Tx<T> {
    fn open(node: &Node<Ipc>, name: &str, notify: bool) -> Result<Self> {
        let service = pubsub::<T>(node, name)?;
        let publisher = service.publisher_builder().create().map_err(ipc("publisher"))?;
        let notifier = if notify {
            Some(
                event(node, name)?
                    .notifier_builder()
                    .create()
                    .map_err(ipc("notifier"))?,
            )
        } else {
            None
        };
        let tx = Tx {
            loaned: RefCell::new(None),
            service,
            publisher,
            notifier,
        };
        tx.preload()?;
        Ok(tx)
    }

    /// Loan the next chunk and touch it (as `kairos_link::Outbox::preload`).
    fn preload(&self) -> Result<()> {
        let mut l = self.loaned.borrow_mut();
        if l.is_none() {
            let mut s = self.publisher.loan_uninit().map_err(ipc("loan"))?;
            // SAFETY: the chunk is held exclusively; any bytes are a valid MaybeUninit<T>.
            unsafe { std::ptr::write_bytes(s.payload_mut().as_mut_ptr() as *mut u8, 0, std::mem::size_of::<T>()) };
            *l = Some(s);
        }
        Ok(())
    }

    /// Write `value` into the loaned chunk, `stamp` it last, send, notify; loan the next.
    #[inline]
    fn send(&self, value: T, stamp: impl FnOnce(&mut T)) -> Result<()> {
        let held = self.loaned.borrow_mut().take();
        let sample = match held {
            Some(s) => s,
            None => self.publisher.loan_uninit().map_err(ipc("loan"))?,
        };
        let mut sample = sample.write_payload(value);
        stamp(sample.payload_mut());
        sample.send().map_err(ipc("send"))?;
        if let Some(n) = &self.notifier {
            n.notify().map_err(ipc("notify"))?;
        }
        self.preload()
    }

    fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

/// Receiving end: a subscriber, and a listener when event-driven.
struct Rx<T: ZeroCopySend + Debug + Copy + 'static> {
    _service: PubSub<T>,
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Option<Listener<Ipc>>,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Rx<T> {
    fn open(node: &Node<Ipc>, name: &str, listen: bool) -> Result<Self> {
        let service = pubsub::<T>(node, name)?;
        let subscriber = service.subscriber_builder().create().map_err(ipc("subscriber"))?;
        let listener = if listen {
            Some(
                event(node, name)?
                    .listener_builder()
                    .create()
                    .map_err(ipc("listener"))?,
            )
        } else {
            None
        };
        Ok(Rx {
            _service: service,
            subscriber,
            listener,
        })
    }

    /// Receive `total` messages, calling `f(message, receive time ns)` on each: asleep in a
    /// WaitSet between notifications (event) or spinning on `receive()` (spin).
    fn receive_all(&self, total: u64, spec: &LoopSpec, mut f: impl FnMut(&T, u64) -> Result<()>) -> Result<u64> {
        let startup_ns = spec.startup_timeout().as_nanos() as u64;
        let idle_ns = spec.idle_timeout().as_nanos() as u64;
        let mut got = 0u64;
        let mut last = now_ns() + startup_ns; // the first message may take the start-up too
        let gave_up = |got: u64| {
            anyhow!(
                "received {got} of {total} messages, then nothing for {:.1} s",
                spec.idle_timeout().as_secs_f64()
            )
        };
        match &self.listener {
            Some(listener) => {
                let ws = kairos_link::waitset()?;
                let _guard = kairos_link::attach(&ws, listener)?;
                while got < total {
                    if !kairos_link::wait_once(&ws, Duration::from_millis(100))? || stop_requested() {
                        bail!("stopped after {got} of {total} messages");
                    }
                    // Notifications coalesce: clear them, then drain every pending sample.
                    let _ = listener.try_wait(|_| {});
                    while let Some(s) = self.subscriber.receive().map_err(ipc("receive"))? {
                        let t = now_ns();
                        f(s.payload(), t)?;
                        got += 1;
                        last = t;
                    }
                    if got < total && now_ns().saturating_sub(last) > idle_ns {
                        return Err(gave_up(got));
                    }
                }
            }
            None => {
                let mut polls = 0u32;
                while got < total {
                    match self.subscriber.receive().map_err(ipc("receive"))? {
                        Some(s) => {
                            let t = now_ns();
                            f(s.payload(), t)?;
                            got += 1;
                            last = t;
                        }
                        None => {
                            polls = polls.wrapping_add(1);
                            if polls.is_multiple_of(4096) {
                                if now_ns().saturating_sub(last) > idle_ns {
                                    return Err(gave_up(got));
                                }
                                if stop_requested() {
                                    bail!("stopped after {got} of {total} messages");
                                }
                            }
                            std::hint::spin_loop();
                        }
                    }
                }
            }
        }
        Ok(got)
    }
}

/// Run one role of a floor (the hidden `bench --role …` entry).
pub(crate) fn role(part: Part, spin: bool, scope: &RunScope, spec: &LoopSpec, rep: &mut RoleReport) -> Result<()> {
    let event = !spin;
    let total = spec.total();
    let startup = spec.startup_timeout();
    let linger = spec.idle_timeout() + Duration::from_secs(5);
    let node = scope
        .node(&format!("bench-{}", part.name()))
        .map_err(|e| anyhow!("{e}"))?;
    match part {
        Part::Sensor => {
            let tx = Tx::<Sample>::open(&node, SAMPLE_SERVICE, event)?;
            kairos_link::wait_for("the controller to subscribe", startup, || tx.subscribers() >= 1)?;
            spec.pace(rep, |_, s| tx.send(s, |s| s.t_pub_ns = now_ns()))?;
            // Keep the publisher (its shared memory) until the controller has drained and left.
            kairos_link::wait_for("the controller to finish", linger, || tx.subscribers() == 0)?;
        }
        Part::Controller => {
            let tx = Tx::<Command>::open(&node, COMMAND_SERVICE, event)?;
            kairos_link::wait_for("the actuator to subscribe", startup, || tx.subscribers() >= 1)?;
            let rx = Rx::<Sample>::open(&node, SAMPLE_SERVICE, event)?;
            let mut sent = 0;
            rep.received = rx.receive_all(total, spec, |s, _| {
                tx.send(codec::forward(s, 0), |c| c.t_pub_ns = now_ns())?;
                sent += 1;
                Ok(())
            })?;
            rep.sent = sent;
            drop(rx);
            kairos_link::wait_for("the actuator to finish", linger, || tx.subscribers() == 0)?;
        }
        Part::Actuator => {
            let rx = Rx::<Command>::open(&node, COMMAND_SERVICE, event)?;
            let mut m = Meter::new(spec.warmup);
            let r = rx.receive_all(total, spec, |c, t| {
                m.record(c, t);
                Ok(())
            });
            m.report(rep);
            r?;
        }
    }
    Ok(())
}
