//! The protocol's shared test vectors (`firmware/test/vectors.txt`) through
//! both implementations: the Rust codec here, and the firmware's C parser
//! compiled for the host (`make -C firmware host-build`), which gets the very
//! same file. Both build every frame from its description, compare the bytes,
//! decode them back, and reject every single-byte corruption and every
//! truncation.
//!
//! The C side needs `make` and a C compiler; without them those tests print
//! why and pass (under `CI=true` they fail), and a C build that fails fails
//! them with the compiler's message (`firmware/build.rs`).

#[path = "firmware/build.rs"]
mod build;
mod common;

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use build::{firmware_dir, Target};
use common::Child;

use mimic::arm::protocol::{
    cobs_decode, cobs_encode, crc32, Config, Decoder, FirmwareVersion, Frame, HelloReply, Message,
    Outcome, PerJoint, PulseRange, Pulses, Status, StatusFlags, MAX_PAYLOAD,
};

/// The longest one run of a host-side C test may take (they take
/// milliseconds); a hang fails the test with the program's output.
const C_TEST_TIMEOUT: Duration = Duration::from_secs(60);

fn vectors_path() -> PathBuf {
    firmware_dir().join("test/vectors.txt")
}

fn hex(s: &str) -> Vec<u8> {
    if s.trim() == "-" {
        return Vec::new();
    }
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap_or_else(|e| panic!("bad hex {b:?}: {e}")))
        .collect()
}

struct Vector {
    name: String,
    frame: Frame,
    payload: Vec<u8>,
    wire: Vec<u8>,
}

/// Builds a frame from a vector's description, e.g.
/// `TARGET seq=3 us=1500,1500`.
fn describe(tokens: &[&str]) -> Frame {
    let kind = tokens[0];
    let field = |k: &str| -> &str {
        tokens[1..]
            .iter()
            .find_map(|t| t.strip_prefix(k).and_then(|r| r.strip_prefix('=')))
            .unwrap_or_else(|| panic!("{kind}: no {k}"))
    };
    let num = |k: &str| -> u64 { field(k).parse().unwrap_or_else(|e| panic!("{k}: {e}")) };
    let pulses = |k: &str| -> Pulses {
        let v: Vec<u16> = field(k)
            .split(',')
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().expect("pulse"))
            .collect();
        if v.is_empty() {
            Pulses::empty()
        } else {
            Pulses::from_slice(&v).expect("joint count")
        }
    };
    let seq = num("seq") as u16;
    let msg = match kind {
        "HELLO" => Message::Hello {
            version: num("version") as u8,
        },
        "HELLO_REPLY" => {
            let fw: Vec<u8> = field("fw")
                .split('.')
                .map(|s| s.parse().expect("fw"))
                .collect();
            Message::HelloReply(HelloReply {
                version: num("version") as u8,
                firmware: FirmwareVersion {
                    major: fw[0],
                    minor: fw[1],
                    patch: fw[2],
                },
                joints: num("joints") as u8,
                period_us: num("period_us") as u16,
                min_us: num("min_us") as u16,
                max_us: num("max_us") as u16,
                watchdog_max_ms: num("watchdog_max_ms") as u16,
            })
        }
        "CONFIG" => {
            let limits: Vec<PulseRange> = field("limits")
                .split(',')
                .map(|r| {
                    let (a, b) = r.split_once(':').expect("min:max");
                    PulseRange {
                        min_us: a.parse().expect("min"),
                        max_us: b.parse().expect("max"),
                    }
                })
                .collect();
            Message::Config(Config {
                watchdog_ms: num("watchdog_ms") as u16,
                max_step_us: num("max_step_us") as u16,
                limits: PerJoint::from_slice(&limits).expect("joints"),
            })
        }
        "TARGET" => Message::Target(pulses("us")),
        "STATUS_REQ" => Message::StatusRequest,
        "STATUS" => Message::Status(Status {
            reply_to: num("reply_to") as u8,
            result: Outcome::from_u8(num("result") as u8),
            flags: StatusFlags(num("flags") as u8),
            last_seq: num("last_seq") as u16,
            bad_frames: num("bad_frames") as u16,
            rejected: num("rejected") as u16,
            clamped: num("clamped") as u16,
            seq_gaps: num("seq_gaps") as u16,
            watchdog_trips: num("watchdog_trips") as u16,
            time_us: num("time_us") as u32,
            out: pulses("us"),
        }),
        other => panic!("unknown message type {other}"),
    };
    Frame::new(seq, msg)
}

/// Reads the file, checking the CRC and COBS lines on the way.
fn vectors() -> Vec<Vector> {
    let path = vectors_path();
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (mut crcs, mut cobs) = (0, 0);
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let parts: Vec<&str> = line.split('|').map(str::trim).collect();
        if let Some(text) = parts[0].strip_prefix("crc32 ") {
            let want = u32::from_str_radix(parts[1], 16).expect("crc hex");
            assert_eq!(crc32(text.trim().as_bytes()), want, "line {}", i + 1);
            crcs += 1;
        } else if let Some(raw) = parts[0].strip_prefix("cobs ") {
            let (raw, enc) = (hex(raw), hex(parts[1]));
            let mut buf = [0u8; 64];
            let n = cobs_encode(&raw, &mut buf).expect("fits");
            assert_eq!(&buf[..n], &enc[..], "line {}", i + 1);
            let m = cobs_decode(&enc, &mut buf).expect("decodes");
            assert_eq!(&buf[..m], &raw[..], "line {}", i + 1);
            cobs += 1;
        } else if let Some(desc) = parts[0].strip_prefix("frame ") {
            let tokens: Vec<&str> = desc.split_whitespace().collect();
            out.push(Vector {
                name: tokens[0].to_string(),
                frame: describe(&tokens[1..]),
                payload: hex(parts[1]),
                wire: hex(parts[2]),
            });
        } else {
            panic!("{}:{}: unrecognised line", path.display(), i + 1);
        }
    }
    assert!(crcs >= 1 && cobs >= 1 && out.len() >= 10, "vectors missing");
    out
}

fn decode_stream(bytes: &[u8]) -> (Vec<Frame>, usize) {
    let mut d = Decoder::new();
    let (mut frames, mut bad) = (Vec::new(), 0);
    d.feed(bytes, |r| match r {
        Ok(f) => frames.push(f),
        Err(e) => {
            assert!(
                e.is_corruption(),
                "damage must fail framing or CRC, got {e}"
            );
            bad += 1;
        }
    });
    (frames, bad)
}

#[test]
fn vectors_match_the_rust_codec() {
    let vs = vectors();
    for v in &vs {
        let mut p = [0u8; MAX_PAYLOAD];
        let n = v.frame.payload(&mut p).expect("encode");
        assert_eq!(&p[..n], &v.payload[..], "{}: payload", v.name);
        let wire = v.frame.to_wire().expect("encode");
        assert_eq!(wire[0], 0, "leading delimiter");
        assert_eq!(&wire[1..], &v.wire[..], "{}: wire bytes", v.name);
        let (frames, bad) = decode_stream(&wire);
        assert_eq!((frames.as_slice(), bad), (&[v.frame][..], 0), "{}", v.name);
    }
    println!("{} frame vectors agree with the Rust codec", vs.len());
}

#[test]
fn every_single_byte_corruption_and_truncation_is_rejected() {
    let vs = vectors();
    let (mut corruptions, mut truncations) = (0usize, 0usize);
    for v in &vs {
        for i in 0..v.wire.len() {
            for b in 0..=255u8 {
                if b == v.wire[i] {
                    continue;
                }
                let mut s = vec![0u8];
                s.extend_from_slice(&v.wire);
                s[1 + i] = b;
                s.push(0);
                let (frames, bad) = decode_stream(&s);
                assert!(
                    frames.is_empty() && bad >= 1,
                    "{}: byte {i} = {b:#04x} gave {frames:?}, {bad} bad",
                    v.name
                );
                corruptions += 1;
            }
        }
        for cut in 1..v.wire.len() - 1 {
            let mut s = vec![0u8];
            s.extend_from_slice(&v.wire[..cut]);
            s.push(0);
            let (frames, bad) = decode_stream(&s);
            assert!(frames.is_empty() && bad == 1, "{}: cut at {cut}", v.name);
            truncations += 1;
        }
    }
    println!("{corruptions} single-byte corruptions and {truncations} truncations rejected");
}

#[test]
fn frames_survive_noise_between_them() {
    let vs = vectors();
    let mut stream = Vec::new();
    let mut expected_bad = 0;
    let mut x = 12345u32;
    for v in &vs {
        stream.push(0);
        stream.extend_from_slice(&v.wire);
        let len = (x % 40) as usize;
        let mut in_fragment = false;
        for k in 0..len {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
            let b = if k % 7 == 3 { 0 } else { (x >> 16) as u8 };
            stream.push(b);
            if b != 0 && !in_fragment {
                expected_bad += 1;
            }
            in_fragment = b != 0;
        }
        x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
    }
    stream.push(0);
    let (frames, bad) = decode_stream(&stream);
    let want: Vec<Frame> = vs.iter().map(|v| v.frame).collect();
    assert_eq!(frames, want);
    assert_eq!(bad, expected_bad);
}

#[test]
fn firmware_parser_compiled_for_the_host_passes_the_same_vectors() {
    if !build::ready(
        Target::HostBuild,
        "firmware_parser_compiled_for_the_host_passes_the_same_vectors",
    ) {
        return;
    }
    let dir = firmware_dir();
    for (exe, args) in [
        ("build/host/test_protocol", vec![vectors_path()]),
        ("build/host/test_control", vec![]),
    ] {
        let mut cmd = Command::new(dir.join(exe));
        cmd.args(&args);
        let out = Child::spawn(cmd).wait(C_TEST_TIMEOUT);
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        println!("{}", stdout.trim());
        assert!(out.status.success(), "{exe} failed:\n{stdout}\n{stderr}");
        assert!(stdout.contains("; ok"), "{stdout}");
    }
}

/// One step of a hostile byte stream: a frame the host could send (valid
/// or with values out of range), then possibly damaged on the wire.
#[derive(Clone, Debug)]
enum Piece {
    Config {
        lo: [u16; 2],
        hi: [u16; 2],
        step: u16,
        wd: u16,
    },
    Target([u16; 2]),
    Status,
    Noise(Vec<u8>),
}

fn piece() -> impl proptest::strategy::Strategy<Value = Piece> {
    use proptest::prelude::*;
    prop_oneof![
        (
            any::<[u16; 2]>(),
            any::<[u16; 2]>(),
            any::<u16>(),
            any::<u16>()
        )
            .prop_map(|(lo, hi, step, wd)| Piece::Config { lo, hi, step, wd }),
        // Mostly acceptable configurations, so targets get through and move.
        (
            (400u16..1500, 400u16..1500),
            (1500u16..2600, 1500u16..2600),
            0u16..200,
            40u16..2000
        )
            .prop_map(|((a, b), (c, d), step, wd)| Piece::Config {
                lo: [a, b],
                hi: [c, d],
                step,
                wd
            }),
        (300u16..2800, 300u16..2800).prop_map(|(a, b)| Piece::Target([a, b])),
        any::<[u16; 2]>().prop_map(Piece::Target),
        Just(Piece::Status),
        proptest::collection::vec(any::<u8>(), 0..40).prop_map(Piece::Noise),
    ]
}

/// The wire bytes of `p` (frame `seq`), damaged by `mutation`: none, a byte
/// flipped, a byte dropped, or cut short.
fn wire(p: &Piece, seq: u16, mutation: (u8, usize)) -> Vec<u8> {
    let msg = match p {
        Piece::Config { lo, hi, step, wd } => Message::Config(Config {
            watchdog_ms: *wd,
            max_step_us: *step,
            limits: PerJoint::from([
                PulseRange {
                    min_us: lo[0],
                    max_us: hi[0],
                },
                PulseRange {
                    min_us: lo[1],
                    max_us: hi[1],
                },
            ]),
        }),
        Piece::Target(us) => Message::Target(Pulses::from(*us)),
        Piece::Status => Message::StatusRequest,
        Piece::Noise(b) => return b.clone(),
    };
    let mut w = Frame::new(seq, msg).to_wire().expect("encodable");
    let at = mutation.1 % w.len().max(1);
    match mutation.0 % 6 {
        0 => w[at] ^= 0x5a,
        1 => {
            w.remove(at);
        }
        2 => w.truncate(at),
        _ => {}
    }
    w
}

/// The firmware, fed any mix of valid, out-of-range, corrupted, truncated
/// frames and noise, never crashes (the driver runs under ASan and UBSan)
/// and never outputs a pulse outside the limits it accepted.
#[test]
fn firmware_parser_never_crashes_and_never_pulses_out_of_limits() {
    use proptest::prelude::*;
    if !build::ready(
        Target::HostBuild,
        "firmware_parser_never_crashes_and_never_pulses_out_of_limits",
    ) {
        return;
    }
    let feed = firmware_dir().join("build/host/feed");
    let scratch = tempfile::tempdir().expect("temp dir");
    let input = scratch.path().join("stream.bin");
    let mut runner = proptest::test_runner::TestRunner::new(proptest::test_runner::Config {
        cases: 128,
        ..Default::default()
    });
    let stream = proptest::collection::vec((piece(), any::<(u8, usize)>()), 1..120);
    // The law must have been exercised: some streams configure and move.
    let pulses = std::sync::atomic::AtomicU64::new(0);
    runner
        .run(&stream, |pieces| {
            let mut bytes = Vec::new();
            for (i, (p, m)) in pieces.iter().enumerate() {
                bytes.extend(wire(p, i as u16 + 1, *m));
                // Let the servos run a while between frames, now and then.
                if m.1 % 5 == 0 {
                    bytes.extend(std::iter::repeat_n(0u8, 2000));
                }
            }
            std::fs::write(&input, &bytes).expect("write the stream");
            let mut cmd = Command::new(&feed);
            cmd.arg(&input);
            let out = Child::spawn(cmd).wait(C_TEST_TIMEOUT);
            let (so, se) = (
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr),
            );
            prop_assert!(out.status.success(), "{so}\n{se}");
            prop_assert!(so.contains("violations 0"), "{so}");
            let n: u64 = so
                .split_whitespace()
                .skip_while(|w| *w != "pulses")
                .nth(1)
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            pulses.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
            Ok(())
        })
        .unwrap();
    let n = pulses.into_inner();
    println!("{n} pulses checked");
    // Measured: 19 100 to 24 200 pulses over the 128 streams (7 runs of
    // `cargo test --release --test protocol firmware_parser_never --
    // --nocapture`, the "pulses checked" line; the streams are random).
    // About half the least.
    assert!(
        n > 10_000,
        "only {n} pulses: the streams hardly moved the servos"
    );
}
