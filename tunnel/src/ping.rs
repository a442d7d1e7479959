//! The network's floor for `kairos bench --hosts 2`: a plain zenoh ping-pong between the two
//! hosts, on the same zenoh configuration as the link ([`crate::zenoh_config`]) and with
//! the loop's own sizes — a sample's 1400 bytes out, a command's 96 back — but no iceoryx2,
//! no tunnel and no roles. The loop's latency over this floor is what kairos adds.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use zenoh::Wait;

use kairos_link::error::LinkError;
use kairos_link::hosts::Endpoints;
use kairos_link::payload::{Command, Sample};

const PING: &str = "kairos/floor/ping";
const PONG: &str = "kairos/floor/pong";

fn net(what: &str, e: impl std::fmt::Display) -> LinkError {
    LinkError::Net(format!("zenoh floor: {what}: {e}"))
}

/// Answer every ping with a command-sized pong until `until` has passed since the first.
pub fn pong(ep: &Endpoints, until: Duration) -> Result<u64, LinkError> {
    let session = zenoh::open(crate::zenoh_config(ep)?)
        .wait()
        .map_err(|e| net("open", e))?;
    let publisher = session
        .declare_publisher(PONG)
        .wait()
        .map_err(|e| net("publisher", e))?;
    let (tx, rx) = mpsc::channel::<Vec<u8>>();
    let _sub = session
        .declare_subscriber(PING)
        .callback(move |s| {
            let _ = tx.send(s.payload().to_bytes().into_owned());
        })
        .wait()
        .map_err(|e| net("subscriber", e))?;
    let reply = vec![0u8; std::mem::size_of::<Command>()];
    let mut served = 0;
    let mut first: Option<Instant> = None;
    loop {
        if kairos_link::os::termination_requested() || first.is_some_and(|t| t.elapsed() > until) {
            break;
        }
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(mut p) => {
                first.get_or_insert_with(Instant::now);
                // Echo the ping's first 8 bytes (its number) in the pong.
                p.truncate(8);
                let mut r = reply.clone();
                r[..p.len()].copy_from_slice(&p);
                publisher.put(r).wait().map_err(|e| net("put", e))?;
                served += 1;
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    let _ = session.close().wait();
    Ok(served)
}

/// Send `count` sample-sized pings, one every `interval` after `warmup` unmeasured ones, each
/// waiting for its pong (at most 1 s); the round trips in ns, and how many pings got none.
pub fn ping(ep: &Endpoints, count: u64, warmup: u64, interval: Duration) -> Result<(Vec<u64>, u64), LinkError> {
    let session = zenoh::open(crate::zenoh_config(ep)?)
        .wait()
        .map_err(|e| net("open", e))?;
    let publisher = session
        .declare_publisher(PING)
        .wait()
        .map_err(|e| net("publisher", e))?;
    let (tx, rx) = mpsc::channel::<(u64, u64)>();
    let _sub = session
        .declare_subscriber(PONG)
        .callback(move |s| {
            let b = s.payload().to_bytes();
            let k = b
                .get(..8)
                .map_or(u64::MAX, |k| u64::from_le_bytes(k.try_into().unwrap_or([0xff; 8])));
            let _ = tx.send((k, kairos_link::os::now_ns()));
        })
        .wait()
        .map_err(|e| net("subscriber", e))?;
    // The other side may still be starting: ping until a pong comes (at most 10 s).
    let t0 = Instant::now();
    let mut buf = vec![0u8; std::mem::size_of::<Sample>()];
    loop {
        buf[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        publisher.put(buf.clone()).wait().map_err(|e| net("put", e))?;
        if rx.recv_timeout(Duration::from_millis(100)).is_ok() {
            break;
        }
        if t0.elapsed() > Duration::from_secs(10) || kairos_link::os::termination_requested() {
            return Err(LinkError::Net("zenoh floor: no pong within 10 s".into()));
        }
    }
    while rx.try_recv().is_ok() {}
    let mut rtts = Vec::new();
    let mut missing = 0;
    for k in 0..warmup + count {
        if kairos_link::os::termination_requested() {
            break;
        }
        buf[..8].copy_from_slice(&k.to_le_bytes());
        let sent = kairos_link::os::now_ns();
        publisher.put(buf.clone()).wait().map_err(|e| net("put", e))?;
        let deadline = Instant::now() + Duration::from_secs(1);
        let got = loop {
            match rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok((j, at)) if j == k => break Some(at),
                Ok(_) => continue,
                Err(_) => break None,
            }
        };
        match (got, k >= warmup) {
            (Some(at), true) => rtts.push(at.saturating_sub(sent)),
            (None, true) => missing += 1,
            _ => {}
        }
        kairos_link::os::sleep_until_ns(sent + interval.as_nanos() as u64);
    }
    let _ = session.close().wait();
    Ok((rtts, missing))
}
