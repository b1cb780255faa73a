//! The serial sink against the real firmware on the simulated ATmega328P
//! (pacing, watchdog, corruption, cable pull, busy port), and against fake
//! devices on pseudo-terminals (silent, noisy, wrong version).

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mimic::arm::playback::{load, play, PlayError, PlayOptions};
use mimic::arm::protocol::{
    Decoder, FirmwareVersion, Frame, HelloReply, Message, MsgType, Outcome, PerJoint, PulseRange,
    Pulses, Status, StatusFlags,
};
use mimic::arm::serial::{LinkEvent, Sent, SerialArm, SerialArmError, SerialConfig};
use mimic::arm::Arm;
use mimic::msg::CommandMsg;
use mimic::stages::command::serial::LiveLink;
use mimic::stages::registry::CommandsConfig;
use serialport::{SerialPort, TTYPort};

use super::harness::*;

fn default_limits() -> [PulseRange; 2] {
    mimic::arm::serial::arm_limits(&Arm::default_arm())
}

/// 30 s of targets at 30 fps into the firmware: every frame shows up as a
/// pulse, in order, and in simulated time the pulses keep to the schedule
/// (no drift between the first and the second half). The host's lateness
/// against its deadlines is wall-clock time: printed, never asserted (the
/// arithmetic of [`mimic::arm::serial::Lateness`] has its unit tests).
#[test]
fn pacing_30s_at_30fps_has_no_drift() {
    if skip_without_firmware("pacing_30s_at_30fps_has_no_drift") {
        return;
    }
    with_watchdog("pacing", Duration::from_secs(90), || {
        let sim = Sim::start();
        let mut arm = SerialArm::open(&sim.pty, default_limits(), &SerialConfig::default())
            .expect("open the simulated arm");
        let fps = 30.0;
        let n = 900usize;
        // A slow sweep with a distinct value every frame.
        let cmds: Vec<[u16; 2]> = (0..n).map(|k| [600 + k as u16, 2400 - k as u16]).collect();
        arm.send_paced(
            cmds.iter().enumerate().map(|(k, c)| (k as f64 / fps, *c)),
            None,
        )
        .expect("paced sending");
        let report = arm.finish().expect("final status");
        let (stats, pulses) = sim.stop();
        let per = periods(&pulses);

        let l = &report.lateness;
        let (head, tail) = l.head_tail_medians_s();
        println!(
            "pacing: {} frames over {:.3} s: lateness mean {:.3} ms, max {:.3} ms; median of the first/last 64 \
             sends {:.3}/{:.3} ms, drift {:+.4} ms; ack round trip mean {:.2} ms, max {:.2} ms; \
             device clock / host clock {:.5}",
            l.count(),
            l.span_s(),
            l.mean_s() * 1e3,
            l.max_s() * 1e3,
            head * 1e3,
            tail * 1e3,
            l.drift_s() * 1e3,
            report.ack_mean_s * 1e3,
            report.ack_max_s * 1e3,
            report.device_clock_ratio.unwrap_or(f64::NAN),
        );
        println!("pacing: {}", stats.line);
        assert_eq!(report.sent + report.skipped, n as u64);
        assert_eq!(report.acked, report.sent);
        // A frame is skipped when the host is already past the next one's
        // deadline (33 ms late). Measured: 0 of 900 (`cargo test --release
        // --test firmware pacing -- --nocapture`, the "pacing:" lines); the
        // bound keeps the pulse checks below from passing on a few frames.
        assert!(
            report.skipped <= n as u64 / 50,
            "{} of {n} frames skipped",
            report.skipped
        );
        let dev = report.device.expect("device status");
        assert_eq!(dev.bad_frames, 0);
        assert_eq!(dev.clamped, 0);
        assert_eq!(dev.seq_gaps, 0, "skipped frames use no sequence numbers");

        // Every frame produced its pulse, in order. A frame the host skipped
        // or sent late, on a busy machine, may be overtaken by the next one
        // within a 20 ms servo period; so may one the simulator read late
        // (seen once: frame 632, the simulator 26.6 ms behind the wall
        // clock while the host was on time). Measured: 0 of 900 frames
        // without a pulse, that once 1 (`cargo test --release --test
        // firmware -- --test-threads 8 --nocapture`, the "frames without a
        // pulse" line): 3 more allowed.
        let timed: Vec<(f64, [u16; 2])> = cmds
            .iter()
            .enumerate()
            .map(|(k, c)| (k as f64 / fps, *c))
            .collect();
        let found = match_commands_timed(&timed, &per, 0.1);
        let missing = found.iter().filter(|f| f.is_none()).count() as u64;
        let allowed = report.skipped + 2 * report.late_sends + n as u64 / 300;
        let which: Vec<usize> = (0..n).filter(|&k| found[k].is_none()).collect();
        println!(
            "pacing: {missing} of {n} frames without a pulse {which:?} (host skipped {}, sent {} more than 10 ms late; \
             the simulator lagged by up to {:.1} ms)",
            report.skipped, report.late_sends, stats.max_lag_ms
        );
        assert!(
            missing <= allowed && missing <= n as u64 / 20,
            "{missing} frames never output (allowed {allowed}, and at most 5 %)"
        );
        // In simulated time the k-th frame appears k/fps after the first
        // (within the 20 ms PWM period and the output latch).
        let offsets: Vec<(usize, f64)> = found
            .iter()
            .enumerate()
            .filter_map(|(k, f)| f.map(|i| (k, per[i].t_us as f64 * 1e-6 - k as f64 / fps)))
            .collect();
        assert!(
            offsets.len() >= n * 95 / 100,
            "{} of {n} frames matched",
            offsets.len()
        );
        let t0 = offsets[0].1;
        let rel: Vec<f64> = offsets.iter().map(|(_, o)| o - t0).collect();
        let half = rel.len() / 2;
        let (first_half, _) = mean_max(&rel[..half]);
        let (second_half, _) = mean_max(&rel[half..]);
        let (mean_off, _) = mean_max(&rel);
        let worst = rel.iter().map(|o| (o - mean_off).abs()).fold(0.0, f64::max);
        println!(
            "pacing: pulses vs schedule in simulated time: worst deviation {:.1} ms, second half − first half {:+.2} ms \
             (simulator slips: {})",
            worst * 1e3,
            (second_half - first_half) * 1e3,
            stats.slips
        );
        // Drift (a sender pacing from its previous send instead of absolute
        // deadlines falls behind by its lateness every frame, tens of ms
        // over 900 frames) shows as a difference between the halves, in
        // simulated time. A slip of the simulator (stalled > 50 ms by the
        // machine) shifts simulated against wall-clock time and voids the
        // comparison, which is then reported, not asserted. Each pulse
        // shows its frame 20–40 ms after it arrives, but the mean over 450
        // frames averages that phase out; a lag of the simulator short of
        // a slip (up to 50 ms for a few frames) moves a half's mean by up
        // to about 0.3 ms. Measured: −0.09, 0.00, 0.00, +0.15 ms in the
        // slip-free runs (`cargo test --release --test firmware pacing --
        // --nocapture`, the "pulses vs schedule" line). 1 ms (was 10 ms).
        if stats.slips == 0 {
            assert!(
                (second_half - first_half).abs() < 1e-3,
                "pulses drift against the schedule: {:+.2} ms",
                (second_half - first_half) * 1e3
            );
        } else {
            println!(
                "pacing: the simulator slipped {} time(s): drift against the schedule not checked",
                stats.slips
            );
        }
    });
}

/// Stop sending in the middle of a (speed-limited) slew: the firmware holds
/// the position from at most 250 ms after the last target on (PROTOCOL.md:
/// from the last PWM period boundary before the deadline, so between 230
/// and 250 ms), reports the watchdog, and moves on when targets come again.
/// All of it in the device's own (simulated) clock.
#[test]
fn watchdog_holds_and_resumes() {
    if skip_without_firmware("watchdog_holds_and_resumes") {
        return;
    }
    with_watchdog("watchdog", Duration::from_secs(60), || {
        let sim = Sim::start();
        let cfg = SerialConfig {
            watchdog_ms: 250,
            max_step_us: 4, // 800 µs takes 200 periods = 4 s
            ..SerialConfig::default()
        };
        let events = Arc::new(Mutex::new(Vec::new()));
        let mut arm = SerialArm::open(&sim.pty, default_limits(), &cfg).expect("open");
        let ev = Arc::clone(&events);
        arm.set_observer(move |e| ev.lock().expect("events").push(e.clone()));
        let fps = 30.0;
        // 1 s at the start position, then one far target and silence.
        arm.send_paced((0..30).map(|k| (k as f64 / fps, [1500u16, 1500u16])), None)
            .expect("send");
        arm.send_target([2300, 900]).expect("send the far target");
        let acked = wait_acked(&mut arm);
        let t_last = acked.time_us;
        // A pause of 1 s of device time: status requests do not feed the
        // watchdog, and tell the device's clock.
        let held = loop {
            let st = arm.request_status().expect("status during the pause");
            if st.time_us.wrapping_sub(t_last) >= 1_000_000 {
                break st;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(
            held.flags.watchdog(),
            "status must report the watchdog: {held:?}"
        );
        assert!(held.flags.active() && !held.flags.slewing(), "{held:?}");
        // Resume for 1 s.
        let resumed = arm.send_target([2300, 900]).expect("resume");
        assert!(matches!(resumed, Sent::Frame(_)));
        let t_resume = wait_acked(&mut arm).time_us;
        arm.send_paced((1..30).map(|k| (k as f64 / fps, [2300u16, 900u16])), None)
            .expect("send");
        let after = arm.request_status().expect("status after resuming");
        assert!(!after.flags.watchdog(), "{after:?}");
        let report = arm.finish().expect("finish");
        let (_, pulses) = sim.stop();
        let per = periods(&pulses);

        // The device clock runs from Timer1's start, a few hundred µs after
        // reset; the pulse times are simulated time since reset. In device
        // time every pulse rises on a period boundary, as the firmware's
        // watchdog counts.
        let offset = device_clock_offset_us(&per);
        let device_us = |p: &Period| p.t_us - offset;
        let during: Vec<&Period> = per
            .iter()
            .filter(|p| device_us(p) > u64::from(t_last) && device_us(p) < u64::from(t_resume))
            .collect();
        // 1 s of device time is 50 periods.
        assert!(during.len() >= 48, "{} periods in the pause", during.len());
        let last = during.last().expect("pulses").whole_us();
        // From where on did the output stay constant?
        let hold_from = during
            .iter()
            .rposition(|p| p.whole_us() != last)
            .map_or(device_us(during[0]), |i| device_us(during[i + 1]));
        let hold_after_us = hold_from - u64::from(t_last);
        let hold_after_ms = hold_after_us as f64 / 1000.0;
        println!(
            "watchdog: last target at device t = {:.3} s, output holds at {:?} from {:.1} ms later; \
             status flags {:#04x}, {} watchdog report(s); resumed at t = {:.3} s",
            f64::from(t_last) * 1e-6,
            last,
            hold_after_ms,
            held.flags.0,
            report.watchdog_reports,
            f64::from(t_resume) * 1e-6
        );
        // Exact, in device time: the boundary the watchdog trips at is
        // the one pulse whose value stays, and both ends are read off the
        // same simulated clock, so no PWM period or machine load can move
        // it out of the window the protocol promises.
        let wd_us = u64::from(cfg.watchdog_ms) * 1000;
        assert!(
            hold_after_us > wd_us - PERIOD_US && hold_after_us <= wd_us,
            "output held from {hold_after_ms:.3} ms after the last target, not within ({}, {}] ms",
            (wd_us - PERIOD_US) / 1000,
            wd_us / 1000
        );
        assert!(
            last[0] > 1500 && last[0] < 2300 && last[1] < 1500 && last[1] > 900,
            "should freeze mid-slew, holds {last:?}"
        );
        assert_eq!(report.watchdog_reports, 1);
        assert!(events
            .lock()
            .expect("events")
            .iter()
            .any(|e| matches!(e, LinkEvent::WatchdogTripped { .. })));
        // Motion resumes: after the resume the output moves on toward 2300.
        let moved: Vec<[u16; 2]> = per
            .iter()
            .filter(|p| device_us(p) > u64::from(t_resume) + 2 * PERIOD_US)
            .map(Period::whole_us)
            .collect();
        assert!(moved.len() > 10);
        assert!(
            moved[0][0] > last[0] && moved.last().expect("pulses")[0] > moved[0][0],
            "{moved:?}"
        );
    });
}

/// Waits for the acknowledgement of the last sent target.
fn wait_acked(arm: &mut SerialArm) -> Status {
    let until = Instant::now() + Duration::from_secs(2);
    while arm.report().acked < arm.report().sent {
        assert!(Instant::now() < until, "no acknowledgement");
        std::thread::sleep(Duration::from_millis(1));
        arm.poll();
    }
    arm.report().device.expect("status")
}

/// A minimal host written against the raw protocol, for sending what the
/// real sink never would: noise and damaged frames.
struct RawHost {
    port: TTYPort,
    decoder: Decoder,
    seq: u16,
    sent: Vec<u8>,
}

impl RawHost {
    fn open(path: &str) -> RawHost {
        let port = serialport::new(path, 115_200)
            .timeout(Duration::from_millis(20))
            .open_native()
            .expect("open pty");
        RawHost {
            port,
            decoder: Decoder::new(),
            seq: 0,
            sent: Vec::new(),
        }
    }

    fn raw(&mut self, bytes: &[u8]) {
        self.port.write_all(bytes).expect("write");
        self.sent.extend_from_slice(bytes);
    }

    fn frame(&mut self, msg: Message) -> Vec<u8> {
        self.seq = self.seq.wrapping_add(1);
        Frame::new(self.seq, msg).to_wire().expect("encode")
    }

    fn send(&mut self, msg: Message) {
        let w = self.frame(msg);
        self.raw(&w);
    }

    /// Reads frames until `want` matches one or `timeout` passes.
    fn expect(&mut self, timeout: Duration, want: impl Fn(&Frame) -> bool) -> Frame {
        let until = Instant::now() + timeout;
        let mut buf = [0u8; 256];
        while Instant::now() < until {
            let n = match self.port.read(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(e) => panic!("read: {e}"),
            };
            for &b in &buf[..n] {
                if let Some(Ok(f)) = self.decoder.push(b) {
                    if want(&f) {
                        return f;
                    }
                }
            }
        }
        panic!("no matching frame within {timeout:?}");
    }

    fn status(&mut self) -> Status {
        self.send(Message::StatusRequest);
        let seq = self.seq;
        match self.expect(Duration::from_secs(2), |f| f.seq == seq).msg {
            Message::Status(s) => s,
            other => panic!("{other:?}"),
        }
    }
}

/// Noise between frames and damaged frames: the firmware stays in step,
/// counts every bad frame, and no pulse ever reflects a damaged one.
#[test]
fn corrupted_frames_are_counted_and_never_acted_on() {
    if skip_without_firmware("corrupted_frames_are_counted_and_never_acted_on") {
        return;
    }
    with_watchdog("corruption", Duration::from_secs(60), || {
        let sim = Sim::start();
        let mut host = RawHost::open(&sim.pty);
        host.send(Message::Hello { version: 1 });
        let s = host.seq;
        host.expect(Duration::from_secs(2), |f| f.seq == s);
        let limits = default_limits();
        host.send(Message::Config(mimic::arm::protocol::Config {
            watchdog_ms: 1000,
            max_step_us: 0,
            limits: PerJoint::from(limits),
        }));
        let s = host.seq;
        host.expect(Duration::from_secs(2), |f| f.seq == s);

        // A deterministic generator, so a failure can be reproduced.
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut rnd = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut valid = Vec::new();
        let mut damaged = 0u32;
        let mut noise_frames = 0u32;
        let mut late = 0u64;
        // 20 targets a second: each has its own 20 ms servo periods even if
        // the machine delays a send by up to 30 ms.
        let fps = 20.0;
        let start = Instant::now();
        for k in 0..60u16 {
            let target = [1000 + 7 * k, 2000 - 7 * k];
            valid.push(target);
            let deadline = start + Duration::from_secs_f64(f64::from(k) / fps);
            std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
            if Instant::now().saturating_duration_since(deadline) > Duration::from_millis(25) {
                late += 1;
            }
            host.send(Message::Target(Pulses::from(target)));
            // Noise: 1..40 random bytes, about one in eight a zero.
            let len = 1 + (rnd() % 40) as usize;
            let noise: Vec<u8> = (0..len)
                .map(|_| {
                    let r = rnd();
                    if r % 8 == 0 {
                        0
                    } else {
                        (r >> 8) as u8
                    }
                })
                .collect();
            // Between two frames (each ends and starts with 0x00), every
            // run of non-zero bytes is one corrupted frame.
            noise_frames += noise
                .split(|&b| b == 0)
                .filter(|run| !run.is_empty())
                .count() as u32;
            host.raw(&noise);
            // Every third frame, a target with tell-tale values, damaged:
            // one byte changed, or cut short.
            if k % 3 == 1 {
                let mut w = host.frame(Message::Target(Pulses::from([2222, 777])));
                if k % 2 == 0 {
                    let i = 1 + (rnd() as usize) % (w.len() - 2);
                    let v = (rnd() % 255) as u8 + 1;
                    w[i] = if w[i] == v {
                        v.wrapping_add(1).max(1)
                    } else {
                        v
                    };
                } else {
                    let cut = 2 + (rnd() as usize) % (w.len() - 3);
                    w.truncate(cut);
                    w.push(0);
                }
                host.raw(&w);
                damaged += 1;
            }
        }
        // The pty delivers in order: the answer to a status request comes
        // after every byte before it was handled. Then 3 PWM periods of
        // device time, so that the last target (output 20–40 ms after it
        // arrived) is on the pins before the simulator stops.
        let first = host.status();
        let mut requests = 1;
        let st = loop {
            let st = host.status();
            requests += 1;
            if st.time_us.wrapping_sub(first.time_us) >= 3 * PERIOD_US as u32 {
                break st;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        // What the firmware should have counted: our own decoder over exactly
        // the bytes sent (the C and Rust decoders agree on the vectors).
        let mut reference = Decoder::new();
        let (mut bad, mut intact) = (0u16, 0usize);
        reference.feed(&host.sent, |r| match r {
            Ok(_) => intact += 1,
            Err(e) if e.is_corruption() => bad += 1,
            Err(e) => panic!("noise made an intact frame: {e}"),
        });
        let (_, pulses) = sim.stop();
        let per = periods(&pulses);
        println!(
            "corruption: {} bytes sent, {} valid targets, {} damaged frames; reference decoder: {} bad frames; \
             firmware: {} bad, {} rejected, {} seq gaps, {} clamped",
            host.sent.len(),
            valid.len(),
            damaged,
            bad,
            st.bad_frames,
            st.rejected,
            st.seq_gaps,
            st.clamped
        );
        assert_eq!(
            intact,
            2 + valid.len() + requests,
            "hello, config, targets, status requests"
        );
        assert_eq!(
            st.bad_frames, bad,
            "firmware and reference disagree on bad frames"
        );
        // And what the stream was built to contain: each noise run and
        // each damaged frame is one bad frame (measured: 195, of them 20
        // damaged frames; the generator is seeded, so always 195).
        assert_eq!(
            u32::from(bad),
            noise_frames + damaged,
            "{noise_frames} noise runs and {damaged} damaged frames"
        );
        assert_eq!(st.rejected, 0);
        // Each damaged frame used a seq number: the next valid one is a gap.
        assert_eq!(u32::from(st.seq_gaps), damaged);
        assert!(per
            .iter()
            .all(|p| p.whole_us() != [2222, 777] && p.whole_us()[0] != 2222));
        for p in &per {
            assert!(
                valid.contains(&p.whole_us()),
                "pulse {:?} was never commanded",
                p.us
            );
        }
        let timed: Vec<(f64, [u16; 2])> = valid
            .iter()
            .enumerate()
            .map(|(k, v)| (k as f64 / fps, *v))
            .collect();
        let found = match_commands_timed(&timed, &per, 0.1);
        let missing = found.iter().filter(|f| f.is_none()).count() as u64;
        // (One more for a target the simulator read late, as in the
        // pacing test; measured: 0 missing.)
        assert!(
            missing <= 2 * late + 1 && missing <= valid.len() as u64 / 20,
            "{missing} of {} valid targets never output ({late} sends delayed by the machine)",
            valid.len()
        );
    });
}

/// The cable is pulled mid-run (the simulator closes the pty while the chip
/// keeps running) and plugged in again a second later as a new pty that the
/// port name (a symlink, like /dev/serial/by-id/…) points to: the host
/// reports the loss, skips the frames whose time passed, reconnects and goes
/// on; the arm held meanwhile.
#[test]
fn reconnects_after_the_cable_is_pulled() {
    if skip_without_firmware("reconnects_after_the_cable_is_pulled") {
        return;
    }
    with_watchdog("reconnect", Duration::from_secs(60), || {
        let mut sim = Sim::start();
        let link = sim.dir.path().join("arm");
        std::os::unix::fs::symlink(&sim.pty, &link).expect("symlink");
        let port = link.to_string_lossy().into_owned();
        let events = Arc::new(Mutex::new(Vec::<(Instant, LinkEvent)>::new()));
        let mut arm =
            SerialArm::open(&port, default_limits(), &SerialConfig::default()).expect("open");
        let ev = Arc::clone(&events);
        arm.set_observer(move |e| ev.lock().expect("events").push((Instant::now(), e.clone())));

        let fps = 30.0;
        let n = 150usize; // 5 s
        let cmds: Vec<[u16; 2]> = (0..n)
            .map(|k| [800 + 5 * k as u16, 2200 - 5 * k as u16])
            .collect();
        let pid = sim.pid();
        let gone = link.clone();
        // The scenario's own schedule: the cable is out from 1.5 s to 2.5 s.
        let unplugger = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(1500));
            // SAFETY: kill(2) on the simulator's pid, which the test keeps
            // running (and unreaped) until after this thread is joined.
            unsafe { libc::kill(pid, libc::SIGUSR1) };
            // udev removes the by-id link of a device that is gone: the
            // host's reopening finds nothing (not a reused /dev/pts/N).
            let _ = std::fs::remove_file(&gone);
            std::thread::sleep(Duration::from_millis(1000));
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGUSR2) };
        });
        let started = Instant::now();
        let sender = std::thread::scope(|s| {
            let h = s.spawn(|| {
                arm.send_paced(
                    cmds.iter().enumerate().map(|(k, c)| (k as f64 / fps, *c)),
                    None,
                )
            });
            // The new pty is announced on the simulator's stdout; repoint
            // the link atomically, as udev does.
            let new_pty = sim.next_pty(Duration::from_secs(10));
            plug_in(&link, &new_pty);
            h.join().expect("sender thread")
        });
        sender.expect("paced sending survives the outage");
        let _ = unplugger.join();
        let elapsed = started.elapsed();
        let report = arm.finish().expect("finish after reconnecting");
        let (_, pulses) = sim.stop();
        let per = periods(&pulses);

        let ev = events.lock().expect("events").clone();
        println!(
            "reconnect: run took {:.2} s; events:",
            elapsed.as_secs_f64()
        );
        for (t, e) in &ev {
            println!("  +{:.3} s {e:?}", t.duration_since(started).as_secs_f64());
        }
        println!(
            "reconnect: sent {}, skipped {}, outages {:?}",
            report.sent, report.skipped, report.outages
        );
        assert!(ev.iter().any(|(_, e)| matches!(e, LinkEvent::Lost { .. })));
        assert!(ev
            .iter()
            .any(|(_, e)| matches!(e, LinkEvent::Reconnected { .. })));
        // (The outage's wall-clock length is printed above, not asserted:
        // the hold is checked in simulated time below.)
        assert_eq!(report.outages.len(), 1);
        assert_eq!(report.sent + report.skipped, n as u64);
        // The cable is out for 1 s: 30 frames, and up to one reconnect
        // interval (200 ms, 6 frames) more until the host tries again.
        // Measured: 32 or 33 skipped in 6 runs (`cargo test --release
        // --test firmware reconnects -- --nocapture`, the "reconnect: sent"
        // line).
        assert!(
            (20..=60).contains(&report.skipped),
            "{} frames skipped",
            report.skipped
        );
        let dev = report.device.expect("status");
        assert!(
            dev.watchdog_trips >= 1,
            "the firmware should have held: {dev:?}"
        );
        // The pulses: an ordered subset of the commands with one hole, the
        // outage, during which the output held one position.
        for p in &per {
            assert!(cmds.contains(&p.whole_us()), "{:?} never commanded", p.us);
        }
        let idx: Vec<usize> = {
            let mut v: Vec<usize> = per
                .iter()
                .filter_map(|p| cmds.iter().position(|c| *c == p.whole_us()))
                .collect();
            v.dedup();
            v
        };
        assert!(idx.windows(2).all(|w| w[0] < w[1]), "out of order: {idx:?}");
        let hole = idx.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0);
        let longest_hold = longest_constant_run(&per);
        println!(
            "reconnect: largest jump in the commanded sequence {hole} frames; longest hold {:.2} s",
            longest_hold as f64 * 20e-3
        );
        assert!(hole >= 20, "no outage visible in the pulses");
        assert!(
            longest_hold as f64 * 0.02 >= 0.8,
            "the arm did not hold through the outage"
        );
    });
}

/// The live pipeline's arm link on `port`, as the sink opens it (without
/// latency probes).
fn live_link(port: String) -> LiveLink {
    let cfg = CommandsConfig {
        latency: false,
        ..CommandsConfig::default()
    };
    LiveLink::open(&cfg, &port).expect("open the simulated arm")
}

/// The `k`th command of a live run: frame `k`, pulses `pulse_us`.
fn command(k: usize, pulse_us: [u16; 2]) -> CommandMsg {
    CommandMsg {
        seq: k as u64,
        frame: k as u64,
        point_frame: k as u64,
        pulse_us,
        ..CommandMsg::default()
    }
}

/// The live pipeline's arm link ([`LiveLink`]: one target per command, sent
/// the moment the command arrives, on the sink's own thread) through a
/// cable pull and a re-plug, at 30 fps. What the pipeline sees is how long
/// each send holds the sink up: during the outage a send only notes the
/// skip, or tries to reopen a port that is not there; once the port is
/// back, one send does the handshake. Measured and printed: the longest
/// send, the longest gap between two commands handed on, and on the pins
/// (simulated time) the hole and how many frames after the re-plug the arm
/// moved again.
#[test]
fn live_sink_reconnects_without_stalling_the_pipeline() {
    if skip_without_firmware("live_sink_reconnects_without_stalling_the_pipeline") {
        return;
    }
    with_watchdog("live reconnect", Duration::from_secs(60), || {
        let mut sim = Sim::start();
        let link = sim.dir.path().join("arm");
        std::os::unix::fs::symlink(&sim.pty, &link).expect("symlink");
        let mut live = live_link(link.to_string_lossy().into_owned());
        let fps = 30.0;
        let n = 150usize; // 5 s
        let (unplug_at, plug_at) = (45usize, 75usize); // 1.5 s and 2.5 s
        let cmds: Vec<[u16; 2]> = (0..n)
            .map(|k| [800 + 5 * k as u16, 2200 - 5 * k as u16])
            .collect();
        let mut sends: Vec<(Instant, Instant)> = Vec::with_capacity(n);
        let mut plugged_at: Option<usize> = None;
        let start = Instant::now();
        for (k, c) in cmds.iter().enumerate() {
            let deadline = start + Duration::from_secs_f64(k as f64 / fps);
            std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
            if k == unplug_at {
                sim.signal(libc::SIGUSR1);
                // udev removes a vanished device's by-id link.
                std::fs::remove_file(&link).expect("remove the link");
            }
            if k == plug_at {
                sim.signal(libc::SIGUSR2);
            }
            // The new pty is announced on the simulator's stdout.
            if k >= plug_at && plugged_at.is_none() {
                if let Some(pty) = sim.try_pty() {
                    plug_in(&link, &pty);
                    plugged_at = Some(k);
                }
            }
            let msg = command(k, *c);
            let t0 = Instant::now();
            live.send(&msg)
                .unwrap_or_else(|e| panic!("frame {k}: the live send failed: {e}"));
            sends.push((t0, Instant::now()));
        }
        let report = live.finish().expect("the arm acknowledged the commands");
        let (_, pulses) = sim.stop();
        let per = periods(&pulses);
        let plugged_at = plugged_at.expect("the simulator announced no new pty");

        // The pipeline's view, wall clock: printed.
        let (longest_send, slowest) = sends
            .iter()
            .enumerate()
            .map(|(k, (a, b))| (b.duration_since(*a), k))
            .max()
            .expect("sends");
        let longest_gap = sends
            .windows(2)
            .map(|w| w[1].1.duration_since(w[0].1))
            .max()
            .expect("sends");
        // The arm's view, simulated time: the commands on the pins, and
        // after the outage the firmware's speed limit (from the arm file's
        // joint speeds) takes the arm from where it held to the frame that
        // is due instead of jumping there.
        let step = mimic::arm::playback::playing_step_us(&Arm::default_arm());
        let slewing = commanded_or_slewing(&cmds, &per, step, "live reconnect");
        println!("live reconnect: {slewing} periods slewing at {step} µs per period");
        let mut shown: Vec<usize> = per
            .iter()
            .filter_map(|p| cmds.iter().position(|c| *c == p.whole_us()))
            .collect();
        shown.dedup();
        assert!(
            shown.windows(2).all(|w| w[0] < w[1]),
            "out of order: {shown:?}"
        );
        let before = shown.iter().copied().filter(|&k| k < unplug_at).max();
        let after = shown.iter().copied().find(|&k| k >= unplug_at);
        let (Some(before), Some(after)) = (before, after) else {
            panic!("no pulses on one side of the outage: {shown:?}");
        };
        println!(
            "live reconnect: longest send {:.2} ms (frame {slowest}), longest gap between commands {:.2} ms \
             (30 fps: 33.3 ms); cable out at frame {unplug_at}, link back at frame {plugged_at}; on the pins \
             frames {before}..{after} are a hole of {} frames, the arm moved again {} frames after the link \
             came back",
            longest_send.as_secs_f64() * 1e3,
            longest_gap.as_secs_f64() * 1e3,
            after - before,
            after.saturating_sub(plugged_at)
        );
        println!(
            "live reconnect: sent {}, skipped {}, acknowledged {}, outages {:?}",
            report.sent, report.skipped, report.acked, report.outages
        );
        assert_eq!(report.sent + report.skipped, n as u64);
        assert_eq!(report.outages.len(), 1, "{:?}", report.outages);
        // Targets in flight when the cable was pulled lose their
        // acknowledgement with it: the one sent at the pull, on a loaded
        // machine the one before (measured: 1); no other.
        assert!(
            report.sent - report.acked <= 2,
            "{} of {} acknowledged",
            report.acked,
            report.sent
        );
        assert!(
            after >= plug_at && after - before >= plug_at - unplug_at,
            "the outage does not show on the pins: frames {before}..{after}"
        );
        // Every frame before the cable pull and from shortly after the
        // link is back reached the pins; the frames in between were
        // skipped, not queued.
        assert!(
            report.skipped as usize <= after - before + 2,
            "{} skipped for a hole of {} frames",
            report.skipped,
            after - before
        );
        // The one bound in wall-clock time: a reconnect that waited for the
        // device on the sink's thread would hold a send up for a whole
        // timeout (the handshake's 2 s, or a reply's 500 ms). Measured:
        // longest send 10.8–13.5 ms, the send that did the handshake, in 6
        // runs (`cargo test --release --test firmware live_sink --
        // --nocapture`, the first "live reconnect:" line); longest gap
        // between two commands 44–47 ms.
        let stall = SerialConfig::default().reply_timeout;
        assert!(
            longest_send < stall,
            "a send held the pipeline up for {:.0} ms (frame {slowest})",
            longest_send.as_secs_f64() * 1e3
        );
    });
}

/// Points `link` at `pty` atomically, as udev does when the device appears.
fn plug_in(link: &std::path::Path, pty: &str) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(pty, &tmp).expect("symlink");
    std::fs::rename(&tmp, link).expect("rename symlink");
}

fn longest_constant_run(per: &[Period]) -> usize {
    let mut best = 0;
    let mut run = 0;
    for w in per.windows(2) {
        if w[0].whole_us() == w[1].whole_us() {
            run += 1;
            best = best.max(run);
        } else {
            run = 0;
        }
    }
    best + 1
}

/// A second opener of the same port gets a clear "busy" error.
#[test]
fn busy_port_is_refused() {
    if skip_without_firmware("busy_port_is_refused") {
        return;
    }
    with_watchdog("busy", Duration::from_secs(30), || {
        let sim = Sim::start();
        let arm = SerialArm::open(&sim.pty, default_limits(), &SerialConfig::default())
            .expect("first open");
        let e = SerialArm::open(&sim.pty, default_limits(), &SerialConfig::default())
            .expect_err("second open");
        println!("busy: {e}");
        assert!(matches!(e, SerialArmError::PortBusy { .. }), "{e:?}");
        assert!(e.to_string().contains(&sim.pty));
        drop(arm);
        // Released on drop: a new session works.
        SerialArm::open(&sim.pty, default_limits(), &SerialConfig::default())
            .expect("open again after the first closed");
        sim.stop();
    });
}

/// A trajectory with an out-of-range pulse is refused before the port is
/// even opened: the simulated chip receives nothing and never pulses.
#[test]
fn out_of_limit_trajectory_is_refused_before_anything_moves() {
    if skip_without_firmware("out_of_limit_trajectory_is_refused_before_anything_moves") {
        return;
    }
    with_watchdog("limits", Duration::from_secs(30), || {
        let sim = Sim::start();
        let path = sim.dir.path().join("trajectory.csv");
        std::fs::write(
            &path,
            trajectory_csv(&[(0.0, [1500, 1500]), (0.033, [1500, 2600])]),
        )
        .expect("write");
        let e = load(&path, &Arm::default_arm()).expect_err("out of limits");
        println!("limits: {e}");
        assert!(
            // Refused while reading, at its line and column (line 3: the
            // second row).
            matches!(
                &e,
                PlayError::Trajectory(mimic::output::trajectory::TrajectoryError::Cell {
                    line: 3,
                    column,
                    ..
                }) if column == "pulse2_us"
            ) && e.to_string().contains("2600"),
            "{e:?}"
        );
        // Whatever play might have written is ahead of this request in the
        // pty: the chip was never configured, has no target and never
        // pulsed, and received nothing else (our HELLO is the first frame).
        let mut host = RawHost::open(&sim.pty);
        let st = host.status();
        let (stats, pulses) = sim.stop();
        println!("limits: {st:?}; {}", stats.line);
        assert!(
            !st.flags.configured() && !st.flags.active(),
            "the chip was configured or moved: {st:?}"
        );
        assert_eq!(
            (st.bad_frames, st.rejected, st.seq_gaps),
            (0, 0, 0),
            "{st:?}"
        );
        assert!(pulses.is_empty(), "{} pulses", pulses.len());
        assert_eq!(
            stats.bytes_in,
            host.sent.len() as u64,
            "bytes other than our status request: {}",
            stats.line
        );
    });
}

/// `play` at double speed: 4 s recorded at 15 fps are played in 2 s (at
/// 30 fps: above the servos' 50 Hz some frames could never be output).
#[test]
fn play_honours_speed() {
    if skip_without_firmware("play_honours_speed") {
        return;
    }
    with_watchdog("speed", Duration::from_secs(30), || {
        let sim = Sim::start();
        let path = sim.dir.path().join("trajectory.csv");
        let rows: Vec<(f64, [u16; 2])> = (0..60)
            .map(|k| (k as f64 / 15.0, [900 + 10 * k as u16, 2100 - 10 * k as u16]))
            .collect();
        std::fs::write(&path, trajectory_csv(&rows)).expect("write");
        let opts = PlayOptions {
            speed: 2.0,
            ..PlayOptions::default()
        };
        let arm = Arm::default_arm();
        let commands = load(&path, &arm).expect("load");
        let report = play("speed", &commands, &arm, &sim.pty, &opts, None, None)
            .expect("play")
            .report;
        let (stats, pulses) = sim.stop();
        let per = periods(&pulses);
        let timed: Vec<(f64, [u16; 2])> = rows.iter().map(|(t, p)| (t / 2.0, *p)).collect();
        let found = match_commands_timed(&timed, &per, 0.1);
        let missing = found.iter().filter(|f| f.is_none()).count() as u64;
        // (One more for a frame the simulator read late, as in the pacing
        // test; measured: 0 missing.)
        assert!(
            missing <= report.skipped + 2 * report.late_sends + 1 && missing <= 3,
            "{missing} of 60 frames not output"
        );
        // Measured: 0 skipped (`cargo test --release --test firmware
        // play_honours_speed -- --nocapture`).
        assert!(report.skipped <= 3, "{} of 60 skipped", report.skipped);
        // From the second frame: the first is on the pins already before
        // the movement starts, from the move to the start pose.
        let (Some(Some(first)), Some(Some(last))) = (found.get(1), found.last()) else {
            panic!("second or last frame not output");
        };
        let span_s = (per[*last].t_us - per[*first].t_us) as f64 * 1e-6;
        println!(
            "speed: frames 1..59, recorded over 3.867 s, played at 2x in {span_s:.3} s of simulated time; lateness mean {:.3} ms; {}",
            report.lateness.mean_s() * 1e3,
            stats.line
        );
        assert_eq!(report.sent + report.skipped, 60);
        // 1.933 s at 2x against 3.867 s at 1x, in simulated time. The
        // second and last frames' pulses each show 20–40 ms after their
        // frame: the span is exact to one PWM period either way; the
        // tolerance is two. Beyond that, a simulator slip (stalled by the
        // machine) takes simulated time out of the span, and a late send
        // of the last frame adds to it.
        // Measured (from the first frame, before the start pose was
        // approached): 1.960 or 1.980 s (7 ms short, 13 ms long) in 10 runs
        // (the "speed:" line). Was: ± 150 ms.
        let tolerance =
            2.0 * PERIOD_US as f64 * 1e-6 + stats.slip_ms * 1e-3 + report.lateness.max_s().max(0.0);
        assert!(
            (span_s - 58.0 / 30.0).abs() <= tolerance,
            "span {span_s:.3} s in simulated time, want 1.933 s ± {tolerance:.3} s"
        );
    });
}

/// A trajectory file with the fixed columns of `mimic::output::trajectory`.
pub fn trajectory_csv(rows: &[(f64, [u16; 2])]) -> String {
    let mut s = format!("{}\n", mimic::output::trajectory::header());
    let landmarks = ",".repeat(3 * mimic::output::trajectory::LANDMARKS);
    for (k, (t, p)) in rows.iter().enumerate() {
        s.push_str(&format!(
            "{k},{t:.6},1,,,1,,,,,,,{},{},,,,,{landmarks}\n",
            p[0], p[1]
        ));
    }
    s
}

#[test]
fn trajectory_without_pulse_columns_is_refused_before_opening_the_port() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("t.csv");
    std::fs::write(&path, "frame,t_s,detected\n0,0.0,1\n").expect("write");
    // The port does not exist either; the file is checked first.
    let e = load(&path, &Arm::default_arm()).expect_err("bad file");
    assert!(matches!(e, PlayError::Trajectory(_)), "{e:?}");
    assert!(e.to_string().contains("t.csv"), "{e}");
    let commands = [mimic::output::trajectory::Command {
        frame: 0,
        t_s: 0.0,
        pulse_us: [1500, 1500],
    }];
    let e = play(
        "t.csv",
        &commands,
        &Arm::default_arm(),
        "/dev/null",
        &PlayOptions {
            speed: 0.0,
            ..PlayOptions::default()
        },
        None,
        None,
    )
    .expect_err("bad speed");
    assert!(matches!(e, PlayError::Speed { .. }));
}

#[test]
fn missing_port_is_named() {
    let e = SerialArm::open("/dev/ttyMIMIC9", default_limits(), &SerialConfig::default())
        .expect_err("missing");
    assert_eq!(
        e.to_string(),
        "serial port /dev/ttyMIMIC9 does not exist (is the arm plugged in? `mimic ports` lists the ports)"
    );
}

/// A fake device on a pseudo-terminal: `answer` maps each frame the host
/// sends to the bytes to reply (or none).
fn fake_device(
    mut answer: impl FnMut(&Frame) -> Option<Vec<u8>> + Send + 'static,
    noise: bool,
) -> (String, Arc<AtomicBool>, std::thread::JoinHandle<usize>) {
    let (mut master, slave) = TTYPort::pair().expect("pty pair");
    let name = slave.name().expect("pty name");
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    master
        .set_timeout(Duration::from_millis(10))
        .expect("timeout");
    let h = std::thread::spawn(move || {
        // Closing the last slave descriptor removes /dev/pts/N: keep one.
        let _slave = slave;
        let mut dec = Decoder::new();
        let mut buf = [0u8; 256];
        let mut received = 0usize;
        let mut x = 0x1234_5678u32;
        while !stop2.load(Ordering::Relaxed) {
            if noise {
                // What a device at another baud rate looks like: bytes, but
                // never a frame.
                let junk: Vec<u8> = (0..16)
                    .map(|_| {
                        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                        (x >> 24) as u8 | 1
                    })
                    .collect();
                let _ = master.write_all(&junk);
            }
            match master.read(&mut buf) {
                Ok(n) => {
                    received += n;
                    for &b in &buf[..n] {
                        if let Some(Ok(f)) = dec.push(b) {
                            if let Some(reply) = answer(&f) {
                                let _ = master.write_all(&reply);
                            }
                        }
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(_) => break,
            }
        }
        received
    });
    (name, stop, h)
}

fn hello_reply(seq: u16, version: u8) -> Vec<u8> {
    Frame::new(
        seq,
        Message::HelloReply(HelloReply {
            version,
            firmware: FirmwareVersion {
                major: 9,
                minor: 9,
                patch: 9,
            },
            joints: 2,
            period_us: 20000,
            min_us: 400,
            max_us: 2600,
            watchdog_max_ms: 10000,
        }),
    )
    .to_wire()
    .expect("encode")
}

#[test]
fn silent_device_fails_the_handshake_within_its_timeout() {
    with_watchdog("silent", Duration::from_secs(30), || {
        let (port, stop, h) = fake_device(|_| None, false);
        let t = Instant::now();
        let e = SerialArm::open(&port, default_limits(), &SerialConfig::default())
            .expect_err("no answer");
        let took = t.elapsed();
        stop.store(true, Ordering::Relaxed);
        let received = h.join().expect("fake device");
        println!(
            "silent device: {e} (after {:.2} s; {received} bytes of HELLOs)",
            took.as_secs_f64()
        );
        assert!(
            matches!(e, SerialArmError::NoAnswer { noise_bytes: 0, baud: 115_200, waited, .. } if waited >= Duration::from_secs(2)),
            "{e:?}"
        );
        assert!(
            e.to_string().contains("is the mimic firmware flashed"),
            "{e}"
        );
        assert!(received > 10, "the host should have kept asking");
    });
}

#[test]
fn noisy_device_suggests_a_wrong_baud_rate() {
    with_watchdog("noisy", Duration::from_secs(30), || {
        let (port, stop, h) = fake_device(|_| None, true);
        let cfg = SerialConfig {
            baud: 9600,
            ..SerialConfig::default()
        };
        let e = SerialArm::open(&port, default_limits(), &cfg).expect_err("noise only");
        stop.store(true, Ordering::Relaxed);
        let _ = h.join();
        println!("noisy device: {e}");
        assert!(
            matches!(e, SerialArmError::NoAnswer { noise_bytes, .. } if noise_bytes > 0),
            "{e:?}"
        );
        assert!(e.to_string().contains("wrong baud rate"), "{e}");
        assert!(e.to_string().contains("9600 baud"), "{e}");
    });
}

#[test]
fn firmware_version_mismatch_is_refused() {
    with_watchdog("version", Duration::from_secs(30), || {
        let (port, stop, h) = fake_device(
            |f| matches!(f.msg, Message::Hello { .. }).then(|| hello_reply(f.seq, 99)),
            false,
        );
        let e = SerialArm::open(&port, default_limits(), &SerialConfig::default())
            .expect_err("mismatch");
        stop.store(true, Ordering::Relaxed);
        let _ = h.join();
        println!("version mismatch: {e}");
        assert!(
            matches!(
                e,
                SerialArmError::VersionMismatch {
                    device: 99,
                    host: 1,
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(e.to_string().contains("9.9.9"));
    });
}

#[test]
fn refused_configuration_is_reported() {
    with_watchdog("config", Duration::from_secs(30), || {
        let (port, stop, h) = fake_device(
            |f| match f.msg {
                Message::Hello { .. } => Some(hello_reply(f.seq, 1)),
                Message::Config(_) => Some(
                    Frame::new(
                        f.seq,
                        Message::Status(Status {
                            reply_to: MsgType::Config as u8,
                            result: Outcome::BadValue,
                            flags: StatusFlags(0),
                            last_seq: 0,
                            bad_frames: 0,
                            rejected: 1,
                            clamped: 0,
                            seq_gaps: 0,
                            watchdog_trips: 0,
                            time_us: 0,
                            out: Pulses::from([0, 0]),
                        }),
                    )
                    .to_wire()
                    .expect("encode"),
                ),
                _ => None,
            },
            false,
        );
        let e = SerialArm::open(&port, default_limits(), &SerialConfig::default())
            .expect_err("refused");
        stop.store(true, Ordering::Relaxed);
        let _ = h.join();
        assert!(
            matches!(
                e,
                SerialArmError::ConfigRefused {
                    outcome: Outcome::BadValue,
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .ends_with("refused the configuration: value out of range"),
            "{e}"
        );
    });
}

/// `mirror --serial`'s link ([`LiveLink`]) starts gently too: with the arm
/// left at a pose by an earlier session, the first live command, far from
/// it, is approached at the arm file's approach speed (the default arm's
/// 30 °/s: 6 µs per 20 ms period on the pins), and the commands that
/// follow are sent as they come.
#[test]
fn live_sink_approaches_the_first_command_gently() {
    if skip_without_firmware("live_sink_approaches_the_first_command_gently") {
        return;
    }
    with_watchdog("live approach", Duration::from_secs(60), || {
        let sim = Sim::start();
        let a = [1000u16, 1500u16];
        let mut before =
            SerialArm::open(&sim.pty, default_limits(), &SerialConfig::default()).expect("open");
        before.send_target(a).expect("send");
        std::thread::sleep(Duration::from_millis(100));
        before.finish().expect("finish");
        let mut live = live_link(sim.pty.clone());
        let cmds: Vec<[u16; 2]> = (0..30).map(|k| [1300 + 2 * k as u16, 1400]).collect();
        let t0 = Instant::now();
        for (k, c) in cmds.iter().enumerate() {
            let msg = command(k, *c);
            live.send(&msg).expect("send");
            if k == 0 {
                println!(
                    "live approach: the first send took {:.2} s",
                    t0.elapsed().as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(33));
        }
        let report = live.finish().expect("the arm acknowledged the commands");
        let (_, pulses) = sim.stop();
        let per = periods(&pulses);
        let start = per.iter().position(|p| p.whole_us() != a).expect("moved");
        let arrive = per
            .iter()
            .position(|p| p.whole_us() == cmds[0])
            .expect("the first command on the pins");
        let ramp = &per[start - 1..=arrive];
        let step = mimic::arm::playback::approach_step_us(&Arm::default_arm());
        println!(
            "live approach: {a:?} → {:?} µs in {} periods, largest change {} µs per period (limit {step}); \
             {} commands sent",
            cmds[0],
            ramp.len() - 1,
            largest_step_us(ramp),
            report.sent
        );
        assert_eq!(step, 6);
        assert!(largest_step_us(ramp) <= step);
        // 300 µs at 6 µs per period.
        assert_eq!(ramp.len() - 1, 50);
        assert_eq!(report.sent, 30);
        assert_eq!(per[per.len() - 1].whole_us(), cmds[29]);
    });
}
