//! Cost of the serial protocol per video frame: encoding one target frame
//! (what the sink does 30 times a second) and decoding it back (the
//! firmware's work, here on the host), plus the streaming decoder.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

use mimic::arm::protocol::{Decoder, Frame, Message, Pulses, MAX_WIRE};

fn target(seq: u16) -> Frame {
    Frame::new(seq, Message::Target(Pulses::from([1167, 1833])))
}

fn bench(c: &mut Criterion) {
    c.bench_function("protocol/encode_target", |b| {
        let mut buf = [0u8; MAX_WIRE];
        let mut seq = 0u16;
        b.iter(|| {
            seq = seq.wrapping_add(1);
            black_box(target(black_box(seq)).encode(&mut buf).unwrap_or(0))
        })
    });
    let wire = target(42).to_wire().unwrap_or_default();
    c.bench_function("protocol/decode_target", |b| {
        b.iter(|| black_box(Frame::decode(black_box(&wire[1..wire.len() - 1]))))
    });
    c.bench_function("protocol/stream_decode_target", |b| {
        let mut d = Decoder::new();
        b.iter(|| {
            let mut n = 0;
            d.feed(black_box(&wire), |r| n += usize::from(r.is_ok()));
            black_box(n)
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
