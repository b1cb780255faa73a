//! Integration tests of `mimic::engine::transport`: every scenario runs on every
//! transport, and the ipc transport is also exercised across processes.
//!
//! Child processes are this test binary itself, re-run with a filter on the
//! `child_process_helper` test and an environment variable naming its role.
//! Every test that could hang runs under a watchdog, and child processes are
//! killed and reaped when their guard drops.
//!
//! Each test uses its own iceoryx2 domain (file prefix), so tests running in
//! parallel — or a pipeline running on the same machine — do not see each
//! other's services or clean each other's nodes.

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use mimic::engine::transport::{
    census, cleanup_stale, remove_domain, service_name, Context, FramePublisher, FrameSample,
    FrameSubscriber, PortOptions, Publisher, Subscriber, Transport, TransportError,
};
use mimic::msg::{
    ArmPointMsg, CommandMsg, DetectionMsg, FrameHeader, Message, PathPointMsg, PixelFormat,
};

const CHILD_ROLE: &str = "MIMIC_TRANSPORT_CHILD";
const CHILD_DOMAIN: &str = "MIMIC_TRANSPORT_DOMAIN";

const VGA: (u32, u32) = (640, 480);
const VGA_LEN: usize = 640 * 480 * 3;
const LONG: Duration = Duration::from_secs(10);

// ------------------------------------------------------------------ helpers

/// Runs `f` on its own thread and fails the test if it takes longer than
/// `limit` (the thread is abandoned; the harness still ends).
fn watchdog<T: Send + 'static>(limit: Duration, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    let handle = thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(limit) {
        Ok(v) => v,
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("test did not finish within {limit:?}"),
        // The closure panicked: re-raise its panic.
        Err(mpsc::RecvTimeoutError::Disconnected) => match handle.join() {
            Err(payload) => std::panic::resume_unwind(payload),
            Ok(()) => unreachable!("closure ended without a result"),
        },
    }
}

/// A domain of this test in this process (short: it becomes a file prefix).
fn domain(test: &str) -> String {
    format!("t{}_{test}", std::process::id())
}

fn svc(test: &str, output: &str) -> String {
    service_name("test", test, output).expect("valid service name")
}

fn ctx(transport: Transport, test: &str) -> Context {
    Context::in_domain(transport, test, &domain(test))
        .unwrap_or_else(|e| panic!("{transport}: context: {e}"))
}

/// Runs `f` under a watchdog of `limit` once per transport, with the test
/// name `{prefix}_{transport}`; the name's domain files go after each run.
fn on_every_transport(
    limit: Duration,
    prefix: &'static str,
    f: impl Fn(Transport, &str) + Send + 'static,
) {
    watchdog(limit, move || {
        for t in Transport::ALL {
            let name = format!("{prefix}_{}", t.name().replace('-', "_"));
            let _files = DomainFiles::new(&name);
            f(t, &name);
        }
    });
}

/// `unwrap` of a transport's result that fails the test naming the
/// transport: `{t}: {error}`.
trait OrFail<T> {
    fn or_fail(self, t: Transport) -> T;
}

impl<T> OrFail<T> for Result<T, TransportError> {
    #[track_caller]
    fn or_fail(self, t: Transport) -> T {
        self.unwrap_or_else(|e| panic!("{t}: {e}"))
    }
}

/// A subscriber and then a publisher of `T` on `service`.
fn ports<T: Message>(
    c: &Context,
    service: &str,
    opts: &PortOptions,
) -> (Subscriber<T>, Publisher<T>) {
    let t = c.transport();
    let sub = c.subscriber::<T>(service, opts).or_fail(t);
    let publ = c.publisher::<T>(service, opts).or_fail(t);
    (sub, publ)
}

/// A frame subscriber and then a frame publisher (of frames up to
/// `max_len` bytes) on `service`.
fn frame_ports(
    c: &Context,
    service: &str,
    opts: &PortOptions,
    max_len: usize,
) -> (FrameSubscriber, FramePublisher) {
    let t = c.transport();
    let sub = c.frame_subscriber(service, opts).or_fail(t);
    let publ = c.frame_publisher(service, opts, max_len).or_fail(t);
    (sub, publ)
}

/// The next frame, which must arrive within `LONG`.
fn next_frame(sub: &mut FrameSubscriber, t: Transport) -> FrameSample {
    sub.recv_timeout(LONG).or_fail(t).expect("a frame")
}

fn header(seq: u64, (width, height): (u32, u32)) -> FrameHeader {
    FrameHeader {
        seq,
        capture_ns: mimic::msg::monotonic_ns(),
        frame: seq + 1000,
        t_ns: seq * 33_333_333,
        width,
        height,
        stride: width * 3,
        format: PixelFormat::BGR8,
    }
}

fn pattern(seq: u64, i: usize) -> u8 {
    ((i as u64)
        .wrapping_mul(31)
        .wrapping_add(seq.wrapping_mul(7))
        % 251) as u8
}

fn fill(buf: &mut [u8], seq: u64) {
    for (i, b) in buf.iter_mut().enumerate() {
        *b = pattern(seq, i);
    }
}

fn intact(buf: &[u8], seq: u64) -> bool {
    buf.iter().enumerate().all(|(i, b)| *b == pattern(seq, i))
}

fn detection(seq: u64) -> DetectionMsg {
    DetectionMsg {
        seq,
        capture_ns: 17 + seq,
        frame: seq + 1000,
        t_ns: seq * 33_333_333,
        x_px: 320.25 + seq as f64,
        y_px: 240.5,
        radius_px: 31.0,
        confidence: 0.875,
        detected: 1,
        kept: 1,
        source: DetectionMsg::SOURCE_SKIN,
        ..DetectionMsg::default()
    }
}

/// Where `ptr` lies in this process's memory map: the mapped file and the
/// offset in it. Two pointers with the same result address the same bytes
/// of the same shared-memory object, whatever their virtual addresses.
fn mapped_location(ptr: *const u8) -> Option<(String, u64)> {
    let addr = ptr as u64;
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    for line in maps.lines() {
        let mut fields = line.split_whitespace();
        let (range, _perms, offset) = (fields.next()?, fields.next()?, fields.next()?);
        let (_dev, _inode) = (fields.next()?, fields.next()?);
        let path = fields.next().unwrap_or("");
        let (lo, hi) = range.split_once('-')?;
        let (lo, hi) = (
            u64::from_str_radix(lo, 16).ok()?,
            u64::from_str_radix(hi, 16).ok()?,
        );
        if (lo..hi).contains(&addr) {
            let offset = u64::from_str_radix(offset, 16).ok()?;
            return Some((path.to_owned(), offset + (addr - lo)));
        }
    }
    None
}

/// Files of an iceoryx2 domain under `/dev/shm` and `/tmp/iceoryx2`.
fn domain_files(domain: &str) -> Vec<String> {
    fn walk(dir: &std::path::Path, needle: &str, out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, needle, out);
            } else if entry.file_name().to_string_lossy().contains(needle) {
                out.push(path.display().to_string());
            }
        }
    }
    let needle = format!("iox2_{domain}_");
    let mut out = Vec::new();
    walk(std::path::Path::new("/dev/shm"), &needle, &mut out);
    walk(std::path::Path::new("/tmp/iceoryx2"), &needle, &mut out);
    out
}

/// Removes a test domain's files when dropped (declare it before the
/// context, so it drops after the ports). iceoryx2 keeps one small file per
/// domain for good (its node counter, `…global_mgmt`), which would pile up
/// with a domain per test and process.
struct DomainFiles(String);

impl DomainFiles {
    fn new(test: &str) -> Self {
        DomainFiles(domain(test))
    }
}

impl Drop for DomainFiles {
    fn drop(&mut self) {
        for file in domain_files(&self.0) {
            let _ = std::fs::remove_file(file);
        }
    }
}

/// A child process running `child_process_helper` in `role`; killed and
/// reaped on drop so a failing test leaves neither orphans nor zombies.
struct ChildGuard(Option<Child>);

impl ChildGuard {
    fn spawn(role: &str, domain: &str) -> Self {
        let exe = std::env::current_exe().expect("test binary path");
        let child = Command::new(exe)
            .args([
                "child_process_helper",
                "--exact",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_ROLE, role)
            .env(CHILD_DOMAIN, domain)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn the child test process");
        ChildGuard(Some(child))
    }

    fn child(&mut self) -> &mut Child {
        self.0.as_mut().expect("child still owned")
    }

    /// Waits up to `limit` for the child to exit; returns its status and
    /// everything it wrote.
    fn finish(mut self, limit: Duration) -> (std::process::ExitStatus, String, String) {
        let mut child = self.0.take().expect("child still owned");
        let mut stdout = child.stdout.take().expect("piped stdout");
        let mut stderr = child.stderr.take().expect("piped stderr");
        let out = thread::spawn(move || {
            let mut s = String::new();
            let _ = stdout.read_to_string(&mut s);
            s
        });
        let err = thread::spawn(move || {
            let mut s = String::new();
            let _ = stderr.read_to_string(&mut s);
            s
        });
        let start = Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                break status;
            }
            if start.elapsed() > limit {
                let _ = child.kill();
                let _ = child.wait();
                panic!("child did not exit within {limit:?}");
            }
            thread::sleep(Duration::from_millis(20));
        };
        (
            status,
            out.join().unwrap_or_default(),
            err.join().unwrap_or_default(),
        )
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(child) = self.0.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

// --------------------------------------------------------- round trips

fn round_trip<T: Message>(ctx: &Context, service: &str, msgs: &[T]) {
    let t = ctx.transport();
    let opts = PortOptions::fifo(msgs.len().max(1));
    let (mut sub, mut publ) = ports::<T>(ctx, service, &opts);
    for m in msgs {
        publ.send(*m).unwrap_or_else(|e| panic!("{t}: send: {e}"));
    }
    for m in msgs {
        let got = sub.recv_timeout(LONG).or_fail(t);
        assert_eq!(got.as_ref(), Some(m), "{t}: {}", T::TYPE);
    }
    assert_eq!(sub.try_recv().ok().flatten(), None, "{t}: nothing more");
    assert_eq!(
        (sub.received(), sub.dropped()),
        (msgs.len() as u64, 0),
        "{t}"
    );
}

#[test]
fn every_message_type_round_trips_on_every_transport() {
    on_every_transport(Duration::from_secs(60), "rt", |t, name| {
        let c = ctx(t, name);
        round_trip(
            &c,
            &svc(name, "det"),
            &[detection(1), detection(2), DetectionMsg::default()],
        );
        round_trip(
            &c,
            &svc(name, "path"),
            &[PathPointMsg {
                seq: 9,
                capture_ns: 10,
                frame: 11,
                point_frame: 8,
                t_ns: 12,
                x_px: -1.5,
                y_px: 2.25,
                lag_frames: 3,
                valid: 1,
                ..PathPointMsg::default()
            }],
        );
        round_trip(
            &c,
            &svc(name, "arm"),
            &[ArmPointMsg {
                seq: 5,
                capture_ns: 6,
                frame: 7,
                point_frame: 4,
                x_m: 0.125,
                y_m: -0.0625,
                ..ArmPointMsg::default()
            }],
        );
        round_trip(
            &c,
            &svc(name, "cmd"),
            &[CommandMsg {
                seq: 1,
                capture_ns: 2,
                frame: 3,
                point_frame: 0,
                theta1_deg: 45.5,
                theta2_deg: -30.25,
                pulse_us: [1500, 2012],
                ..CommandMsg::default()
            }],
        );
        // A frame header with its pixels is its own test below; here
        // the header as a typed message.
        round_trip(&c, &svc(name, "hdr"), &[header(3, VGA)]);
    });
}

#[test]
fn a_vga_frame_arrives_intact_on_every_transport() {
    on_every_transport(Duration::from_secs(60), "vga", |t, name| {
        let c = ctx(t, name);
        let (mut sub, mut publ) =
            frame_ports(&c, &svc(name, "frames"), &PortOptions::latest(), VGA_LEN);
        for seq in 0..3 {
            let h = header(seq, VGA);
            let mut loan = publ.loan(h, VGA_LEN).or_fail(t);
            assert_eq!((loan.len(), *loan.header()), (VGA_LEN, h), "{t}");
            fill(loan.pixels_mut(), seq);
            publ.send(loan).or_fail(t);
            let frame = next_frame(&mut sub, t);
            assert_eq!(*frame.header(), h, "{t}");
            assert_eq!(frame.pixels().len(), VGA_LEN, "{t}");
            assert!(intact(frame.pixels(), seq), "{t}: pixels differ");
        }
        // Smaller frames through the same publisher, and the copy helper.
        let small = vec![7u8; 1000];
        publ.send_copy(header(3, (10, 10)), &small).or_fail(t);
        let frame = next_frame(&mut sub, t);
        assert_eq!(frame.pixels(), &small[..], "{t}");
        assert!(
            matches!(
                publ.loan(header(4, VGA), VGA_LEN + 1),
                Err(TransportError::FrameTooLarge { .. })
            ),
            "{t}: oversize loan must fail"
        );
        // An empty frame (the pipeline's end-of-stream marker).
        publ.send_copy(header(5, (0, 0)), &[])
            .unwrap_or_else(|e| panic!("{t}: empty frame: {e}"));
        let frame = next_frame(&mut sub, t);
        assert_eq!((frame.header().seq, frame.pixels().len()), (5, 0), "{t}");
    });
}

// ---------------------------------------------------------- queue policy

#[test]
fn latest_keeps_only_the_newest_frame_and_counts_the_rest() {
    on_every_transport(Duration::from_secs(60), "lat", |t, name| {
        let c = ctx(t, name);
        let (mut sub, mut publ) =
            frame_ports(&c, &svc(name, "frames"), &PortOptions::latest(), VGA_LEN);
        // The subscriber is busy elsewhere while 100 frames go out.
        for seq in 0..100 {
            let mut loan = publ.loan(header(seq, VGA), VGA_LEN).or_fail(t);
            loan.pixels_mut()[..8].copy_from_slice(&seq.to_le_bytes());
            publ.send(loan)
                .unwrap_or_else(|e| panic!("{t}: send {seq}: {e}"));
        }
        let frame = next_frame(&mut sub, t);
        assert_eq!(frame.header().seq, 99, "{t}: the newest frame");
        assert_eq!(&frame.pixels()[..8], &99u64.to_le_bytes(), "{t}");
        drop(frame);
        assert!(sub.try_recv().or_fail(t).is_none(), "{t}: nothing older");
        assert_eq!((sub.received(), sub.dropped()), (1, 99), "{t}");
    });
}

#[test]
fn latest_with_a_slow_subscriber_thread_sees_only_newer_frames() {
    on_every_transport(Duration::from_secs(60), "slow", |t, name| {
        let c = ctx(t, name);
        let (mut sub, mut publ) =
            frame_ports(&c, &svc(name, "frames"), &PortOptions::latest(), 4096);
        let (done_tx, done_rx) = mpsc::channel::<()>();
        // Ports are Send: the subscriber moves into its own thread.
        let reader = thread::spawn(move || {
            let mut seen = Vec::new();
            loop {
                match sub.recv_timeout(Duration::from_millis(20)) {
                    Ok(Some(f)) => {
                        seen.push(f.header().seq);
                        thread::sleep(Duration::from_millis(3)); // a slow stage
                    }
                    Ok(None) if done_rx.try_recv().is_ok() => break,
                    Ok(None) => {}
                    Err(e) => panic!("receive: {e}"),
                }
            }
            (seen, sub.received(), sub.dropped())
        });
        for seq in 0..200 {
            publ.send_copy(header(seq, (32, 32)), &[seq as u8; 4096])
                .or_fail(t);
            thread::sleep(Duration::from_micros(300));
        }
        let _ = done_tx.send(());
        let (seen, received, dropped) = reader
            .join()
            .unwrap_or_else(|_| panic!("{t}: reader panicked"));
        assert!(
            seen.windows(2).all(|w| w[0] < w[1]),
            "{t}: frames only move forward"
        );
        assert_eq!(seen.last(), Some(&199), "{t}: the last frame is the newest");
        assert_eq!(
            received + dropped,
            200,
            "{t}: every frame received or counted as dropped"
        );
        assert!(dropped > 0, "{t}: the slow reader skipped frames");
    });
}

#[test]
fn fifo_loses_nothing_on_every_transport() {
    on_every_transport(Duration::from_secs(120), "fifo", |t, name| {
        let c = ctx(t, name);
        let opts = PortOptions::fifo(4);
        let frames_svc = svc(name, "frames");
        let det_svc = svc(name, "det");
        let mut frames = c.frame_subscriber(&frames_svc, &opts).or_fail(t);
        let mut dets = c.subscriber::<DetectionMsg>(&det_svc, &opts).or_fail(t);
        let mut fpub = c.frame_publisher(&frames_svc, &opts, VGA_LEN).or_fail(t);
        let mut dpub = c.publisher::<DetectionMsg>(&det_svc, &opts).or_fail(t);
        // The start-up barrier: every input connected before data flows.
        assert!(frames.connect(LONG).or_fail(t), "{t}");
        assert!(dets.connect(LONG).or_fail(t), "{t}");
        assert!(
            dpub.wait_for_subscribers(1, LONG) && fpub.wait_for_subscribers(1, LONG),
            "{t}"
        );
        const N: u64 = 60;
        // The producer is much faster than the consumer and must wait.
        let producer = thread::spawn(move || -> Result<_, TransportError> {
            for seq in 0..N {
                let mut loan = fpub.loan(header(seq, VGA), VGA_LEN)?;
                fill(loan.pixels_mut(), seq);
                fpub.send(loan)?;
                for k in 0..5 {
                    dpub.send(detection(seq * 5 + k))?;
                }
            }
            Ok((fpub, dpub))
        });
        for seq in 0..N {
            let f = next_frame(&mut frames, t);
            assert_eq!(f.header().seq, seq, "{t}: in order");
            assert!(intact(f.pixels(), seq), "{t}: pixels of {seq}");
            drop(f);
            for k in 0..5 {
                let d = dets.recv_timeout(LONG).or_fail(t).expect("a detection");
                assert_eq!(d, detection(seq * 5 + k), "{t}");
            }
            if seq % 8 == 0 {
                thread::sleep(Duration::from_millis(5));
            }
        }
        let (fpub, dpub) = producer
            .join()
            .unwrap_or_else(|_| panic!("{t}: producer panicked"))
            .or_fail(t);
        assert_eq!((fpub.undelivered(), dpub.undelivered()), (0, 0), "{t}");
        assert_eq!((frames.received(), frames.dropped()), (N, 0), "{t}");
        assert_eq!((dets.received(), dets.dropped()), (5 * N, 0), "{t}");
    });
}

#[test]
fn fifo_send_fails_after_its_timeout_when_nobody_reads() {
    on_every_transport(Duration::from_secs(60), "fto", |t, name| {
        let c = ctx(t, name);
        let opts = PortOptions::fifo(2).with_fifo_timeout(Some(Duration::from_millis(200)));
        let (mut sub, mut publ) = ports::<DetectionMsg>(&c, &svc(name, "det"), &opts);
        // Until it is connected iceoryx2 would not wait for this subscriber.
        assert!(sub.connect(LONG).or_fail(t), "{t}: connected");
        publ.send(detection(0)).or_fail(t);
        publ.send(detection(1)).or_fail(t);
        let start = Instant::now();
        let third = publ.send(detection(2));
        assert!(
            matches!(third, Err(TransportError::FifoTimeout { .. })),
            "{t}: {third:?}"
        );
        assert!(
            start.elapsed() >= Duration::from_millis(150),
            "{t}: it waited first"
        );
        // The two that fitted are there, and the lost one is counted.
        assert_eq!(sub.try_recv().ok().flatten(), Some(detection(0)), "{t}");
        assert_eq!(sub.try_recv().ok().flatten(), Some(detection(1)), "{t}");
        publ.send(detection(3)).or_fail(t);
        assert_eq!(
            sub.recv_timeout(LONG).ok().flatten(),
            Some(detection(3)),
            "{t}"
        );
        assert_eq!(sub.dropped(), 1, "{t}");
    });
}

#[test]
fn ports_of_different_contexts_and_threads_connect() {
    on_every_transport(Duration::from_secs(60), "ctx", |t, name| {
        let service = svc(name, "det");
        let opts = PortOptions::fifo(8);
        // Each stage thread makes its own context, as the engine does,
        // and reports ready once connected (the start-up barrier).
        let (svc2, name2) = (service.clone(), name.to_owned());
        let (ready_tx, ready_rx) = mpsc::channel();
        let consumer = thread::spawn(move || -> Result<Vec<u64>, TransportError> {
            let c = Context::in_domain(t, "consumer", &domain(&name2))?;
            let mut sub = c.subscriber::<DetectionMsg>(&svc2, &opts)?;
            assert!(sub.connect(LONG)?, "{t}: a publisher appeared");
            let _ = ready_tx.send(());
            let mut seqs = Vec::new();
            while seqs.len() < 20 {
                match sub.recv_timeout(LONG)? {
                    Some(m) => seqs.push(m.seq),
                    None => break,
                }
            }
            Ok(seqs)
        });
        let c = Context::in_domain(t, "producer", &domain(name)).or_fail(t);
        let mut publ = c.publisher::<DetectionMsg>(&service, &opts).or_fail(t);
        assert!(
            publ.wait_for_subscribers(1, LONG),
            "{t}: the consumer subscribed"
        );
        ready_rx.recv_timeout(LONG).expect("the consumer is ready");
        for seq in 0..20 {
            publ.send(detection(seq)).or_fail(t);
        }
        let seqs = consumer
            .join()
            .unwrap_or_else(|_| panic!("{t}: consumer panicked"))
            .or_fail(t);
        assert_eq!(seqs, (0..20).collect::<Vec<_>>(), "{t}");
    });
}

// -------------------------------------------------------------- contracts

#[test]
fn mismatched_types_policies_and_second_publishers_are_refused() {
    on_every_transport(Duration::from_secs(60), "bad", |t, name| {
        let c = ctx(t, name);
        let service = svc(name, "det");
        let _publ = c
            .publisher::<DetectionMsg>(&service, &PortOptions::latest())
            .or_fail(t);
        let wrong_type = c.subscriber::<CommandMsg>(&service, &PortOptions::latest());
        assert!(
            matches!(wrong_type, Err(TransportError::TypeMismatch { .. })),
            "{t}: {wrong_type:?}"
        );
        let wrong_policy = c.subscriber::<DetectionMsg>(&service, &PortOptions::fifo(4));
        assert!(
            matches!(wrong_policy, Err(TransportError::PolicyMismatch { .. })),
            "{t}: {wrong_policy:?}"
        );
        let second = c.publisher::<DetectionMsg>(&service, &PortOptions::latest());
        assert!(
            matches!(second, Err(TransportError::PublisherExists { .. })),
            "{t}: {second:?}"
        );
        let frames = c.frame_subscriber(&service, &PortOptions::latest());
        assert!(
            matches!(frames, Err(TransportError::TypeMismatch { .. })),
            "{t}: {frames:?}"
        );
        let bad = c.subscriber::<DetectionMsg>(&service, &PortOptions::fifo(0));
        assert!(
            matches!(bad, Err(TransportError::InvalidOptions { .. })),
            "{t}: {bad:?}"
        );
    });
}

// -------------------------------------------------------------- zero copy

#[test]
fn zero_copy_in_process_subscribers_read_the_publishers_buffer() {
    on_every_transport(Duration::from_secs(60), "zc", |t, name| {
        let c = ctx(t, name);
        let (mut sub, mut publ) =
            frame_ports(&c, &svc(name, "frames"), &PortOptions::latest(), VGA_LEN);
        for seq in 0..20 {
            let mut loan = publ.loan(header(seq, VGA), VGA_LEN).or_fail(t);
            fill(loan.pixels_mut(), seq);
            let written = loan.pixels_mut().as_ptr();
            let written_at = mapped_location(written);
            publ.send(loan).or_fail(t);
            let frame = next_frame(&mut sub, t);
            let read = frame.pixels().as_ptr();
            assert!(intact(frame.pixels(), seq), "{t}");
            match t {
                // The subscriber maps the publisher's segment itself: the
                // address may differ, the bytes are the same file's.
                Transport::Ipc => {
                    let (file, offset) =
                        mapped_location(read).expect("the sample lies in a mapping");
                    assert!(
                        file.starts_with("/dev/shm/iox2_"),
                        "{t}: {file} is iceoryx2 shared memory"
                    );
                    assert_eq!(
                        Some((file, offset)),
                        written_at,
                        "{t}: same shared-memory bytes"
                    );
                }
                Transport::Local | Transport::Crossbeam => {
                    assert_eq!(read, written, "{t}: the subscriber reads the loaned buffer")
                }
                Transport::CrossbeamCopy => {
                    assert_ne!(read, written, "{t}: a copy, as designed")
                }
            }
        }
        let expected_copies = if t.zero_copy_frames() { 0 } else { 20 };
        assert_eq!(
            publ.copies(),
            expected_copies,
            "{t}: pixel copies made by the transport"
        );
    });
}

// ---------------------------------------------------------- cross process

const CROSS_FRAMES: u64 = 12;

fn cross_services(test: &str) -> (String, String, String) {
    (svc(test, "frames"), svc(test, "det"), svc(test, "reply"))
}

/// Child role "publish": publishes frames and detections over ipc once the
/// parent says go (reply 0), reports where in shared memory it wrote each
/// frame, and waits for the parent's "done" (reply `CROSS_FRAMES`) before
/// exiting.
fn child_publish(domain: &str) -> Result<(), TransportError> {
    let (frames_svc, det_svc, reply_svc) = cross_services("cross");
    let c = Context::in_domain(Transport::Ipc, "child", domain)?;
    let opts = PortOptions::fifo(4);
    let mut reply = c.subscriber::<CommandMsg>(&reply_svc, &PortOptions::latest())?;
    let mut frames = c.frame_publisher(&frames_svc, &opts, VGA_LEN)?;
    let mut dets = c.publisher::<DetectionMsg>(&det_svc, &opts)?;
    match reply.recv_timeout(Duration::from_secs(30))? {
        Some(m) if m.seq == 0 => {}
        other => panic!("child: expected go, got {other:?}"),
    }
    for seq in 0..CROSS_FRAMES {
        let mut loan = frames.loan(header(seq, VGA), VGA_LEN)?;
        fill(loan.pixels_mut(), seq);
        if let Some((file, offset)) = mapped_location(loan.pixels_mut().as_ptr()) {
            println!("LOAN {seq} {file} {offset}");
        }
        frames.send(loan)?;
        dets.send(detection(seq))?;
    }
    match reply.recv_timeout(Duration::from_secs(30))? {
        Some(m) if m.seq == CROSS_FRAMES => Ok(()),
        other => panic!("child: unexpected reply {other:?}"),
    }
}

/// Child role "linger": creates a node with ports and waits to be killed.
fn child_linger(domain: &str) -> Result<(), TransportError> {
    let c = Context::in_domain(Transport::Ipc, "linger", domain)?;
    let service = svc("stale", "frames");
    let _publ = c.frame_publisher(&service, &PortOptions::latest(), 4096)?;
    let _sub = c.frame_subscriber(&service, &PortOptions::latest())?;
    println!("READY");
    thread::sleep(Duration::from_secs(120));
    Ok(())
}

/// Not a test of its own: the entry point of child processes (does nothing
/// unless started by one of the tests below).
#[test]
fn child_process_helper() {
    let Ok(role) = std::env::var(CHILD_ROLE) else {
        return;
    };
    let domain = std::env::var(CHILD_DOMAIN).expect("domain variable");
    let result = match role.as_str() {
        "publish" => child_publish(&domain),
        "linger" => child_linger(&domain),
        other => panic!("unknown child role {other:?}"),
    };
    if let Err(e) = result {
        panic!("child {role}: {e}");
    }
}

fn receive_cross(frames: &mut FrameSubscriber, seq: u64) -> (String, u64) {
    let f = frames
        .recv_timeout(LONG)
        .expect("receive")
        .unwrap_or_else(|| panic!("frame {seq} did not arrive"));
    assert_eq!(f.header().seq, seq);
    assert!(intact(f.pixels(), seq), "pixels of frame {seq}");
    mapped_location(f.pixels().as_ptr()).expect("the sample lies in a mapping")
}

#[test]
fn ipc_across_processes_is_intact_and_zero_copy() {
    watchdog(Duration::from_secs(90), || {
        let _files = DomainFiles::new("cross");
        let dom = domain("cross");
        let (frames_svc, det_svc, reply_svc) = cross_services("cross");
        let c = Context::in_domain(Transport::Ipc, "parent", &dom).expect("context");
        let opts = PortOptions::fifo(4);
        let mut frames = c
            .frame_subscriber(&frames_svc, &opts)
            .expect("frame subscriber");
        let mut dets = c
            .subscriber::<DetectionMsg>(&det_svc, &opts)
            .expect("subscriber");
        let mut reply = c
            .publisher::<CommandMsg>(&reply_svc, &PortOptions::latest())
            .expect("publisher");

        let child = ChildGuard::spawn("publish", &dom);
        // Start-up barrier: connect to the child's publishers, then say go.
        assert!(
            frames.connect(LONG).expect("connect"),
            "the child's frame publisher appeared"
        );
        assert!(
            dets.connect(LONG).expect("connect"),
            "the child's detection publisher appeared"
        );
        assert!(
            reply.wait_for_subscribers(1, LONG),
            "the child subscribed to replies"
        );
        reply.send(CommandMsg::default()).expect("go");
        let mut read_at = Vec::new();
        for seq in 0..CROSS_FRAMES {
            read_at.push(receive_cross(&mut frames, seq));
            let d = dets
                .recv_timeout(LONG)
                .expect("receive")
                .expect("a detection");
            assert_eq!(d, detection(seq));
        }
        reply
            .send(CommandMsg {
                seq: CROSS_FRAMES,
                ..CommandMsg::default()
            })
            .expect("reply");
        let (status, stdout, stderr) = child.finish(Duration::from_secs(30));
        assert!(
            status.success(),
            "child failed: {status}\n{stdout}\n{stderr}"
        );
        assert_eq!((frames.dropped(), dets.dropped()), (0, 0));

        // The child wrote each frame at (file, offset); we read it there.
        let written_at: Vec<(String, u64)> = stdout
            .lines()
            .filter_map(|l| l.find("LOAN ").map(|i| &l[i + 5..]))
            .map(|l| {
                let mut f = l.split(' ');
                let _seq = f.next();
                let file = f.next().unwrap_or_default().to_owned();
                let offset = f.next().and_then(|o| o.parse().ok()).unwrap_or(u64::MAX);
                (file, offset)
            })
            .collect();
        assert_eq!(
            written_at.len(),
            CROSS_FRAMES as usize,
            "child output:\n{stdout}"
        );
        for (seq, (w, r)) in written_at.iter().zip(&read_at).enumerate() {
            assert!(
                w.0.starts_with(&format!("/dev/shm/iox2_{dom}_")),
                "frame {seq}: {w:?}"
            );
            assert_eq!(w, r, "frame {seq}: read from the bytes the child wrote");
        }
        // The configuration is set in code: iceoryx2 never went looking for
        // a config file (and so never warned about it).
        assert!(
            !stderr.contains("config"),
            "child stderr mentions the config:\n{stderr}"
        );
    });
}

// ---------------------------------------------------------- stale cleanup

#[test]
fn cleanup_removes_what_a_killed_process_left_behind() {
    watchdog(Duration::from_secs(60), || {
        let _files = DomainFiles::new("stale");
        let dom = domain("stale");
        let mut child = ChildGuard::spawn("linger", &dom);
        let stdout = child.child().stdout.take().expect("piped stdout");
        let mut lines = BufReader::new(stdout).lines();
        let ready = lines.find(|l| l.as_deref().map(|l| l.contains("READY")).unwrap_or(true));
        assert!(matches!(ready, Some(Ok(_))), "the child came up: {ready:?}");

        assert_eq!(
            census(&dom).expect("census").alive,
            1,
            "the child's node is alive"
        );
        assert!(
            !domain_files(&dom).is_empty(),
            "the child created shared memory"
        );

        // SIGKILL: no destructor runs, everything stays behind. (Reaped
        // before the census, as a supervisor would; with iceoryx2 0.10 an
        // exited but unreaped child already counts as dead.)
        let pid = child.child().id();
        child.child().kill().expect("kill");
        child.child().wait().expect("reap");
        let before = census(&dom).expect("census");
        assert_eq!(
            (before.alive, before.dead),
            (0, 1),
            "pid {pid} is dead, its node stale"
        );
        assert!(!domain_files(&dom).is_empty(), "its files are still there");

        let report = cleanup_stale(&dom).expect("cleanup");
        assert_eq!(
            (report.dead, report.cleaned, report.failed),
            (1, 1, 0),
            "{report:?}"
        );
        assert_eq!(
            census(&dom).expect("census"),
            Default::default(),
            "no node left"
        );
        // All that may remain is iceoryx2's per-domain node counter.
        let left: Vec<_> = domain_files(&dom)
            .into_iter()
            .filter(|f| !f.ends_with(".global_mgmt"))
            .collect();
        assert!(left.is_empty(), "files left behind: {left:#?}");
        // Cleaning a clean domain is a no-op.
        assert_eq!(cleanup_stale(&dom).expect("cleanup"), Default::default());
        // And the domain itself can go: nothing at all remains.
        assert_eq!(remove_domain(&dom).ok(), Some(true));
        assert_eq!(domain_files(&dom), Vec::<String>::new());
    });
}
