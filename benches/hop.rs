//! The cost of one hop through `mimic::engine::transport`: publish in one thread,
//! receive in another.
//!
//! Measured as a ping-pong between the bench thread and an echo thread and
//! reported as half the round trip. Each hop is what a stage pays per frame:
//! loan a buffer, set the header and a marker byte, send, wake the receiver,
//! receive, read the header and the marker. The pixels themselves are not
//! written (a source writes them anyway, whatever the transport), so for the
//! zero-copy transports the time should not depend on the frame size, and for
//! `crossbeam_copy` it is dominated by the copy the transport makes.
//!
//! Variants: `ipc_event` (iceoryx2 shared memory, receiver asleep on the
//! event listener), `ipc_poll` (same, receiver spinning on `try_recv`),
//! `local_event` (iceoryx2 in-process), `crossbeam_arc` (pooled `Arc`
//! buffers), `crossbeam_copy` (a copy per hop). Payloads: 8 B, 4 KiB,
//! 640×480×3, 1920×1080×3; plus a typed `DetectionMsg`.
//!
//! `cargo bench --bench hop`; medians are in
//! `target/criterion/<group>/<variant>/new/estimates.json`.

use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use criterion::measurement::WallTime;
use criterion::{criterion_group, criterion_main, BenchmarkGroup, Criterion, Throughput};
use mimic::engine::transport::{
    service_name, Context, FramePublisher, FrameSubscriber, PortOptions, Publisher, Subscriber,
    Transport, TransportError,
};
use mimic::msg::{DetectionMsg, FrameHeader, PixelFormat};

/// Separate from the default domain, so a running pipeline is not disturbed.
const DOMAIN: &str = "mimic-bench";
const WAIT: Duration = Duration::from_secs(5);

#[derive(Clone, Copy)]
enum Wake {
    /// Sleep in `recv_timeout` until notified.
    Event,
    /// Spin on `try_recv`.
    Poll,
}

#[derive(Clone, Copy)]
struct Variant {
    label: &'static str,
    transport: Transport,
    wake: Wake,
}

const VARIANTS: [Variant; 5] = [
    Variant {
        label: "ipc_event",
        transport: Transport::Ipc,
        wake: Wake::Event,
    },
    Variant {
        label: "ipc_poll",
        transport: Transport::Ipc,
        wake: Wake::Poll,
    },
    Variant {
        label: "local_event",
        transport: Transport::Local,
        wake: Wake::Event,
    },
    Variant {
        label: "crossbeam_arc",
        transport: Transport::Crossbeam,
        wake: Wake::Event,
    },
    Variant {
        label: "crossbeam_copy",
        transport: Transport::CrossbeamCopy,
        wake: Wake::Event,
    },
];

const PAYLOADS: [(&str, usize); 4] = [
    ("8B", 8),
    ("4KiB", 4096),
    ("640x480x3", 640 * 480 * 3),
    ("1920x1080x3", 1920 * 1080 * 3),
];

fn opts() -> PortOptions {
    // One subscriber per direction keeps the shared-memory segments small.
    PortOptions::latest().with_max_subscribers(1)
}

fn header(seq: u64, len: usize) -> FrameHeader {
    FrameHeader {
        seq,
        stride: len as u32,
        height: 1,
        width: len as u32,
        format: PixelFormat::GRAY8,
        ..FrameHeader::default()
    }
}

fn recv_frame(
    sub: &mut FrameSubscriber,
    wake: Wake,
    stop: &AtomicBool,
) -> Result<Option<(u64, u8)>, TransportError> {
    loop {
        let sample = match wake {
            Wake::Event => sub.recv_timeout(Duration::from_millis(50))?,
            Wake::Poll => sub.try_recv()?,
        };
        if let Some(s) = sample {
            return Ok(Some((s.header().seq, s.pixels()[0])));
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if let Wake::Poll = wake {
            std::hint::spin_loop();
        }
    }
}

fn send_frame(publ: &mut FramePublisher, seq: u64, len: usize) -> Result<(), TransportError> {
    let mut loan = publ.loan(header(seq, len), len)?;
    loan.pixels_mut()[0] = seq as u8;
    publ.send(loan)
}

/// The other end of a ping-pong: echoes every frame back, same size.
struct Echo {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Echo {
    /// Runs `echo` in a thread of its own; it gets the flag that
    /// [`stop`](Self::stop) sets and should return soon after.
    fn spawn(echo: impl FnOnce(Arc<AtomicBool>) + Send + 'static) -> Echo {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        Echo {
            stop,
            thread: Some(thread::spawn(move || echo(flag))),
        }
    }

    fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The services of one ping-pong: `(ping, pong)`.
fn ping_pong_names(v: Variant, what: &str) -> Result<(String, String), TransportError> {
    let node = format!("{}-{what}", v.label);
    Ok((
        service_name("bench", &node, "ping")?,
        service_name("bench", &node, "pong")?,
    ))
}

struct Ends {
    ping: FramePublisher,
    pong: FrameSubscriber,
}

fn frame_pair(v: Variant, payload: &str, len: usize) -> Result<(Ends, Echo), TransportError> {
    let ctx = Context::in_domain(v.transport, "bench", DOMAIN)?;
    let (ping_name, pong_name) = ping_pong_names(v, payload)?;
    let mut ping_sub = ctx.frame_subscriber(&ping_name, &opts())?;
    let mut pong_pub = ctx.frame_publisher(&pong_name, &opts(), len)?;
    let mut pong = ctx.frame_subscriber(&pong_name, &opts())?;
    let ping = ctx.frame_publisher(&ping_name, &opts(), len)?;
    ping_sub.connect(WAIT)?;
    pong.connect(WAIT)?;
    let wake = v.wake;
    let echo = Echo::spawn(move |stop| {
        while let Ok(Some((seq, _))) = recv_frame(&mut ping_sub, wake, &stop) {
            if send_frame(&mut pong_pub, seq, len).is_err() {
                break;
            }
        }
    });
    Ok((Ends { ping, pong }, echo))
}

/// Benchmarks `round_trip(seq)` for seq = 1, 2, 3, … (continuing across
/// criterion's batches) as `label`, reporting half of each round trip.
fn bench_round_trips(
    group: &mut BenchmarkGroup<'_, WallTime>,
    label: &str,
    mut round_trip: impl FnMut(u64),
) {
    let mut seq = 0u64;
    group.bench_function(label, |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                seq += 1;
                round_trip(seq);
            }
            start.elapsed() / 2
        })
    });
}

fn bench_frames(c: &mut Criterion) {
    for (payload, len) in PAYLOADS {
        let mut group = c.benchmark_group(format!("hop/{payload}"));
        group.throughput(Throughput::Bytes(len as u64));
        group.warm_up_time(Duration::from_millis(500));
        if len > 1 << 20 {
            group
                .sample_size(10)
                .measurement_time(Duration::from_secs(2));
        } else {
            group
                .sample_size(20)
                .measurement_time(Duration::from_millis(1500));
        }
        for v in VARIANTS {
            let (mut ends, echo) = match frame_pair(v, payload, len) {
                Ok(pair) => pair,
                Err(e) => {
                    eprintln!("hop/{payload}/{}: setup failed: {e}", v.label);
                    continue;
                }
            };
            let never = AtomicBool::new(false);
            bench_round_trips(&mut group, v.label, |seq| {
                if let Err(e) = send_frame(&mut ends.ping, seq, len) {
                    panic!("send: {e}");
                }
                match recv_frame(&mut ends.pong, v.wake, &never) {
                    Ok(Some((back, marker))) => {
                        debug_assert_eq!((back, marker), (seq, seq as u8));
                        black_box(marker);
                    }
                    other => panic!("echo lost: {other:?}"),
                }
            });
            echo.stop();
        }
        group.finish();
    }
}

fn msg_pair(
    v: Variant,
) -> Result<(Publisher<DetectionMsg>, Subscriber<DetectionMsg>, Echo), TransportError> {
    let ctx = Context::in_domain(v.transport, "bench", DOMAIN)?;
    let (ping_name, pong_name) = ping_pong_names(v, "msg")?;
    let mut ping_sub = ctx.subscriber::<DetectionMsg>(&ping_name, &opts())?;
    let mut pong_pub = ctx.publisher::<DetectionMsg>(&pong_name, &opts())?;
    let mut pong = ctx.subscriber::<DetectionMsg>(&pong_name, &opts())?;
    let ping = ctx.publisher::<DetectionMsg>(&ping_name, &opts())?;
    ping_sub.connect(WAIT)?;
    pong.connect(WAIT)?;
    let wake = v.wake;
    let echo = Echo::spawn(move |stop| {
        while !stop.load(Ordering::Relaxed) {
            let msg = match wake {
                Wake::Event => ping_sub.recv_timeout(Duration::from_millis(50)),
                Wake::Poll => ping_sub.try_recv(),
            };
            match msg {
                Ok(Some(m)) => {
                    if pong_pub.send(m).is_err() {
                        break;
                    }
                }
                Ok(None) => std::hint::spin_loop(),
                Err(_) => break,
            }
        }
    });
    Ok((ping, pong, echo))
}

fn bench_messages(c: &mut Criterion) {
    let mut group = c.benchmark_group("hop/DetectionMsg");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_millis(1500));
    // Messages are copied by value on every transport; the copy variant is
    // the same as the Arc one here.
    for v in VARIANTS
        .iter()
        .copied()
        .filter(|v| v.transport != Transport::CrossbeamCopy)
    {
        let (mut ping, mut pong, echo) = match msg_pair(v) {
            Ok(pair) => pair,
            Err(e) => {
                eprintln!("hop/DetectionMsg/{}: setup failed: {e}", v.label);
                continue;
            }
        };
        bench_round_trips(&mut group, v.label, |seq| {
            if let Err(e) = ping.send(DetectionMsg {
                seq,
                ..DetectionMsg::default()
            }) {
                panic!("send: {e}");
            }
            let back = loop {
                let m = match v.wake {
                    Wake::Event => pong.recv_timeout(WAIT),
                    Wake::Poll => pong.try_recv(),
                };
                match m {
                    Ok(Some(m)) => break m,
                    Ok(None) if matches!(v.wake, Wake::Poll) => std::hint::spin_loop(),
                    other => panic!("echo lost: {other:?}"),
                }
            };
            black_box(back.seq);
        });
        echo.stop();
    }
    group.finish();
}

criterion_group! {
    name = benches;
    // Fewer bootstrap resamples than the default 100 000: the analysis
    // otherwise takes longer than the measurement on this 2-core machine.
    config = Criterion::default().nresamples(10_000);
    targets = bench_frames, bench_messages
}
criterion_main!(benches);
