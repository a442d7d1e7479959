//! The Unix-socket loop's serializer: the loop's `Sample` and `Command`, field by field, as
//! little-endian bytes into a fixed-size frame (and back). A stream socket carries frames
//! back to back; both ends know the length.

use kairos_core::{MAX_M, MAX_N};
use kairos_link::payload::{Command, Sample};

/// Bytes of an encoded [`Sample`].
pub const SAMPLE_LEN: usize = 8 * 3 + 8 * MAX_N + 4 * 2 + 8 * 2;
/// Bytes of an encoded [`Command`].
pub const COMMAND_LEN: usize = 8 * 4 + 8 * MAX_M + 4 * 2 + 8 * 2;

struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    #[inline]
    fn put<const K: usize>(&mut self, b: [u8; K]) {
        self.buf[self.at..self.at + K].copy_from_slice(&b);
        self.at += K;
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    #[inline]
    fn take<const K: usize>(&mut self) -> [u8; K] {
        let mut b = [0u8; K];
        b.copy_from_slice(&self.buf[self.at..self.at + K]);
        self.at += K;
        b
    }
    #[inline]
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    #[inline]
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    #[inline]
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

/// Encode a sample into `buf` (exactly [`SAMPLE_LEN`] bytes).
pub fn encode_sample(s: &Sample, buf: &mut [u8; SAMPLE_LEN]) {
    let mut w = Writer { buf, at: 0 };
    w.put(s.seq.to_le_bytes());
    w.put(s.step.to_le_bytes());
    w.put(s.t_s.to_le_bytes());
    for v in &s.x {
        w.put(v.to_le_bytes());
    }
    w.put(s.n.to_le_bytes());
    w.put(s.flags.to_le_bytes());
    w.put(s.t_wake_ns.to_le_bytes());
    w.put(s.t_pub_ns.to_le_bytes());
    debug_assert_eq!(w.at, SAMPLE_LEN);
}

/// Decode a sample from a frame of [`SAMPLE_LEN`] bytes.
pub fn decode_sample(buf: &[u8; SAMPLE_LEN]) -> Sample {
    let mut r = Reader { buf, at: 0 };
    let seq = r.u64();
    let step = r.u64();
    let t_s = r.f64();
    let mut x = [0.0; MAX_N];
    for v in &mut x {
        *v = r.f64();
    }
    Sample {
        seq,
        step,
        t_s,
        x,
        n: r.u32(),
        flags: r.u32(),
        t_wake_ns: r.u64(),
        t_pub_ns: r.u64(),
        // The socket baseline carries the loop's fields, not `irl`'s plant integrators.
        cost: 0.0,
        moments: [0.0; kairos_core::integrate::MAX_MOMENTS],
    }
}

/// Encode a command into `buf` (exactly [`COMMAND_LEN`] bytes).
pub fn encode_command(c: &Command, buf: &mut [u8; COMMAND_LEN]) {
    let mut w = Writer { buf, at: 0 };
    w.put(c.seq.to_le_bytes());
    w.put(c.step.to_le_bytes());
    w.put(c.interval_steps.to_le_bytes());
    w.put(c.next_t_s.to_le_bytes());
    for v in &c.u {
        w.put(v.to_le_bytes());
    }
    w.put(c.m.to_le_bytes());
    w.put(c.refusal.to_le_bytes());
    w.put(c.t_sample_pub_ns.to_le_bytes());
    w.put(c.t_pub_ns.to_le_bytes());
    debug_assert_eq!(w.at, COMMAND_LEN);
}

/// Decode a command from a frame of [`COMMAND_LEN`] bytes.
pub fn decode_command(buf: &[u8; COMMAND_LEN]) -> Command {
    let mut r = Reader { buf, at: 0 };
    let seq = r.u64();
    let step = r.u64();
    let interval_steps = r.u64();
    let next_t_s = r.f64();
    let mut u = [0.0; MAX_M];
    for v in &mut u {
        *v = r.f64();
    }
    Command {
        seq,
        step,
        interval_steps,
        next_t_s,
        u,
        m: r.u32(),
        refusal: r.u32(),
        t_sample_pub_ns: r.u64(),
        t_pub_ns: r.u64(),
        wait: 0,
        flags: 0,
    }
}

/// The command the floors' controller forwards for a sample: no control law, just the
/// sample's identity and its publish time (latency is measured from there).
#[inline]
pub fn forward(s: &Sample, t_pub_ns: u64) -> Command {
    Command {
        seq: s.seq,
        step: s.step,
        interval_steps: 0,
        next_t_s: s.t_s,
        u: [0.0; MAX_M],
        m: 1,
        refusal: 0,
        t_sample_pub_ns: s.t_pub_ns,
        t_pub_ns,
        wait: 0,
        flags: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let mut s = Sample::zeroed();
        s.seq = 7;
        s.step = 350;
        s.t_s = 0.35;
        s.x[0] = 1.25;
        s.x[MAX_N - 1] = -3.5;
        s.n = 2;
        s.flags = 1;
        s.t_wake_ns = 123;
        s.t_pub_ns = u64::MAX - 1;
        let mut b = [0u8; SAMPLE_LEN];
        encode_sample(&s, &mut b);
        let d = decode_sample(&b);
        assert_eq!(
            (d.seq, d.step, d.t_s, d.x, d.n, d.flags),
            (s.seq, s.step, s.t_s, s.x, s.n, s.flags)
        );
        assert_eq!((d.t_wake_ns, d.t_pub_ns), (s.t_wake_ns, s.t_pub_ns));

        let mut c = forward(&s, 999);
        c.u[MAX_M - 1] = 0.5;
        c.refusal = 3;
        let mut b = [0u8; COMMAND_LEN];
        encode_command(&c, &mut b);
        let e = decode_command(&b);
        assert_eq!(
            (e.seq, e.step, e.interval_steps, e.next_t_s, e.u),
            (c.seq, c.step, 0, c.next_t_s, c.u)
        );
        assert_eq!((e.m, e.refusal, e.t_sample_pub_ns, e.t_pub_ns), (1, 3, s.t_pub_ns, 999));
    }
}
