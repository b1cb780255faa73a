//! The arm over a serial port: the host end of the firmware in `firmware/`.
//!
//! The paper's stage 7 runs on a laptop that sends the command sequence over
//! USB serial to an Arduino, paced at the video's frame rate. [`SerialArm`]
//! is that link, made robust enough to leave running:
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
//!
//! [`crate::arm::playback::play`] plays a learned movement through all of this.

use std::io::{self, Read, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TryRecvError};
use serialport::{ClearBuffer, SerialPort, SerialPortType, TTYPort};
use thiserror::Error;

use crate::arm::protocol::{
    Config, Decoder, EncodeError, FirmwareVersion, Frame, FrameError, HelloReply, Message, MsgType,
    Outcome, PerJoint, PulseRange, Pulses, Status, MAX_WIRE, PROTOCOL_VERSION,
};
use crate::arm::Arm;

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

/// Why the arm link failed. Every message names the port.
#[derive(Debug, Error)]
pub enum SerialArmError {
    #[error(
        "serial port {port} does not exist (is the arm plugged in? `mimic ports` lists the ports)"
    )]
    PortMissing { port: String },
    #[error("serial port {port} is busy: another program has it open")]
    PortBusy { port: String },
    #[error(
        "serial port {port}: permission denied (on Linux, join the dialout group and log in again)"
    )]
    PermissionDenied { port: String },
    #[error("serial port {port} cannot be opened: {reason}")]
    Open { port: String, reason: String },
    #[error(
        "{port}: no answer to the handshake within {} ms at {baud} baud ({})",
        .waited.as_millis(),
        no_answer_hint(*.noise_bytes)
    )]
    NoAnswer {
        port: String,
        baud: u32,
        waited: Duration,
        noise_bytes: usize,
    },
    #[error(
        "{port}: the firmware (version {firmware}) speaks protocol version {device}, this mimic \
         speaks version {host}: flash firmware/build/mimic_arm.hex from this checkout"
    )]
    VersionMismatch {
        port: String,
        device: u8,
        host: u8,
        firmware: FirmwareVersion,
    },
    #[error("{port}: the firmware drives {device} joints, the arm has {host}")]
    JointCount {
        port: String,
        device: u8,
        host: usize,
    },
    #[error(
        "{port}: the {joint} range {min_us}..{max_us} µs is outside what the firmware accepts \
         ({device_min_us}..{device_max_us} µs)"
    )]
    LimitsUnsupported {
        port: String,
        joint: &'static str,
        min_us: u16,
        max_us: u16,
        device_min_us: u16,
        device_max_us: u16,
    },
    #[error("{port}: the firmware refused the configuration: {outcome}")]
    ConfigRefused { port: String, outcome: Outcome },
    #[error("{port}: the firmware refused the move to the {what}: {outcome}")]
    MoveRefused {
        port: String,
        what: &'static str,
        outcome: Outcome,
    },
    #[error("{port}: no answer to {what} within {} ms", .waited.as_millis())]
    Timeout {
        port: String,
        what: &'static str,
        waited: Duration,
    },
    #[error("{port}: link lost ({reason}) and not back within {} ms", .waited.as_millis())]
    Disconnected {
        port: String,
        reason: String,
        waited: Duration,
    },
    #[error("{port}: {source}")]
    Io {
        port: String,
        #[source]
        source: io::Error,
    },
    #[error("{port}: {source}")]
    Encode {
        port: String,
        #[source]
        source: EncodeError,
    },
    #[error("cannot list serial ports: {reason}")]
    List { reason: String },
}

fn no_answer_hint(noise_bytes: usize) -> String {
    if noise_bytes == 0 {
        "nothing received: is the mimic firmware flashed and running?".into()
    } else {
        format!(
            "{noise_bytes} bytes of noise received: wrong baud rate, or not the mimic firmware?"
        )
    }
}

/// A serial port found on this machine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PortInfo {
    pub name: String,
    /// What kind of port it is, e.g. `USB 2341:0043 Arduino Uno`.
    pub description: String,
}

/// The serial ports of this machine (`mimic ports`). Pseudo-terminals (the
/// simulator's) are not listed; pass their path directly.
pub fn list_ports() -> Result<Vec<PortInfo>, SerialArmError> {
    // serialport's sysfs scan panics if /sys/class/tty is missing (some
    // containers); there are no ports to list then.
    if cfg!(target_os = "linux") && !Path::new("/sys/class/tty").is_dir() {
        return Ok(Vec::new());
    }
    let ports = serialport::available_ports().map_err(|e| SerialArmError::List {
        reason: e.description,
    })?;
    let mut out: Vec<PortInfo> = ports
        .into_iter()
        .map(|p| {
            let description = match p.port_type {
                SerialPortType::UsbPort(u) => {
                    let mut d = format!("USB {:04x}:{:04x}", u.vid, u.pid);
                    for s in [u.manufacturer, u.product].into_iter().flatten() {
                        d.push(' ');
                        d.push_str(&s);
                    }
                    d
                }
                SerialPortType::PciPort => "PCI".into(),
                SerialPortType::BluetoothPort => "Bluetooth".into(),
                SerialPortType::Unknown => "serial".into(),
            };
            PortInfo {
                name: p.port_name,
                description,
            }
        })
        .collect();
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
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

/// A send later than this counts in [`LinkReport::late_sends`] (s).
pub const LATE_SEND_S: f64 = 0.010;

/// Samples kept at each end of a run for the drift estimate.
pub const DRIFT_WINDOW: usize = 64;

/// Running statistics of how late sends were against their deadlines, in
/// constant memory: mean and maximum, and the drift, which compares the
/// median lateness of the first [`DRIFT_WINDOW`] sends with that of the last
/// ones. Medians, because one send delayed by a busy machine says nothing
/// about drift, while a sender that paces relative to its previous send
/// (instead of absolute deadlines) shows its accumulated error there.
#[derive(Clone, Debug, PartialEq)]
pub struct Lateness {
    count: u64,
    sum_s: f64,
    max_s: f64,
    first_at: Option<Instant>,
    last_at: Option<Instant>,
    head: [f64; DRIFT_WINDOW],
    tail: [f64; DRIFT_WINDOW],
}

impl Default for Lateness {
    fn default() -> Self {
        Lateness {
            count: 0,
            sum_s: 0.0,
            max_s: 0.0,
            first_at: None,
            last_at: None,
            head: [0.0; DRIFT_WINDOW],
            tail: [0.0; DRIFT_WINDOW],
        }
    }
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => 0.0,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

impl Lateness {
    /// Records one send that happened `late_s` seconds after its deadline
    /// (negative if early), the deadline being at `deadline`.
    pub fn record(&mut self, deadline: Instant, late_s: f64) {
        self.first_at.get_or_insert(deadline);
        self.last_at = Some(deadline);
        let k = self.count as usize;
        if k < DRIFT_WINDOW {
            self.head[k] = late_s;
        }
        self.tail[k % DRIFT_WINDOW] = late_s;
        self.max_s = if self.count == 0 {
            late_s
        } else {
            self.max_s.max(late_s)
        };
        self.count += 1;
        self.sum_s += late_s;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Mean lateness in seconds (0 with no samples).
    pub fn mean_s(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_s / self.count as f64
        }
    }

    /// Largest lateness in seconds.
    pub fn max_s(&self) -> f64 {
        self.max_s
    }

    /// Median lateness of the first and of the last sends (s).
    pub fn head_tail_medians_s(&self) -> (f64, f64) {
        let n = (self.count as usize).min(DRIFT_WINDOW);
        (median(&self.head[..n]), median(&self.tail[..n]))
    }

    /// Drift over the run (s): how much later the last sends were than the
    /// first ones (median against median). Absolute deadlines keep it near 0.
    pub fn drift_s(&self) -> f64 {
        let (h, t) = self.head_tail_medians_s();
        t - h
    }

    /// Time from the first deadline to the last (s).
    pub fn span_s(&self) -> f64 {
        match (self.first_at, self.last_at) {
            (Some(a), Some(b)) => b.saturating_duration_since(a).as_secs_f64(),
            _ => 0.0,
        }
    }
}

/// What happened on the link, for the user (the CLI prints these).
#[derive(Clone, Debug, PartialEq)]
pub enum LinkEvent {
    Connected {
        port: String,
        firmware: FirmwareVersion,
    },
    /// The firmware's watchdog tripped: it holds `holding_us`.
    WatchdogTripped {
        holding_us: Pulses,
    },
    /// The firmware refused a frame (it stays where it was).
    Refused {
        seq: u16,
        outcome: Outcome,
    },
    /// The port disappeared or failed; the arm holds until it is back.
    Lost {
        reason: String,
    },
    Reconnected {
        after: Duration,
        skipped: u64,
    },
    /// Moving to `to_us` (`what`: "start pose", "rest pose", …) at most
    /// `step_us` per 20 ms period, from `from_us` where the firmware said
    /// the arm was; `None` when it did not know (it had output nothing
    /// yet): then from `assumed_us` (output at once), or, without it, `to_us`
    /// is output at once.
    Approaching {
        what: &'static str,
        from_us: Option<[u16; JOINTS]>,
        assumed_us: Option<[u16; JOINTS]>,
        to_us: [u16; JOINTS],
        step_us: u16,
    },
}

/// Receives [`LinkEvent`]s on the sending thread.
pub type Observer = Box<dyn FnMut(&LinkEvent) + Send>;

/// A period during which the link was down.
#[derive(Clone, Debug, PartialEq)]
pub struct Outage {
    pub reason: String,
    pub duration: Duration,
    /// Frames whose time passed meanwhile (not sent).
    pub skipped: u64,
}

/// The link's account of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkReport {
    pub port: String,
    pub firmware: FirmwareVersion,
    /// Targets written to the port.
    pub sent: u64,
    /// Targets the firmware acknowledged as accepted.
    pub acked: u64,
    /// Frames the firmware refused.
    pub refused: u64,
    /// Frames not sent: link down, or already past the next frame's time.
    pub skipped: u64,
    /// Lateness of the sends against their deadlines.
    pub lateness: Lateness,
    /// Sends more than [`LATE_SEND_S`] late (a busy machine): such a frame
    /// may reach the firmware within one 20 ms servo period of the next
    /// one, and then only the later of the two is output.
    pub late_sends: u64,
    /// Round trip target → acknowledgement: mean and max (s).
    pub ack_mean_s: f64,
    pub ack_max_s: f64,
    /// Corrupted frames received from the device.
    pub bad_frames_received: u64,
    /// The device's last status (its counters: bad frames, clamped values…).
    pub device: Option<Status>,
    /// Unsolicited watchdog reports received.
    pub watchdog_reports: u64,
    pub outages: Vec<Outage>,
    /// Device clock rate over host clock rate during the run (1.0 = exact);
    /// for the simulator this is its speed relative to real time.
    pub device_clock_ratio: Option<f64>,
}

impl LinkReport {
    /// An arm that refused commands, or never acknowledged the ones it was
    /// sent, did not do what it was told: an error naming the counts.
    pub fn check(&self) -> Result<(), String> {
        if self.refused > 0 || (self.sent > 0 && self.acked == 0) {
            return Err(format!(
                "the arm on {} acknowledged {} of {} targets and refused {} ({} not sent)",
                self.port, self.acked, self.sent, self.refused, self.skipped
            ));
        }
        Ok(())
    }
}

/// Result of one send attempt.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sent {
    /// Written with this sequence number.
    Frame(u16),
    /// Not written: the link is down (the arm holds).
    Skipped,
}

enum Incoming {
    /// A frame and when the reader thread received it.
    Frame(Frame, Instant),
    Bad(FrameError),
    Lost(String),
}

/// An open, configured port and its reader thread.
struct Link {
    port: TTYPort,
    rx: Receiver<Incoming>,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.reader.take() {
            // The reader wakes at least every READ_POLL; a panic there has
            // already been reported by the runtime.
            let _ = h.join();
        }
    }
}

/// Read timeout of the reader thread: how quickly it notices `stop`.
const READ_POLL: Duration = Duration::from_millis(50);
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

/// Unwraps the device's 32-bit µs clock against the host clock.
struct DeviceClock {
    host0: Instant,
    last_dev: u32,
    dev_elapsed_us: u64,
    host_elapsed: Duration,
}

impl DeviceClock {
    fn update(&mut self, host: Instant, dev: u32) {
        self.dev_elapsed_us += u64::from(dev.wrapping_sub(self.last_dev));
        self.last_dev = dev;
        self.host_elapsed = host.saturating_duration_since(self.host0);
    }

    fn ratio(&self) -> Option<f64> {
        let h = self.host_elapsed.as_secs_f64();
        (h > 0.5).then(|| self.dev_elapsed_us as f64 * 1e-6 / h)
    }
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

fn open_error(port: &str, e: serialport::Error) -> SerialArmError {
    let port = port.to_string();
    match e.kind {
        serialport::ErrorKind::NoDevice => SerialArmError::PortBusy { port },
        serialport::ErrorKind::Io(io::ErrorKind::NotFound) => SerialArmError::PortMissing { port },
        serialport::ErrorKind::Io(io::ErrorKind::PermissionDenied) => {
            SerialArmError::PermissionDenied { port }
        }
        _ => SerialArmError::Open {
            port,
            reason: e.description,
        },
    }
}

/// Checks, without opening it (opening resets an Arduino), that `name`
/// exists and may be opened for reading and writing: what a command that
/// talks to the arm only after long work checks first.
pub fn check_port(name: &str) -> Result<(), SerialArmError> {
    use std::os::unix::ffi::OsStrExt;
    if !Path::new(name).exists() {
        return Err(SerialArmError::PortMissing { port: name.into() });
    }
    let c = std::ffi::CString::new(Path::new(name).as_os_str().as_bytes()).map_err(|_| {
        SerialArmError::Open {
            port: name.into(),
            reason: "the name has a NUL byte".into(),
        }
    })?;
    // SAFETY: access(2) only reads the NUL-terminated path for the call.
    if unsafe { libc::access(c.as_ptr(), libc::R_OK | libc::W_OK) } != 0 {
        return Err(SerialArmError::PermissionDenied { port: name.into() });
    }
    Ok(())
}

/// Opens the port raw, 8N1, exclusively (TIOCEXCL plus an advisory lock, so
/// a second mimic, or anything else that locks, is refused as busy).
fn open_port(name: &str, baud: u32) -> Result<TTYPort, SerialArmError> {
    if !Path::new(name).exists() {
        return Err(SerialArmError::PortMissing { port: name.into() });
    }
    let port = serialport::new(name, baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(10))
        .exclusive(true)
        .open_native()
        .map_err(|e| open_error(name, e))?;
    let io_err = |e: serialport::Error| SerialArmError::Io {
        port: name.into(),
        source: e.into(),
    };
    // Whatever arrived before we were listening (boot noise) is not ours.
    port.clear(ClearBuffer::Input).map_err(io_err)?;
    Ok(port)
}

fn write_frame(port: &mut TTYPort, frame: &Frame) -> Result<(), LinkFailure> {
    let mut buf = [0u8; MAX_WIRE];
    let n = frame.encode(&mut buf).map_err(LinkFailure::Encode)?;
    port.write_all(&buf[..n]).map_err(LinkFailure::Io)
}

/// Failures below the port-name level, named by the caller.
enum LinkFailure {
    Io(io::Error),
    Encode(EncodeError),
}

impl LinkFailure {
    fn into_error(self, port: &str) -> SerialArmError {
        match self {
            LinkFailure::Io(source) => SerialArmError::Io {
                port: port.into(),
                source,
            },
            LinkFailure::Encode(source) => SerialArmError::Encode {
                port: port.into(),
                source,
            },
        }
    }
}

/// Bytes seen during the handshake: all of them, and those in valid frames.
#[derive(Default)]
struct Traffic {
    received: usize,
    in_frames: usize,
}

impl Traffic {
    /// Bytes that were not part of any valid frame (noise, garbage).
    fn noise(&self) -> usize {
        self.received.saturating_sub(self.in_frames)
    }
}

/// Waits on the port itself (before the reader thread exists) for a frame
/// that `want` accepts. Returns the frame, or `Ok(None)` on timeout.
fn await_frame(
    port: &mut TTYPort,
    decoder: &mut Decoder,
    until: Instant,
    traffic: &mut Traffic,
    mut want: impl FnMut(&Frame) -> bool,
) -> io::Result<Option<Frame>> {
    let mut buf = [0u8; 256];
    loop {
        if Instant::now() >= until {
            return Ok(None);
        }
        let n = match port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => continue,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        traffic.received += n;
        for &b in &buf[..n] {
            let frame_len = decoder.pending() + 1;
            if let Some(Ok(f)) = decoder.push(b) {
                traffic.in_frames += frame_len;
                if want(&f) {
                    return Ok(Some(f));
                }
            }
        }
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

    /// Moves the arm from wherever the firmware says it is to `to`, every
    /// pulse changing by at most `step_us` per 20 ms PWM period: the
    /// firmware's speed limit is set to `step_us` for the move (and set
    /// back afterwards), and `to` is sent every [`APPROACH_RESEND`] (which
    /// feeds the watchdog) until the output has arrived.
    ///
    /// Servos report no position: a firmware that has output no pulse yet
    /// (just powered up or reset, as an Uno is when its port opens) does not
    /// know where they are, and its first target is output at once. Then
    /// `assume_from` (the arm's rest pose, where it was left last time) is
    /// sent first, and the move starts from there; without it `to` is
    /// output directly ([`Approach::jumped`]).
    ///
    /// The targets of the move are not counted in the [`LinkReport`]'s
    /// sent/acknowledged figures (refusals are). Stops early, holding
    /// ([`hold`](Self::hold)), when `cancel` becomes true.
    pub fn approach(
        &mut self,
        what: &'static str,
        to: [u16; JOINTS],
        step_us: u16,
        assume_from: Option<[u16; JOINTS]>,
        cancel: Option<&AtomicBool>,
    ) -> Result<Approach, SerialArmError> {
        let started = Instant::now();
        let step_us = step_us.max(1);
        let st = self.request_status()?;
        let known = active_pulses(&st);
        let (sent0, acked0, skipped0) = (self.report.sent, self.report.acked, self.report.skipped);
        let refused0 = self.report.refused;
        let playing_step = self.cfg.max_step_us;
        self.set_max_step_us(step_us)?;
        let mut result = Approach {
            from_us: known,
            to_us: to,
            step_us,
            jumped: false,
            assumed: false,
            cancelled: false,
            duration: Duration::ZERO,
        };
        self.emit(LinkEvent::Approaching {
            what,
            from_us: known,
            assumed_us: if known.is_none() { assume_from } else { None },
            to_us: to,
            step_us,
        });
        let from = match (known, assume_from) {
            (Some(f), _) => f,
            (None, Some(a)) => {
                // Output at once: the arm is taken to be there already. It
                // is held there for a few periods (the servos wake up
                // where they are) before the move starts.
                self.send_target(a)?;
                sleep_until(Instant::now() + Duration::from_millis(60), cancel);
                result.assumed = true;
                a
            }
            (None, None) => {
                result.jumped = true;
                to
            }
        };
        let periods = from
            .iter()
            .zip(&to)
            .map(|(a, b)| u64::from(a.abs_diff(*b)).div_ceil(u64::from(step_us)))
            .max()
            .unwrap_or(0);
        // Twice the time the firmware needs, and 2 s for the link.
        let give_up =
            Instant::now() + Duration::from_millis(2 * 20 * periods) + Duration::from_secs(2);
        loop {
            if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                result.cancelled = true;
                self.hold()?;
                break;
            }
            self.send_target(to)?;
            if !sleep_until(Instant::now() + APPROACH_RESEND, cancel) {
                continue; // cancelled: hold at the top of the loop
            }
            self.poll();
            let arrived = self.report.device.is_some_and(|d| {
                d.reply_to() == Some(MsgType::Target)
                    && !d.flags.slewing()
                    && active_pulses(&d) == Some(to)
            });
            if arrived {
                break;
            }
            if self.report.refused > refused0 {
                // An arm that refuses the move gets no movement either.
                return Err(SerialArmError::MoveRefused {
                    port: self.port_name.clone(),
                    what,
                    outcome: self.report.device.map_or(Outcome::Ok, |d| d.result),
                });
            }
            if Instant::now() > give_up {
                return Err(SerialArmError::Timeout {
                    port: self.port_name.clone(),
                    what: "the arm to reach the start pose",
                    waited: started.elapsed(),
                });
            }
        }
        // The move's acknowledgements are in before the counts are put back.
        let until = Instant::now() + self.cfg.reply_timeout;
        while self.report.acked + self.report.refused < self.report.sent && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(2));
            self.poll();
        }
        self.report.sent = sent0;
        self.report.acked = acked0;
        self.report.skipped = skipped0;
        self.set_max_step_us(playing_step)?;
        result.duration = started.elapsed();
        tracing::info!(port = %self.port_name, ?known, ?to, step_us, ms = result.duration.as_millis() as u64, "approach done");
        Ok(result)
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

    /// Holds the arm where it is now: if the firmware is still slewing
    /// toward a target (a speed limit), sends its present output as the
    /// target, so it stops there instead of finishing the move (the
    /// protocol has no hold message; the watchdog would hold it
    /// `watchdog_ms` later). Returns the pulses held, `None` if the arm is
    /// not active.
    pub fn hold(&mut self) -> Result<Option<[u16; JOINTS]>, SerialArmError> {
        let st = self.request_status()?;
        let Some(out) = active_pulses(&st) else {
            return Ok(None);
        };
        if st.flags.slewing() && !st.flags.watchdog() {
            self.send_target(out)?;
        }
        Ok(Some(out))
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

/// How often [`SerialArm::approach`] repeats its target (it must feed the
/// watchdog, whose shortest setting is 40 ms).
pub const APPROACH_RESEND: Duration = Duration::from_millis(30);

/// What [`SerialArm::approach`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Approach {
    /// Where the firmware said the arm was; `None`: it had output nothing
    /// yet, so nobody knew.
    pub from_us: Option<[u16; JOINTS]>,
    pub to_us: [u16; JOINTS],
    /// The speed limit of the move, µs per 20 ms period.
    pub step_us: u16,
    /// The position was unknown and `to` was output at once.
    pub jumped: bool,
    /// The position was unknown and the rest pose was taken for it.
    pub assumed: bool,
    /// Stopped by the cancel flag before arriving (the arm holds).
    pub cancelled: bool,
    pub duration: Duration,
}

/// The pulses the firmware outputs, if it outputs any.
fn active_pulses(st: &Status) -> Option<[u16; JOINTS]> {
    let out: [u16; JOINTS] = st.out.as_slice().try_into().ok()?;
    (st.flags.active() && out.iter().all(|&p| p > 0)).then_some(out)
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

/// How a failed read or write on the port is reported.
fn lost_reason(e: &io::Error) -> String {
    if e.kind() == io::ErrorKind::BrokenPipe {
        "the port hung up (cable pulled?)".to_string()
    } else {
        e.to_string()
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

fn read_loop(mut port: TTYPort, tx: Sender<Incoming>, stop: Arc<AtomicBool>) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            Ok(0) => {
                let _ = tx.send(Incoming::Lost("end of file on the port".into()));
                return;
            }
            Ok(n) => {
                for &b in &buf[..n] {
                    let item = match decoder.push(b) {
                        Some(Ok(f)) => Incoming::Frame(f, Instant::now()),
                        Some(Err(e)) => Incoming::Bad(e),
                        None => continue,
                    };
                    if tx.send(item).is_err() {
                        return; // the sink is gone
                    }
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                ) => {}
            Err(e) => {
                let _ = tx.send(Incoming::Lost(lost_reason(&e)));
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lateness_mean_max_and_zero_drift() {
        let t0 = Instant::now();
        let mut l = Lateness::default();
        for k in 0..1000u64 {
            let at = t0 + Duration::from_millis(10 * k);
            // Jitter, and one send held up by a busy machine near the end.
            let late = if k == 991 {
                0.040
            } else if k % 2 == 0 {
                0.0001
            } else {
                0.0003
            };
            l.record(at, late);
        }
        assert_eq!(l.count(), 1000);
        let mean = (0.0001 * 500.0 + 0.0003 * 499.0 + 0.040) / 1000.0;
        assert!((l.mean_s() - mean).abs() < 1e-12, "{}", l.mean_s());
        assert!((l.max_s() - 0.040).abs() < 1e-12);
        assert!(l.drift_s().abs() < 1e-9, "{}", l.drift_s());
        assert!((l.span_s() - 9.99).abs() < 1e-9);
    }

    #[test]
    fn lateness_detects_drift() {
        // A sender that computes deadlines relative to its last send drifts
        // by its own lateness every frame: 0.1 ms per frame.
        let t0 = Instant::now();
        let mut l = Lateness::default();
        for k in 0..300u64 {
            l.record(t0 + Duration::from_micros(33_333 * k), 0.0001 * k as f64);
        }
        // Medians of frames 0..64 and 236..300: 31.5 and 267.5 frames.
        assert!((l.drift_s() - 0.0236).abs() < 1e-6, "{}", l.drift_s());
        let empty = Lateness::default();
        assert_eq!(
            (empty.mean_s(), empty.drift_s(), empty.span_s()),
            (0.0, 0.0, 0.0)
        );
        let mut one = Lateness::default();
        one.record(t0, -0.001);
        assert_eq!((one.max_s(), one.drift_s()), (-0.001, 0.0));
    }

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

    #[test]
    fn no_answer_hints_at_the_cause() {
        assert!(no_answer_hint(0).contains("flashed"));
        assert!(no_answer_hint(12).contains("wrong baud"));
    }

    #[test]
    fn list_ports_does_not_fail() {
        // Machines without serial hardware simply have none.
        let ports = list_ports().unwrap();
        for p in ports {
            assert!(p.name.starts_with('/'), "{p:?}");
        }
    }
}
