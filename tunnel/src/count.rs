//! What crossed the network: a carrier that wraps the zenoh carrier and counts, per service
//! and direction, the frames and their bytes, and stamps (CLOCK_MONOTONIC of this host) when
//! each sample and command went out or came in — by its `seq`, so the two hosts' stamps can
//! be matched without a clock shared between them (docs/hosts.md, "The network hop").

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use iceoryx2_bb_elementary::generation::Generation;
use iceoryx2_link_backend::service_description::ServiceDescriptor;
use iceoryx2_link_backend::{Reactive, WakeHandle};
use iceoryx2_link_carrier::{Announcement, Carrier, Channel, Frame, Offer};

use kairos_link::hosts::{Flow, Stamps, TRACE};
use kairos_link::names;
use kairos_link::os::now_ns;
use kairos_link::payload::{Command, Sample};

/// Everything the link counted (shared between its channels and the link's loop).
#[derive(Debug, Default)]
pub struct Tally {
    flows: Mutex<BTreeMap<String, Flow>>,
    stamps: Mutex<Stamps>,
}

impl Tally {
    /// A copy of the flows, by service name.
    pub fn flows(&self) -> BTreeMap<String, Flow> {
        self.flows.lock().map(|f| f.clone()).unwrap_or_default()
    }

    /// Frames received on `service` so far.
    pub fn rx_frames(&self, service: &str) -> u64 {
        self.flows
            .lock()
            .ok()
            .and_then(|f| f.get(service).map(|f| f.rx_frames))
            .unwrap_or(0)
    }

    /// A copy of the stamps.
    pub fn stamps(&self) -> Stamps {
        self.stamps.lock().map(|s| s.clone()).unwrap_or_default()
    }

    fn count(&self, service: &str, bytes: usize, out: bool) {
        if let Ok(mut f) = self.flows.lock() {
            let e = f.entry(service.to_string()).or_default();
            match out {
                true => (e.tx_frames, e.tx_bytes) = (e.tx_frames + 1, e.tx_bytes + bytes as u64),
                false => (e.rx_frames, e.rx_bytes) = (e.rx_frames + 1, e.rx_bytes + bytes as u64),
            }
        }
    }

    /// Stamp a sample or a command by its seq, read from the frame's payload (the wire is
    /// `#[repr(C)]`, link/src/payload.rs; a payload of another size is not stamped).
    fn stamp(&self, service: &str, payload: &[u8], out: bool) {
        let (seq, t_pub) = match service {
            names::SAMPLE => read::<Sample>(payload).map(|s| (s.seq, s.t_pub_ns)),
            names::COMMAND => read::<Command>(payload).map(|c| (c.seq, c.t_pub_ns)),
            _ => None,
        }
        .unzip();
        let (Some(seq), Ok(mut st)) = (seq, self.stamps.lock()) else {
            return;
        };
        let t = now_ns();
        if service == names::SAMPLE && out {
            st.sensor_hop_ns.push(t.saturating_sub(t_pub.unwrap_or(t)));
        }
        let map = match (service, out) {
            (names::SAMPLE, true) => &mut st.sample_out,
            (names::SAMPLE, false) => &mut st.sample_in,
            (_, true) => &mut st.command_out,
            (_, false) => &mut st.command_in,
        };
        map.entry(seq).or_insert(t);
    }
}

/// `KAIROS_LINK_DEBUG` set: every frame's service, size and time on stderr (docs/hosts.md).
fn trace() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("KAIROS_LINK_DEBUG").is_some())
}

fn read<T: Copy>(bytes: &[u8]) -> Option<T> {
    // SAFETY: exactly size_of::<T>() bytes, read unaligned; T is a plain #[repr(C)] payload of
    // numbers, for which any bytes are a value.
    (bytes.len() == std::mem::size_of::<T>()).then(|| unsafe { std::ptr::read_unaligned(bytes.as_ptr() as *const T) })
}

/// A carrier that counts what goes through it.
pub struct Counted<C> {
    inner: C,
    tally: Arc<Tally>,
    wake: Arc<Mutex<Option<WakeHandle>>>,
}

impl<C> Counted<C> {
    /// Count what `inner` carries into `tally`.
    pub fn new(inner: C, tally: Arc<Tally>) -> Self {
        Counted {
            inner,
            tally,
            wake: Arc::new(Mutex::new(None)),
        }
    }

    /// The link's wake, once the link attached it: another thread signals it when a local
    /// role published something to carry (tunnel/src/lib.rs).
    pub fn wake(&self) -> Arc<Mutex<Option<WakeHandle>>> {
        self.wake.clone()
    }
}

impl<C: Carrier> Carrier for Counted<C> {
    type AnnouncementError = C::AnnouncementError;
    type ListError = C::ListError;
    type ChannelError = C::ChannelError;
    type Channel = CountedChannel<C::Channel>;

    fn announce(&mut self, announcement: Announcement) -> Result<(), Self::AnnouncementError> {
        self.inner.announce(announcement)
    }

    fn generation(&self) -> Generation {
        self.inner.generation()
    }

    fn offers(&self, callback: &mut dyn FnMut(Offer)) -> Result<(), Self::ListError> {
        self.inner.offers(callback)
    }

    fn open_channel(&mut self, descriptor: &ServiceDescriptor) -> Result<Self::Channel, Self::ChannelError> {
        if trace() {
            eprintln!("{TRACE}open_channel {} at {}", descriptor.name.as_str(), now_ns());
        }
        Ok(CountedChannel {
            inner: self.inner.open_channel(descriptor)?,
            service: descriptor.name.as_str().to_string(),
            tally: self.tally.clone(),
        })
    }
}

impl<C: Reactive> Reactive for Counted<C> {
    fn attach(&mut self, wake: WakeHandle) {
        if let Ok(mut w) = self.wake.lock() {
            *w = Some(wake.clone());
        }
        self.inner.attach(wake);
    }
}

/// One service's channel, counted.
pub struct CountedChannel<H> {
    inner: H,
    service: String,
    tally: Arc<Tally>,
}

impl<H: Channel> Channel for CountedChannel<H> {
    type Error = H::Error;

    fn send(&mut self, frame: Frame<'_>) -> Result<(), Self::Error> {
        // Stamped as it is handed to zenoh (the put itself is part of the network's share).
        self.tally.stamp(&self.service, frame.payload, true);
        self.inner.send(frame)?;
        if trace() {
            eprintln!("{TRACE}tx {} {} {}", self.service, frame.payload.len(), now_ns());
        }
        self.tally
            .count(&self.service, frame.header.len() + frame.payload.len(), true);
        Ok(())
    }

    fn receive<R>(&mut self, on_frame: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, Self::Error> {
        let (tally, service) = (&self.tally, &self.service);
        self.inner.receive(|bytes| {
            if trace() {
                eprintln!("{TRACE}rx {service} {} {}", bytes.len(), now_ns());
            }
            tally.count(service, bytes.len(), false);
            // The frame is the user header (none on kairos's services) and the payload.
            tally.stamp(service, bytes, false);
            on_frame(bytes)
        })
    }
}
