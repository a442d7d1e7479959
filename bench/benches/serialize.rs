//! The Unix-socket loop's serializer (`kairos_bench::codec`): what each hop of `uds` does in
//! user space beside the two copies through the kernel — the loop's payloads to little-endian
//! frames and back, and the controller's whole forward (decode sample, forward, encode command).
//!
//! `cargo bench -p kairos-bench --bench serialize`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use kairos_bench::codec::{self, COMMAND_LEN, SAMPLE_LEN};
use kairos_link::payload::Sample;

fn sample() -> Sample {
    let mut s = Sample::zeroed();
    s.seq = 12_345;
    s.step = 617_250;
    s.t_s = 617.25;
    s.x[0] = 0.125;
    s.x[1] = -0.5;
    s.n = 2;
    s.t_wake_ns = 1_000_000_000;
    s.t_pub_ns = 1_000_004_000;
    s
}

fn serialize(c: &mut Criterion) {
    let s = sample();
    let mut sbuf = [0u8; SAMPLE_LEN];
    c.bench_function(&format!("uds encode sample ({SAMPLE_LEN} B)"), |b| {
        b.iter(|| codec::encode_sample(black_box(&s), black_box(&mut sbuf)))
    });
    codec::encode_sample(&s, &mut sbuf);
    c.bench_function(&format!("uds decode sample ({SAMPLE_LEN} B)"), |b| {
        b.iter(|| black_box(codec::decode_sample(black_box(&sbuf))))
    });
    let cmd = codec::forward(&s, 1_000_006_000);
    let mut cbuf = [0u8; COMMAND_LEN];
    c.bench_function(&format!("uds encode command ({COMMAND_LEN} B)"), |b| {
        b.iter(|| codec::encode_command(black_box(&cmd), black_box(&mut cbuf)))
    });
    codec::encode_command(&cmd, &mut cbuf);
    c.bench_function(&format!("uds decode command ({COMMAND_LEN} B)"), |b| {
        b.iter(|| black_box(codec::decode_command(black_box(&cbuf))))
    });
    // The controller's user-space work per sample in the socket loop.
    c.bench_function("uds controller forward (decode sample, encode command)", |b| {
        b.iter(|| {
            let s = codec::decode_sample(black_box(&sbuf));
            codec::encode_command(&codec::forward(&s, 1), black_box(&mut cbuf));
        })
    });
}

criterion_group!(benches, serialize);
criterion_main!(benches);
