//! Stage 7 as a pipeline node: the live command sink. It hands commands to
//! the serial arm (or nobody, in a dry run), stamps the hand-off time,
//! records the end-to-end latency and writes `trajectory.csv` as it goes.

use serde::Deserialize;
use std::path::{Path, PathBuf};

use hdrhistogram::Histogram;

use crate::engine::clock::monotonic_ns;
use crate::engine::stage::{Ending, Outcome, Processed, RunCtx, Stage};
use crate::engine::supervisor::{spectrum, NodeSummary, Quantiles};
use crate::msg::{AckMsg, CommandMsg, DetectionMsg};
use crate::output::trajectory::{self, Row};
use crate::stages::{load_arm, SinkError};

/// Latency and throughput of a live run.
#[derive(Clone, Debug)]
pub struct LiveStats {
    pub commands: u64,
    /// End to end, µs: capture → command handed to the sink.
    pub latency_us: Histogram<u64>,
    /// Source frames (by `seq`) whose commands are not in the latency.
    pub warmup: u64,
    /// p50, p99 and max latency (µs) of each second of the measured window,
    /// by capture time: shows whether latency grows with the run's length.
    pub per_second: Vec<[u64; 3]>,
    window: Histogram<u64>,
    window_start_ns: Option<u64>,
    window_last_ns: u64,
}

impl LiveStats {
    pub fn new(warmup: u64) -> Self {
        Self {
            commands: 0,
            latency_us: crate::engine::runtime::histogram(),
            warmup,
            per_second: Vec::new(),
            // Two significant digits are plenty for a second's quantiles,
            // and keep the once-a-second reset small.
            window: Histogram::new_with_bounds(1, 60_000_000, 2)
                .unwrap_or_else(|_| crate::engine::runtime::histogram()),
            window_start_ns: None,
            window_last_ns: 0,
        }
    }

    /// Counts one command, for frame `seq` captured at `capture_ns` and
    /// handed on at `emit_ns`, and records its latency unless the frame is
    /// part of the warm-up.
    pub fn record(&mut self, seq: u64, capture_ns: u64, emit_ns: u64) {
        self.commands += 1;
        if seq < self.warmup {
            return;
        }
        let us = (emit_ns.saturating_sub(capture_ns) / 1000).max(1);
        let _ = self.latency_us.record(us);
        let start = *self.window_start_ns.get_or_insert(capture_ns);
        if capture_ns >= start + 1_000_000_000 {
            self.close_window();
            self.window_start_ns =
                Some(start + (capture_ns - start) / 1_000_000_000 * 1_000_000_000);
        }
        self.window_last_ns = capture_ns;
        let _ = self.window.record(us);
    }

    fn close_window(&mut self) {
        if !self.window.is_empty() {
            self.per_second.push([
                self.window.value_at_quantile(0.5),
                self.window.value_at_quantile(0.99),
                self.window.max(),
            ]);
            self.window.reset();
        }
    }

    /// Ends the last window, if it covers at least half a second (a short
    /// tail would otherwise weigh as much as a full second) or is the only one.
    pub fn finish(&mut self) {
        let covered = self
            .window_start_ns
            .map(|s| self.window_last_ns.saturating_sub(s))
            .unwrap_or(0);
        if covered >= 500_000_000 || self.per_second.is_empty() {
            self.close_window();
        }
    }
}

/// The live sink: hands commands to the serial arm (or nobody, in a dry
/// run), stamps the hand-off time and records the end-to-end latency. With
/// an output directory, every command becomes a row of `trajectory.csv` as
/// it goes: a writer thread formats and appends it (flushed at least once a
/// second), so nothing is held in memory, a killed run keeps what it had
/// and a restarted sink continues the same file.
pub struct CommandSink {
    cfg: CommandsConfig,
    pub stats: LiveStats,
    serial: Option<crate::stages::command::serial::LiveLink>,
    writer: Option<RowWriter>,
    /// The latest command's lag (its frame − the point's frame).
    lag: u32,
    /// The arm's last answer put out (pulses, acked, refused).
    last_ack: Option<([u16; 2], u64, u64)>,
}

/// Which run a row belongs to, written in its last two columns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunTag {
    /// The run's id (the same in every process of a run).
    pub run: String,
    /// How often this sink's process was restarted before this one.
    pub restart: u32,
}

/// Columns a live row has after replay's.
pub const LIVE_COLUMNS: &str = "capture_ns,emit_ns,latency_us,emit_frame,run,restart";

/// How often buffered rows are written out at the latest.
const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

struct RowWriter {
    tx: Option<crossbeam_channel::Sender<(CommandMsg, u64)>>,
    handle: Option<std::thread::JoinHandle<Result<PathBuf, SinkError>>>,
}

fn io_err(what: &str) -> impl Fn(std::io::Error) -> SinkError + '_ {
    move |source| SinkError::Io {
        what: what.to_string(),
        source,
    }
}

impl RowWriter {
    fn start(cfg: &CommandsConfig, out: &Path, tag: &RunTag) -> Result<Self, SinkError> {
        use std::io::{Seek, Write};
        let arm = load_arm(cfg.arm.as_deref())?;
        let dir = crate::output::staged::LiveDir::open(
            out,
            &tag.run,
            crate::output::staged::Replace::from_force(cfg.force),
        )?;
        let path = dir.path.join("trajectory.csv");
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .read(true)
            .open(&path)
            .map_err(io_err("opening trajectory.csv"))?;
        if dir.resumed {
            // A row the killed process was writing may be cut short: the
            // file continues after its last complete line.
            let text = std::fs::read(&path).map_err(io_err("reading trajectory.csv"))?;
            let keep = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            if keep < text.len() {
                file.set_len(keep as u64)
                    .map_err(io_err("trimming trajectory.csv"))?;
                file.seek(std::io::SeekFrom::End(0))
                    .map_err(io_err("trimming trajectory.csv"))?;
            }
        }
        if file.metadata().map(|m| m.len()).unwrap_or(0) == 0 {
            writeln!(file, "{},{LIVE_COLUMNS}", trajectory::header())
                .map_err(io_err("writing trajectory.csv"))?;
        }
        let (tx, rx) = crossbeam_channel::bounded::<(CommandMsg, u64)>(4096);
        let tag = tag.clone();
        let out = dir.path.clone();
        let handle = std::thread::Builder::new()
            .name("trajectory".into())
            .spawn(move || -> Result<PathBuf, SinkError> {
                let mut w = std::io::BufWriter::new(file);
                let mut line = String::with_capacity(2048);
                let mut last_flush = std::time::Instant::now();
                let (mut size, mut detector, mut rows) = ((0, 0), 0u8, 0u64);
                let mut first: Option<(u64, f64)> = None;
                let mut last = None;
                for (c, emit_ns) in rx {
                    let t = c.track;
                    size = (t.width, t.height);
                    detector = t.detector;
                    let row = command_row(&arm, &c);
                    first.get_or_insert((row.frame, row.t_s));
                    last = Some((row.frame, row.t_s));
                    line.clear();
                    trajectory::write_row(&mut line, &row);
                    use std::fmt::Write as _;
                    let _ = writeln!(
                        line,
                        ",{},{emit_ns},{:.1},{},{},{}",
                        c.capture_ns,
                        emit_ns.saturating_sub(c.capture_ns) as f64 / 1000.0,
                        c.frame,
                        tag.run,
                        tag.restart
                    );
                    w.write_all(line.as_bytes())
                        .map_err(io_err("writing trajectory.csv"))?;
                    rows += 1;
                    if last_flush.elapsed() >= FLUSH_EVERY {
                        w.flush().map_err(io_err("writing trajectory.csv"))?;
                        last_flush = std::time::Instant::now();
                    }
                }
                w.flush().map_err(io_err("writing trajectory.csv"))?;
                w.get_ref()
                    .sync_all()
                    .map_err(io_err("writing trajectory.csv"))?;
                let fps = match (first, last) {
                    (Some((f0, t0)), Some((f1, t1))) if t1 > t0 && f1 > f0 => {
                        (f1 - f0) as f64 / (t1 - t0)
                    }
                    _ => 0.0,
                };
                let info = crate::eval::RunInfo {
                    video: String::new(),
                    width: size.0,
                    height: size.1,
                    fps,
                    frames: rows,
                    detector: DetectionMsg::detector_name(detector).to_string(),
                    joints: None,
                };
                crate::files::write_atomic(
                    &out.join(crate::eval::RunInfo::FILE),
                    info.to_json().as_bytes(),
                )
                .map_err(io_err("writing summary.json"))?;
                Ok(out)
            })
            .map_err(io_err("starting the trajectory writer"))?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
        })
    }

    /// Queues one row; an error of the writer (a full disk) comes back here.
    fn push(&mut self, c: &CommandMsg, emit_ns: u64) -> Result<(), SinkError> {
        let sent = self.tx.as_ref().map(|tx| tx.send((*c, emit_ns)).is_ok());
        if sent == Some(true) {
            return Ok(());
        }
        // The writer has stopped: only an error stops it early.
        self.finish().and_then(|_| {
            Err(SinkError::Other(
                "the trajectory writer stopped unexpectedly".into(),
            ))
        })
    }

    fn finish(&mut self) -> Result<PathBuf, SinkError> {
        self.tx = None;
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(SinkError::Other("the trajectory writer panicked".into())),
            None => Err(SinkError::Other(
                "the trajectory writer has already finished".into(),
            )),
        }
    }
}

/// The trajectory row of one live command: the point's track, the angles
/// and pulses, and the forward kinematics of what the pulses command.
fn command_row(arm: &crate::arm::Arm, c: &CommandMsg) -> Row {
    let t = c.track;
    let executed = arm.joints_from_pulses(c.pulse_us);
    let fk = arm.kin.fk(executed);
    let target = [t.arm_x_m, t.arm_y_m];
    Row {
        frame: t.point_frame,
        t_s: t.t_ns as f64 * 1e-9,
        raw: (t.detected != 0).then_some([t.raw_x_px, t.raw_y_px]),
        kept: t.kept != 0,
        smooth: Some([t.smooth_x_px, t.smooth_y_px]),
        arm: Some(target),
        theta_deg: Some([c.theta1_deg, c.theta2_deg]),
        pulse_us: Some(c.pulse_us),
        confidence: None,
        detector: None,
        fk: Some(fk),
        error_m: Some(((fk[0] - target[0]).powi(2) + (fk[1] - target[1]).powi(2)).sqrt()),
        landmarks: (t.has_landmarks != 0).then_some(t.landmarks),
        // Live commands go out as they come; the limiter bounds their rates.
        ..Row::default()
    }
}

impl CommandSink {
    /// A sink for run `tag`; with an output directory, its trajectory file
    /// is opened (or, for a restarted sink of the same run, continued) now.
    pub fn new(cfg: &CommandsConfig, warmup: u64, tag: &RunTag) -> Result<Self, SinkError> {
        // The arm file is checked before anything runs, output or not.
        load_arm(cfg.arm.as_deref())?;
        let writer = match &cfg.out {
            None => None,
            Some(out) => Some(RowWriter::start(cfg, out, tag)?),
        };
        Ok(Self {
            cfg: cfg.clone(),
            stats: LiveStats::new(warmup),
            serial: None,
            writer,
            lag: 0,
            last_ack: None,
        })
    }

    /// Attaches the arm the commands are sent to.
    pub fn with_serial(mut self, link: crate::stages::command::serial::LiveLink) -> Self {
        self.serial = Some(link);
        self
    }

    /// What the serial arm acknowledged so far (`None`: a dry run, or no
    /// answer yet): the pulses it outputs, targets acknowledged and refused.
    pub fn acknowledged(&self) -> Option<([u16; 2], u64, u64)> {
        self.serial.as_ref().and_then(|l| l.acknowledged())
    }

    pub fn push(&mut self, c: &CommandMsg) -> Result<(), SinkError> {
        if let Some(link) = self.serial.as_mut() {
            link.send(c).map_err(SinkError::Other)?;
        }
        let emit_ns = monotonic_ns();
        if self.cfg.latency {
            self.stats.record(c.seq, c.capture_ns, emit_ns);
        } else {
            self.stats.commands += 1;
        }
        if let Some(w) = self.writer.as_mut() {
            w.push(c, emit_ns)?;
        }
        Ok(())
    }

    /// Writes out what is still buffered and checks what the arm did; the
    /// output directory, if any. The trajectory is written out first, so an
    /// arm that refused commands does not cost the record.
    pub fn finish(&mut self) -> Result<Option<PathBuf>, SinkError> {
        let out = match self.writer.as_mut() {
            Some(w) => w.finish().map(Some),
            None => Ok(None),
        };
        if let Some(link) = self.serial.take() {
            let r = link.finish()?;
            tracing::info!(
                sent = r.sent,
                acked = r.acked,
                refused = r.refused,
                skipped = r.skipped,
                "arm link"
            );
        }
        out
    }
}

/// What a live run produced: latency statistics and the trajectory's directory.
#[derive(Debug)]
pub struct LiveOutcome {
    pub stats: LiveStats,
    /// Frames between a command's frame and the point it is for.
    pub lag_frames: u32,
    pub trajectory: Option<PathBuf>,
}

impl Outcome for LiveOutcome {
    fn summarize(&self, s: &mut NodeSummary) {
        s.commands = Some(self.stats.commands);
        s.latency_us = Some(Quantiles::of(&self.stats.latency_us));
        s.latency_spectrum = Some(spectrum(&self.stats.latency_us));
        s.latency_per_second = Some(self.stats.per_second.clone());
        s.lag_frames = Some(self.lag_frames);
        s.trajectory = self.trajectory.as_ref().map(|p| p.display().to_string());
    }
}

/// The command node puts out what the serial arm acknowledged (for a
/// view), one message whenever that changes; a dry run puts out nothing.
impl Stage for CommandSink {
    type In = CommandMsg;
    type Out = AckMsg;

    fn process(&mut self, c: &CommandMsg, ctx: &RunCtx) -> Processed<AckMsg> {
        self.lag = (c.frame - c.track.point_frame) as u32;
        if let Some(st) = ctx.status {
            use std::sync::atomic::Ordering::Relaxed;
            st.commands_out.fetch_add(1, Relaxed);
            for (slot, deg) in st.theta_centideg.iter().zip([c.theta1_deg, c.theta2_deg]) {
                slot.store((deg * 100.0).round() as i64, Relaxed);
            }
            let age = monotonic_ns().saturating_sub(c.capture_ns);
            st.latency_us.store(age / 1000, Relaxed);
        }
        self.push(c)?;
        let Some(a) = self.acknowledged().filter(|a| Some(*a) != self.last_ack) else {
            return Ok(None);
        };
        self.last_ack = Some(a);
        Ok(Some(AckMsg {
            seq: c.seq,
            capture_ns: c.capture_ns,
            frame: c.frame,
            pulse_us: a.0,
            acked: a.1,
            refused: a.2,
        }))
    }

    /// Its report counts the commands handed on, not the acknowledgements.
    fn sent(&self) -> Option<u64> {
        Some(self.stats.commands)
    }

    fn finish(&mut self, _complete: bool, _ctx: &RunCtx) -> Ending {
        let mut stats = self.stats.clone();
        stats.finish();
        let trajectory = CommandSink::finish(self)?;
        Ok(Some(Box::new(LiveOutcome {
            stats,
            lag_frames: self.lag,
            trajectory,
        })))
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CommandsConfig {
    /// Serial port of the arm; none: a dry run.
    #[serde(deserialize_with = "crate::files::text_or_none")]
    pub port: Option<String>,
    pub baud: u32,
    pub arm: Option<String>,
    /// Directory for `trajectory.csv` (and `latency.csv`); none: not written.
    #[serde(deserialize_with = "crate::files::path_or_none")]
    pub out: Option<PathBuf>,
    /// Record end-to-end latency in a histogram (bench sinks).
    pub latency: bool,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
}

impl Default for CommandsConfig {
    fn default() -> Self {
        Self {
            port: None,
            baud: 115_200,
            arm: None,
            out: None,
            latency: true,
            force: false,
        }
    }
}
