//! The same three-process loop over Unix domain sockets (SOCK_STREAM, std::os::unix::net):
//! sensor → controller → actuator, each payload serialized into a fixed-size little-endian
//! frame ([`crate::codec`]), written, read back and decoded — copies at every hop, where
//! iceoryx2 writes the payload once into shared memory. Each receiver sleeps in a blocking
//! `read`; the controller forwards each sample as a command, as in the floor.
//!
//! Latency = the sensor's timestamp taken just before it encodes the sample → the actuator's
//! timestamp just after it has read and decoded the whole command frame, CLOCK_MONOTONIC.

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use kairos_link::clock::now_ns;
use kairos_link::RunScope;

use crate::codec::{self, COMMAND_LEN, SAMPLE_LEN};
use crate::measure::{LoopSpec, Meter, RoleReport};
use crate::procs::{run_loop, LoopResult, Spawn};
use crate::{Part, Transport};

/// Measure the Unix-socket loop: three processes started by `spawn`.
pub fn run(spec: &LoopSpec, spawn: &Spawn) -> Result<LoopResult> {
    run_loop(Transport::Uds, spec, spawn)
}

/// The socket a role listens on: in the run's root, named with its prefix (so the run's
/// cleanup finds it).
fn socket(scope: &RunScope, who: &str) -> PathBuf {
    scope.root().join(format!("{}{who}.sock", scope.prefix()))
}

fn listen(path: &PathBuf) -> Result<UnixListener> {
    let _ = std::fs::remove_file(path);
    UnixListener::bind(path).with_context(|| format!("bind {}", path.display()))
}

/// Accept one peer within `timeout`.
fn accept(l: &UnixListener, timeout: Duration, what: &str) -> Result<UnixStream> {
    l.set_nonblocking(true)?;
    let t0 = Instant::now();
    loop {
        match l.accept() {
            Ok((s, _)) => {
                s.set_nonblocking(false)?;
                return Ok(s);
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                if t0.elapsed() > timeout {
                    bail!(
                        "timed out after {:.0} s waiting for {what} to connect",
                        timeout.as_secs_f64()
                    );
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(e) => return Err(e).context("accept"),
        }
    }
}

/// Connect to a peer's socket, retrying until it listens or `timeout` passes.
fn connect(path: &PathBuf, timeout: Duration, what: &str) -> Result<UnixStream> {
    let t0 = Instant::now();
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(e) if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::ConnectionRefused) => {
                if t0.elapsed() > timeout {
                    bail!(
                        "timed out after {:.0} s waiting for {what} to listen",
                        timeout.as_secs_f64()
                    );
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(e) => return Err(e).with_context(|| format!("connect {}", path.display())),
        }
    }
}

/// Read one frame; a timeout or an early end is an error naming how far the run got.
fn read_frame(s: &mut UnixStream, buf: &mut [u8], got: u64, total: u64, spec: &LoopSpec) -> Result<()> {
    s.read_exact(buf).map_err(|e| match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => anyhow!(
            "received {got} of {total} messages, then nothing for {:.1} s",
            spec.idle_timeout().as_secs_f64()
        ),
        ErrorKind::UnexpectedEof => anyhow!("received {got} of {total} messages, then the peer closed"),
        _ => anyhow!("read after {got} of {total} messages: {e}"),
    })
}

/// Run one role of the Unix-socket loop (the hidden `bench --role …` entry).
pub(crate) fn role(part: Part, scope: &RunScope, spec: &LoopSpec, rep: &mut RoleReport) -> Result<()> {
    let total = spec.total();
    let startup = spec.startup_timeout();
    let first_read = Some(startup + spec.idle_timeout());
    let idle = Some(spec.idle_timeout());
    match part {
        Part::Sensor => {
            let mut out = connect(&socket(scope, "controller"), startup, "the controller")?;
            let mut buf = [0u8; SAMPLE_LEN];
            spec.pace(rep, |k, s| {
                codec::encode_sample(&s, &mut buf);
                out.write_all(&buf).with_context(|| format!("write sample {k}"))
            })?;
        }
        Part::Controller => {
            // Downstream first, so a sample never waits for the actuator to appear.
            let mut out = connect(&socket(scope, "actuator"), startup, "the actuator")?;
            let path = socket(scope, "controller");
            let l = listen(&path)?;
            let mut inp = accept(&l, startup, "the sensor")?;
            drop(l);
            let _ = std::fs::remove_file(&path);
            let mut buf = [0u8; SAMPLE_LEN];
            let mut obuf = [0u8; COMMAND_LEN];
            inp.set_read_timeout(first_read)?;
            while rep.received < total {
                read_frame(&mut inp, &mut buf, rep.received, total, spec)?;
                let s = codec::decode_sample(&buf);
                rep.received += 1;
                codec::encode_command(&codec::forward(&s, now_ns()), &mut obuf);
                out.write_all(&obuf).context("write command")?;
                rep.sent += 1;
                if rep.received == 1 {
                    inp.set_read_timeout(idle)?;
                }
            }
        }
        Part::Actuator => {
            let path = socket(scope, "actuator");
            let l = listen(&path)?;
            let mut inp = accept(&l, startup, "the controller")?;
            drop(l);
            let _ = std::fs::remove_file(&path);
            let mut m = Meter::new(spec.warmup);
            let mut buf = [0u8; COMMAND_LEN];
            inp.set_read_timeout(first_read)?;
            let mut r = Ok(());
            while m.received() < total {
                r = read_frame(&mut inp, &mut buf, m.received(), total, spec);
                if r.is_err() {
                    break;
                }
                let c = codec::decode_command(&buf);
                m.record(&c, now_ns());
                if m.received() == 1 {
                    inp.set_read_timeout(idle)?;
                }
            }
            m.report(rep);
            r?;
        }
    }
    Ok(())
}
