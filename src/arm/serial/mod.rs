//! The arm over a serial port: the host end of the firmware in `firmware/`.
//!
//! The paper's stage 7 runs on a laptop that sends the command sequence over
//! USB serial to an Arduino, paced at the video's frame rate. [`SerialArm`]
//! is that link, made robust enough to leave running
//! ([`crate::arm::playback::play`] plays a learned movement through it):
//!
//! * **open** the port (8N1, default 115200 baud) and fail with a one-line
//!   message naming it when it is missing, busy, not permitted or not a
//!   serial port ([`SerialArmError`]);
//! * **handshake**: HELLO until the firmware answers (an Uno resets when the
//!   port opens, and its bootloader runs first), within 2 s or a clear error
//!   that says whether anything at all came back (noise suggests a wrong baud
//!   rate); refuse a firmware speaking another protocol version;
//! * **configure** the joint limits from the arm file (each servo's
//!   `min_us..max_us`), the link watchdog and the optional speed limit;
//! * **send** one target per frame at absolute deadlines (start + tₖ, so
//!   lateness never accumulates into drift) and measure how late each send
//!   was ([`Lateness`]);
//! * read the firmware's **acknowledgements and status** on a background
//!   thread: refused frames, the device's counters of bad frames and clamped
//!   values, watchdog reports, the round trip, the device clock;
//! * **reconnect** when the port disappears (cable pulled): the firmware's
//!   watchdog holds the arm meanwhile; the host reports the loss, skips the
//!   frames whose time passes, reopens the port when it comes back and goes
//!   on with the frame that is due;
//! * **move gently** ([`SerialArm::approach`]): from where the firmware says
//!   the arm is to a pose, under a lower speed limit set for the move
//!   ([`SerialArm::set_max_step_us`], a CONFIG at run time); and **hold**
//!   at once ([`SerialArm::hold`]: the present output sent as the target).

mod error;
mod lateness;
mod link;
mod moves;
mod port;
mod report;

pub use error::SerialArmError;
pub use lateness::{Lateness, DRIFT_WINDOW};
pub use moves::{Approach, APPROACH_RESEND};
pub use port::{check_port, list_ports, PortInfo};
pub use report::{LinkEvent, LinkReport, Observer, Outage, Sent, LATE_SEND_S};

use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{RecvTimeoutError, TryRecvError};
use serialport::{SerialPort, TTYPort};

use crate::arm::protocol::{
    Config, Decoder, Frame, HelloReply, Message, MsgType, Outcome, PerJoint, PulseRange, Pulses,
    Status, PROTOCOL_VERSION,
};
use crate::arm::Arm;

use error::lost_reason;
use link::{
    await_frame, read_loop, write_frame, DeviceClock, Incoming, Link, LinkFailure, Traffic,
    READ_POLL,
};
use port::open_port;

/// Default baud rate of the firmware (`make -C firmware BAUD=…` changes it).
pub const DEFAULT_BAUD: u32 = 115_200;
/// Joints of the arms mimic drives.
pub const JOINTS: usize = 2;
pub(crate) const JOINT_NAMES: [&str; JOINTS] = ["shoulder", "elbow"];

/// Link settings. [`Default`] suits an Uno or Nano running the mimic
/// firmware.
#[derive(Clone, Debug, PartialEq)]
pub struct SerialConfig {
    pub baud: u32,
    /// Give up the handshake after this long (it includes the Uno's reset).
    pub handshake_timeout: Duration,
    /// HELLO is repeated this often until answered.
    pub hello_interval: Duration,
    /// How long to wait for the answer to CONFIG or a status request.
    pub reply_timeout: Duration,
    /// The firmware holds the last position after this long without a
    /// target (raised automatically for slow playback, see [`crate::arm::playback::play`]).
    pub watchdog_ms: u16,
    /// Largest pulse change per 20 ms PWM period, µs; 0 = no speed limit
    /// (the command line sets it from the arm file's joint speeds:
    /// [`crate::arm::playback::PlayOptions::for_arm`]).
    pub max_step_us: u16,
    /// After the port disappears, keep trying to reopen it this long before
    /// failing with [`SerialArmError::Disconnected`]; `None` fails at once.
    pub reconnect_timeout: Option<Duration>,
    /// Pause between reopening attempts.
    pub reconnect_interval: Duration,
}

impl Default for SerialConfig {
    fn default() -> Self {
        SerialConfig {
            baud: DEFAULT_BAUD,
            handshake_timeout: Duration::from_secs(2),
            hello_interval: Duration::from_millis(100),
            reply_timeout: Duration::from_millis(500),
            watchdog_ms: 250,
            max_step_us: 0,
            reconnect_timeout: Some(Duration::from_secs(10)),
            reconnect_interval: Duration::from_millis(200),
        }
    }
}

/// The pulse ranges of the arm's servos, which the firmware enforces.
pub fn arm_limits(arm: &Arm) -> [PulseRange; JOINTS] {
    [
        PulseRange {
            min_us: arm.shoulder_servo.min_us,
            max_us: arm.shoulder_servo.max_us,
        },
        PulseRange {
            min_us: arm.elbow_servo.min_us,
            max_us: arm.elbow_servo.max_us,
        },
    ]
}

/// Send times remembered for the round-trip measurement.
const ACK_RING: usize = 64;

/// The serial arm sink. See the [module documentation](self).
pub struct SerialArm {
    port_name: String,
    cfg: SerialConfig,
    limits: [PulseRange; JOINTS],
    link: Option<Link>,
    device: HelloReply,
    seq: u16,
    sent_at: [(u16, Option<Instant>); ACK_RING],
    report: LinkReport,
    ack_sum_s: f64,
    ack_count: u64,
    clock: Option<DeviceClock>,
    down: Option<DownState>,
    observer: Option<Observer>,
}

struct DownState {
    since: Instant,
    reason: String,
    skipped: u64,
    next_attempt: Instant,
}

impl std::fmt::Debug for SerialArm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialArm")
            .field("port", &self.port_name)
            .field("connected", &self.link.is_some())
            .field("firmware", &self.device.firmware)
            .field("sent", &self.report.sent)
            .finish_non_exhaustive()
    }
}

/// Everything [`SerialArm::connect`] establishes.
struct Connected {
    port: TTYPort,
    hello: HelloReply,
}

impl SerialArm {
    /// Opens `port`, handshakes and configures the joint limits `limits`
    /// (shoulder, elbow).
    pub fn open(
        port: &str,
        limits: [PulseRange; JOINTS],
        cfg: &SerialConfig,
    ) -> Result<Self, SerialArmError> {
        let mut seq = 0u16;
        let c = Self::connect(port, &limits, cfg, &mut seq)?;
        let mut arm = SerialArm {
            port_name: port.to_string(),
            cfg: cfg.clone(),
            limits,
            link: None,
            device: c.hello,
            seq,
            sent_at: [(0, None); ACK_RING],
            report: LinkReport {
                port: port.to_string(),
                firmware: c.hello.firmware,
                sent: 0,
                acked: 0,
                refused: 0,
                skipped: 0,
                lateness: Lateness::default(),
                late_sends: 0,
                ack_mean_s: 0.0,
                ack_max_s: 0.0,
                bad_frames_received: 0,
                device: None,
                watchdog_reports: 0,
                outages: Vec::new(),
                device_clock_ratio: None,
            },
            ack_sum_s: 0.0,
            ack_count: 0,
            clock: None,
            down: None,
            observer: None,
        };
        arm.start_reader(c.port)?;
        tracing::info!(port, firmware = %c.hello.firmware, baud = cfg.baud, "arm connected");
        Ok(arm)
    }

    /// [`open`](Self::open) with the limits of the arm file's servos.
    pub fn open_for_arm(port: &str, arm: &Arm, cfg: &SerialConfig) -> Result<Self, SerialArmError> {
        Self::open(port, arm_limits(arm), cfg)
    }

    /// Receives [`LinkEvent`]s as they happen (from the sending thread).
    pub fn set_observer(&mut self, f: impl FnMut(&LinkEvent) + Send + 'static) {
        self.observer = Some(Box::new(f));
        let e = LinkEvent::Connected {
            port: self.port_name.clone(),
            firmware: self.device.firmware,
        };
        self.emit(e);
    }

    pub fn port(&self) -> &str {
        &self.port_name
    }

    /// The firmware's answer to the handshake.
    pub fn device(&self) -> &HelloReply {
        &self.device
    }

    /// Whether the link is up (false during an outage).
    pub fn is_connected(&self) -> bool {
        self.link.is_some()
    }

    /// The report so far (see also [`finish`](Self::finish)).
    pub fn report(&self) -> &LinkReport {
        &self.report
    }

    fn next_seq(seq: &mut u16) -> u16 {
        *seq = seq.wrapping_add(1);
        *seq
    }

    fn connect(
        name: &str,
        limits: &[PulseRange; JOINTS],
        cfg: &SerialConfig,
        seq: &mut u16,
    ) -> Result<Connected, SerialArmError> {
        let mut port = open_port(name, cfg.baud)?;
        let io_err = |source: io::Error| SerialArmError::Io {
            port: name.into(),
            source,
        };
        // A 0x00 first: a delimiter for the firmware, and to the Uno's
        // optiboot bootloader (which listens for ~1 s after the reset that
        // opening the port causes) a sync error that makes it start the
        // sketch at once instead of reading our frames as commands.
        port.write_all(&[0, 0]).map_err(io_err)?;

        let start = Instant::now();
        let give_up = start + cfg.handshake_timeout;
        let mut decoder = Decoder::new();
        let mut traffic = Traffic::default();
        let mut asked: Vec<u16> = Vec::new();
        let hello = loop {
            let now = Instant::now();
            if now >= give_up {
                return Err(SerialArmError::NoAnswer {
                    port: name.into(),
                    baud: cfg.baud,
                    waited: now - start,
                    noise_bytes: traffic.noise(),
                });
            }
            let s = Self::next_seq(seq);
            asked.push(s);
            write_frame(
                &mut port,
                &Frame::new(
                    s,
                    Message::Hello {
                        version: PROTOCOL_VERSION,
                    },
                ),
            )
            .map_err(|e| e.into_error(name))?;
            let until = (now + cfg.hello_interval).min(give_up);
            let got = await_frame(&mut port, &mut decoder, until, &mut traffic, |f| {
                matches!(f.msg, Message::HelloReply(_)) && asked.contains(&f.seq)
            })
            .map_err(io_err)?;
            if let Some(Frame {
                msg: Message::HelloReply(h),
                ..
            }) = got
            {
                break h;
            }
        };
        tracing::debug!(
            port = name,
            waited_ms = start.elapsed().as_millis() as u64,
            hellos = asked.len(),
            "handshake answered"
        );
        if hello.version != PROTOCOL_VERSION {
            return Err(SerialArmError::VersionMismatch {
                port: name.into(),
                device: hello.version,
                host: PROTOCOL_VERSION,
                firmware: hello.firmware,
            });
        }
        if usize::from(hello.joints) != JOINTS {
            return Err(SerialArmError::JointCount {
                port: name.into(),
                device: hello.joints,
                host: JOINTS,
            });
        }
        for (joint, r) in JOINT_NAMES.iter().zip(limits) {
            if r.min_us < hello.min_us || r.max_us > hello.max_us || r.min_us > r.max_us {
                return Err(SerialArmError::LimitsUnsupported {
                    port: name.into(),
                    joint,
                    min_us: r.min_us,
                    max_us: r.max_us,
                    device_min_us: hello.min_us,
                    device_max_us: hello.max_us,
                });
            }
        }
        let watchdog_ms = cfg.watchdog_ms.min(hello.watchdog_max_ms);
        let s = Self::next_seq(seq);
        let config = Frame::new(
            s,
            Message::Config(Config {
                watchdog_ms,
                max_step_us: cfg.max_step_us,
                limits: PerJoint::from(*limits),
            }),
        );
        write_frame(&mut port, &config).map_err(|e| e.into_error(name))?;
        let got = await_frame(
            &mut port,
            &mut decoder,
            Instant::now() + cfg.reply_timeout,
            &mut traffic,
            |f| f.seq == s && matches!(f.msg, Message::Status(st) if st.reply_to() == Some(MsgType::Config)),
        )
        .map_err(io_err)?;
        match got {
            Some(Frame {
                msg: Message::Status(st),
                ..
            }) if st.result == Outcome::Ok => {}
            Some(Frame {
                msg: Message::Status(st),
                ..
            }) => {
                return Err(SerialArmError::ConfigRefused {
                    port: name.into(),
                    outcome: st.result,
                })
            }
            _ => {
                return Err(SerialArmError::Timeout {
                    port: name.into(),
                    what: "the configuration",
                    waited: cfg.reply_timeout,
                })
            }
        }
        tracing::debug!(
            port = name,
            watchdog_ms,
            max_step_us = cfg.max_step_us,
            "arm configured"
        );
        Ok(Connected { port, hello })
    }

    fn start_reader(&mut self, mut port: TTYPort) -> Result<(), SerialArmError> {
        let mut reader_port = port.try_clone_native().map_err(|e| SerialArmError::Io {
            port: self.port_name.clone(),
            source: e.into(),
        })?;
        let set_timeout = |p: &mut TTYPort, t| {
            p.set_timeout(t).map_err(|e| SerialArmError::Io {
                port: self.port_name.clone(),
                source: e.into(),
            })
        };
        set_timeout(&mut reader_port, READ_POLL)?;
        // Writes normally take microseconds; a write blocked this long means
        // the device no longer drains the port.
        set_timeout(&mut port, Duration::from_millis(500))?;
        let (tx, rx) = crossbeam_channel::unbounded();
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = Arc::clone(&stop);
        let name = self.port_name.clone();
        let reader = std::thread::Builder::new()
            .name("mimic-serial-rx".into())
            .spawn(move || read_loop(reader_port, tx, stop2))
            .map_err(|source| SerialArmError::Io { port: name, source })?;
        self.link = Some(Link {
            port,
            rx,
            stop,
            reader: Some(reader),
        });
        Ok(())
    }

    fn emit(&mut self, e: LinkEvent) {
        if let Some(f) = self.observer.as_mut() {
            f(&e);
        }
    }

    /// Processes everything the reader thread received so far.
    pub fn poll(&mut self) {
        loop {
            let item = match self.link.as_ref().map(|l| l.rx.try_recv()) {
                Some(Ok(item)) => item,
                Some(Err(TryRecvError::Empty)) | None => return,
                Some(Err(TryRecvError::Disconnected)) => Incoming::Lost("reader stopped".into()),
            };
            self.handle(item);
        }
    }

    fn handle(&mut self, item: Incoming) {
        match item {
            Incoming::Frame(f, at) => self.handle_frame(f, at),
            Incoming::Bad(e) => {
                self.report.bad_frames_received += 1;
                tracing::debug!(port = %self.port_name, error = %e, "bad frame from the arm");
            }
            Incoming::Lost(reason) => self.lose(reason),
        }
    }

    fn handle_frame(&mut self, f: Frame, now: Instant) {
        let Message::Status(st) = f.msg else {
            return; // stray HELLO_REPLY after a retried HELLO, or an echo
        };
        match &mut self.clock {
            Some(c) => c.update(now, st.time_us),
            None => {
                self.clock = Some(DeviceClock {
                    host0: now,
                    last_dev: st.time_us,
                    dev_elapsed_us: 0,
                    host_elapsed: Duration::ZERO,
                })
            }
        }
        self.report.device_clock_ratio = self.clock.as_ref().and_then(DeviceClock::ratio);
        self.report.device = Some(st);
        match st.reply_to() {
            Some(MsgType::Target) => {
                if st.result == Outcome::Ok {
                    self.report.acked += 1;
                }
                let slot = &mut self.sent_at[usize::from(f.seq) % ACK_RING];
                if slot.0 == f.seq {
                    if let Some(t) = slot.1.take() {
                        let rtt = now.saturating_duration_since(t).as_secs_f64();
                        self.ack_sum_s += rtt;
                        self.ack_count += 1;
                        self.report.ack_max_s = self.report.ack_max_s.max(rtt);
                        self.report.ack_mean_s = self.ack_sum_s / self.ack_count as f64;
                    }
                }
            }
            None if st.reply_to == 0 && st.flags.watchdog() => {
                self.report.watchdog_reports += 1;
                tracing::info!(port = %self.port_name, "arm watchdog tripped: holding position");
                self.emit(LinkEvent::WatchdogTripped { holding_us: st.out });
            }
            _ => {}
        }
        if st.result != Outcome::Ok {
            self.report.refused += 1;
            tracing::warn!(port = %self.port_name, seq = f.seq, outcome = %st.result, "arm refused a frame");
            self.emit(LinkEvent::Refused {
                seq: f.seq,
                outcome: st.result,
            });
        }
    }

    fn lose(&mut self, reason: String) {
        if self.link.take().is_none() {
            return;
        }
        tracing::warn!(port = %self.port_name, reason = %reason, "arm link lost; the arm holds its position");
        let now = Instant::now();
        self.down = Some(DownState {
            since: now,
            reason: reason.clone(),
            skipped: 0,
            next_attempt: now,
        });
        self.emit(LinkEvent::Lost { reason });
    }

    /// During an outage: tries to reopen the port when an attempt is due.
    /// Errors once the outage has lasted longer than `reconnect_timeout`.
    fn try_reconnect(&mut self) -> Result<(), SerialArmError> {
        let Some(down) = self.down.as_mut() else {
            return Ok(());
        };
        let now = Instant::now();
        let waited = now.saturating_duration_since(down.since);
        match self.cfg.reconnect_timeout {
            Some(limit) if waited <= limit => {}
            _ => {
                return Err(SerialArmError::Disconnected {
                    port: self.port_name.clone(),
                    reason: down.reason.clone(),
                    waited,
                })
            }
        }
        if now < down.next_attempt {
            return Ok(());
        }
        down.next_attempt = now + self.cfg.reconnect_interval;
        let mut seq = self.seq;
        let attempt = Self::connect(&self.port_name, &self.limits, &self.cfg, &mut seq);
        self.seq = seq;
        match attempt {
            Ok(c) => {
                let down = self.down.take();
                self.device = c.hello;
                self.report.firmware = c.hello.firmware;
                // A real board resets when its port opens: its clock restarts.
                self.clock = None;
                self.start_reader(c.port)?;
                if let Some(d) = down {
                    let after = d.since.elapsed();
                    tracing::info!(port = %self.port_name, after_ms = after.as_millis() as u64, skipped = d.skipped, "arm link back");
                    self.report.outages.push(Outage {
                        reason: d.reason,
                        duration: after,
                        skipped: d.skipped,
                    });
                    self.emit(LinkEvent::Reconnected {
                        after,
                        skipped: d.skipped,
                    });
                }
                Ok(())
            }
            // Still gone (or not answering yet): try again later.
            Err(e) => {
                tracing::debug!(port = %self.port_name, error = %e, "reconnect attempt failed");
                Ok(())
            }
        }
    }

    /// The error for "the link is down" (now, or at the end of a run).
    fn disconnected(&self) -> SerialArmError {
        let (reason, since) = self.down.as_ref().map_or_else(
            || ("link closed".to_string(), Instant::now()),
            |d| (d.reason.clone(), d.since),
        );
        SerialArmError::Disconnected {
            port: self.port_name.clone(),
            reason,
            waited: since.elapsed(),
        }
    }

    fn skip(&mut self) -> Sent {
        self.report.skipped += 1;
        if let Some(d) = self.down.as_mut() {
            d.skipped += 1;
        }
        Sent::Skipped
    }

    /// Sends one target now. During an outage, tries to reconnect and
    /// returns [`Sent::Skipped`] while the port is still gone.
    pub fn send_target(&mut self, pulses_us: [u16; JOINTS]) -> Result<Sent, SerialArmError> {
        self.poll();
        if self.link.is_none() {
            self.try_reconnect()?;
            if self.link.is_none() {
                return Ok(self.skip());
            }
        }
        let seq = Self::next_seq(&mut self.seq);
        let frame = Frame::new(seq, Message::Target(Pulses::from(pulses_us)));
        let result = match self.link.as_mut() {
            Some(link) => write_frame(&mut link.port, &frame),
            None => return Ok(self.skip()),
        };
        match result {
            Ok(()) => {
                self.sent_at[usize::from(seq) % ACK_RING] = (seq, Some(Instant::now()));
                self.report.sent += 1;
                Ok(Sent::Frame(seq))
            }
            Err(LinkFailure::Io(e)) => {
                self.lose(lost_reason(&e));
                Ok(self.skip())
            }
            Err(e) => Err(e.into_error(&self.port_name)),
        }
    }

    /// Sleeps until `deadline`, sends the target and records how late the
    /// send was.
    pub fn send_at(
        &mut self,
        deadline: Instant,
        pulses_us: [u16; JOINTS],
    ) -> Result<Sent, SerialArmError> {
        self.poll();
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let sent = self.send_target(pulses_us)?;
        if let Sent::Frame(seq) = sent {
            let done = Instant::now();
            let late = if done >= deadline {
                (done - deadline).as_secs_f64()
            } else {
                -(deadline - done).as_secs_f64()
            };
            self.report.lateness.record(deadline, late);
            if late > LATE_SEND_S {
                self.report.late_sends += 1;
                tracing::debug!(seq, late_us = (late * 1e6) as i64, "target sent late");
            } else {
                tracing::trace!(seq, late_us = (late * 1e6) as i64, "target sent");
            }
        }
        Ok(sent)
    }

    /// Plays `(t_s, pulses)` pairs, `t_s` in seconds from now, each at its
    /// absolute deadline. A frame whose successor is already due is skipped
    /// rather than sent late (after an outage the arm rejoins the schedule
    /// instead of rushing through the backlog). Every frame lasts until its
    /// successor is due, and the last one as long as the one before it: what
    /// comes next (a move to rest, the next lap) starts from the movement's
    /// end, not from wherever the servos were on their way to it. Stops
    /// early, without error, when `cancel` becomes true.
    pub fn send_paced<I>(
        &mut self,
        frames: I,
        cancel: Option<&AtomicBool>,
    ) -> Result<(), SerialArmError>
    where
        I: IntoIterator<Item = (f64, [u16; JOINTS])>,
    {
        let start = Instant::now();
        let mut it = frames.into_iter().peekable();
        let mut last: Option<(f64, f64)> = None;
        while let Some((t_s, pulses)) = it.next() {
            if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                return Ok(());
            }
            let lasts = last.map_or(0.0, |(_, prev)| t_s - prev);
            last = Some((t_s + lasts.max(0.0), t_s));
            let deadline = at_offset(start, t_s);
            if let Some(&(t_next, _)) = it.peek() {
                let next = at_offset(start, t_next);
                if Instant::now() >= next {
                    self.poll();
                    if self.link.is_none() {
                        self.try_reconnect()?;
                    }
                    self.skip();
                    continue;
                }
            }
            // Asleep in short naps, so that a cancel stops the sending
            // within one nap even between frames far apart.
            if !sleep_until(deadline, cancel) {
                return Ok(());
            }
            self.send_at(deadline, pulses)?;
        }
        if let Some((end, _)) = last {
            sleep_until(at_offset(start, end), cancel);
            self.poll();
        }
        Ok(())
    }

    /// Asks for the device's status and waits for the answer.
    pub fn request_status(&mut self) -> Result<Status, SerialArmError> {
        self.request(
            Message::StatusRequest,
            MsgType::StatusRequest,
            "a status request",
        )
    }

    /// The speed limit the firmware was last configured with (µs per
    /// 20 ms PWM period, 0 = none).
    pub fn max_step_us(&self) -> u16 {
        self.cfg.max_step_us
    }

    /// Changes the firmware's speed limit (largest pulse change per 20 ms
    /// PWM period, 0 = none) with a new CONFIG; the joint limits and the
    /// watchdog stay. A reconnect configures the new limit too.
    pub fn set_max_step_us(&mut self, max_step_us: u16) -> Result<(), SerialArmError> {
        let config = Message::Config(Config {
            watchdog_ms: self.cfg.watchdog_ms.min(self.device.watchdog_max_ms),
            max_step_us,
            limits: PerJoint::from(self.limits),
        });
        let st = self.request(config, MsgType::Config, "the configuration")?;
        if st.result != Outcome::Ok {
            return Err(SerialArmError::ConfigRefused {
                port: self.port_name.clone(),
                outcome: st.result,
            });
        }
        self.cfg.max_step_us = max_step_us;
        tracing::debug!(port = %self.port_name, max_step_us, "speed limit set");
        Ok(())
    }

    /// Sends `msg` and waits for the STATUS that answers it.
    fn request(
        &mut self,
        msg: Message,
        reply: MsgType,
        what: &'static str,
    ) -> Result<Status, SerialArmError> {
        self.poll();
        let seq = Self::next_seq(&mut self.seq);
        let waited = self.cfg.reply_timeout;
        let port = self.port_name.clone();
        let timeout = move || SerialArmError::Timeout {
            port: port.clone(),
            what,
            waited,
        };
        let Some(link) = self.link.as_mut() else {
            return Err(self.disconnected());
        };
        if let Err(e) = write_frame(&mut link.port, &Frame::new(seq, msg)) {
            let e = e.into_error(&self.port_name);
            self.lose(e.to_string());
            return Err(e);
        }
        let until = Instant::now() + waited;
        loop {
            let Some(link) = self.link.as_ref() else {
                return Err(self.disconnected());
            };
            let left = until.saturating_duration_since(Instant::now());
            let item = match link.rx.recv_timeout(left) {
                Ok(item) => item,
                Err(RecvTimeoutError::Timeout) => return Err(timeout()),
                Err(RecvTimeoutError::Disconnected) => Incoming::Lost("reader stopped".into()),
            };
            if let Incoming::Frame(
                Frame {
                    seq: s,
                    msg: Message::Status(st),
                },
                _,
            ) = &item
            {
                if *s == seq && st.reply_to() == Some(reply) {
                    let st = *st;
                    self.handle(item);
                    return Ok(st);
                }
            }
            self.handle(item);
        }
    }

    /// Ends the run: waits (up to `reply_timeout`) for the last
    /// acknowledgements, fetches the device's final status and returns the
    /// report. Fails if the link is down at the end.
    pub fn finish(mut self) -> Result<LinkReport, SerialArmError> {
        self.poll();
        if self.down.is_some() {
            return Err(self.disconnected());
        }
        let until = Instant::now() + self.cfg.reply_timeout;
        while self.report.acked + self.report.refused < self.report.sent && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(2));
            self.poll();
        }
        self.request_status()?;
        Ok(self.report.clone())
    }
}

/// Sleeps until `deadline` in naps of at most 10 ms, checking `cancel`
/// between them; false if it was cancelled.
fn sleep_until(deadline: Instant, cancel: Option<&AtomicBool>) -> bool {
    loop {
        if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return false;
        }
        let now = Instant::now();
        if now >= deadline {
            return true;
        }
        std::thread::sleep((deadline - now).min(Duration::from_millis(10)));
    }
}

/// `start + t_s`, for any `t_s`: negative or NaN is `start`, absurdly large
/// is clamped (about 11 days) instead of overflowing.
fn at_offset(start: Instant, t_s: f64) -> Instant {
    let t = if t_s.is_finite() {
        t_s.clamp(0.0, 1e6)
    } else if t_s > 0.0 {
        1e6
    } else {
        0.0
    };
    start + Duration::from_secs_f64(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_never_overflow() {
        let t0 = Instant::now();
        assert_eq!(at_offset(t0, -1.0), t0);
        assert_eq!(at_offset(t0, f64::NAN), t0);
        assert_eq!(at_offset(t0, 0.5), t0 + Duration::from_millis(500));
        assert_eq!(
            at_offset(t0, f64::INFINITY),
            t0 + Duration::from_secs(1_000_000)
        );
        assert_eq!(at_offset(t0, 1e300), t0 + Duration::from_secs(1_000_000));
    }

    #[test]
    fn missing_port_is_a_clear_error() {
        let e = SerialArm::open(
            "/dev/mimic-no-such-port",
            [PulseRange::default(); 2],
            &SerialConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(e, SerialArmError::PortMissing { .. }));
        assert!(e
            .to_string()
            .starts_with("serial port /dev/mimic-no-such-port does not exist"));
    }

    #[test]
    fn not_a_serial_port_is_a_clear_error() {
        let e = SerialArm::open(
            "/dev/null",
            [PulseRange::default(); 2],
            &SerialConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(e, SerialArmError::Open { .. }), "{e}");
        assert!(e.to_string().contains("/dev/null"));
    }
}
