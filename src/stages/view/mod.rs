//! The live view: a web page that shows what the camera sees, what was
//! detected and what the arm is told, while `mirror`, `run` or `record` runs.
//!
//! A `view` node is a sink like any other ([`ViewConfig`]):
//! it reads frames, detections and commands on latest-only connections, so
//! it can fall behind and skip, never hold the arm back. [`ViewNode`] pairs
//! each command with the frame it was computed from (the frame arrives
//! first; it waits for its command, up to [`PAIR_WAIT`]), hands the pair to
//! an encoder thread that draws the overlay ([`crate::output::overlay::draw_frame_overlay`])
//! and encodes a JPEG, and [`server`] sends the newest JPEG and readouts to
//! every page. Nothing is encoded faster than `max_fps`, and only twice a
//! second while no page is open.
//!
//! ```text
//! frames ──┐                         ┌── /ws (per page: newest only)
//! detections ─ ViewNode ─ encoder ─ Board ── /stream.mjpeg
//! commands ┘   (pairs)   (JPEG)      └── /frame.jpg, /state.json
//! ```

pub mod node;
pub mod server;

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use opencv::core::{Mat, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;

use crate::msg::{
    monotonic_ns, AckMsg, CommandMsg, DetectionMsg, FrameHeader, PixelFormat, RecordStatusMsg,
};
pub use crate::stages::view::node::ViewConfig;
pub use server::{Board, Post, ServeError, Server};

/// How long a frame waits for its command before it is shown without it.
pub const PAIR_WAIT: Duration = Duration::from_millis(250);
/// Frames waiting for their commands at most (8 frames at 30 fps).
const MAX_PENDING: usize = 8;
/// The trail: smooth points of the overlay video's last seconds, fading.
use crate::output::overlay::TRAIL_S;
/// Rejected detections stay crossed out this long.
const REJECTED_S: f64 = 3.0;
/// Latencies sent with each state for the page's plot.
const PLOT_POINTS: usize = 150;
/// While no page is open, frames are encoded this often (for `/frame.jpg`).
const IDLE_PERIOD: Duration = Duration::from_millis(500);

/// Why the view could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("view: {0}")]
    Serve(#[from] ServeError),
    #[error("view: addr {0:?} is not an address and port like 127.0.0.1:8080")]
    Addr(String),
    #[error("view: arm file: {0}")]
    Arm(String),
    #[error("view: frame {frame}: {reason}")]
    BadFrame { frame: u64, reason: String },
    #[error("view: OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("view: cannot start the encoder thread: {0}")]
    Thread(std::io::Error),
}

/// Whether serving on `addr` reaches beyond this machine.
pub fn is_exposed(addr: &SocketAddr) -> bool {
    !addr.ip().is_loopback()
}

/// A frame and what to draw on it, for the encoder.
struct Job {
    frame: Mat,
    seq: u64,
    overlay: Overlay,
    state: String,
}

#[derive(Clone, Default)]
struct Overlay {
    /// (capture time s, pixel) of the smooth points of the last TRAIL_S.
    trail: Vec<(f64, opencv::core::Point)>,
    /// The shown frame's capture time, s.
    now: f64,
    rejected: Vec<[f64; 2]>,
    raw: Option<([f64; 2], bool)>,
    landmarks: Option<[[f32; 3]; 21]>,
    smooth: Option<[f64; 2]>,
}

/// The newest job, taken by the encoder; a job not yet taken is replaced.
#[derive(Default)]
struct Slot {
    job: Mutex<(Option<Job>, bool)>,
    ready: Condvar,
}

impl Slot {
    /// Puts `job`; the frame of a job it replaces, not yet taken, comes back.
    fn put(&self, job: Job) -> Option<Mat> {
        let old = match self.job.lock() {
            Ok(mut j) => j.0.replace(job).map(|o| o.frame),
            Err(_) => None,
        };
        self.ready.notify_one();
        old
    }

    fn stop(&self) {
        if let Ok(mut j) = self.job.lock() {
            j.1 = true;
        }
        self.ready.notify_one();
    }

    /// The next job, or `None` once stopped.
    fn take(&self) -> Option<Job> {
        let mut j = self.job.lock().ok()?;
        loop {
            if let Some(job) = j.0.take() {
                return Some(job);
            }
            if j.1 {
                return None;
            }
            j = self.ready.wait(j).ok()?;
        }
    }
}

/// The view sink: the node side (pairing, readouts) and its threads.
pub struct ViewNode {
    cfg: ViewConfig,
    board: Arc<Board>,
    server: Option<Server>,
    slot: Arc<Slot>,
    encoder: Option<std::thread::JoinHandle<()>>,
    started_ns: u64,
    /// Frames waiting for their commands: copy, header, arrival time.
    pending: VecDeque<(Mat, FrameHeader, u64)>,
    /// Frame buffers to copy into again.
    spare: Vec<Mat>,
    last_job_ns: u64,
    /// The last few detections (one of them is the shown frame's).
    dets: VecDeque<DetectionMsg>,
    cmd: Option<CommandMsg>,
    trail: VecDeque<(u64, [f64; 2])>,
    rejected: VecDeque<(u64, [f64; 2])>,
    /// (capture_ns, e2e µs) of the commands of the last `window_s`.
    latency: VecDeque<(u64, u64)>,
    /// (capture_ns, seq) of frames and (arrival ns) of commands, last 2 s.
    frames_seen: VecDeque<(u64, u64)>,
    commands_seen: VecDeque<u64>,
    last_cmd_seq: Option<u64>,
    cmd_gaps: u64,
    view_skipped: [u64; 2],
    frames_shown: u64,
    /// Frames wait for their commands (there is a command input).
    paired: bool,
    /// The newest state of a recording sink (`record --view`).
    record: Option<RecordStatusMsg>,
    /// The serial arm's newest acknowledgement.
    ack: Option<AckMsg>,
    arm: crate::arm::Arm,
}

impl ViewNode {
    /// Starts serving (the address is bound now: a port in use is an error
    /// before any frame flows) and the encoder thread.
    pub fn start(cfg: &ViewConfig) -> Result<Self, ViewError> {
        let addr: SocketAddr = cfg
            .addr
            .parse()
            .map_err(|_| ViewError::Addr(cfg.addr.clone()))?;
        let arm = crate::arm::Arm::load_or_default(
            cfg.arm
                .as_deref()
                .filter(|p| !p.is_empty())
                .map(std::path::Path::new),
        )
        .map_err(|e| ViewError::Arm(e.to_string()))?;
        let workspace = crate::stages::workspace::Workspace::new(&arm.kin)
            .map_err(|e| ViewError::Arm(e.to_string()))?;
        let board = Arc::new(Board::default());
        board.set_hello(
            serde_json::json!({
                "type": "hello",
                "arm": arm.name,
                "links_m": [arm.kin.l1, arm.kin.l2],
                "shoulder_deg": [arm.kin.shoulder.min_deg, arm.kin.shoulder.max_deg],
                "elbow_deg": [arm.kin.elbow.min_deg, arm.kin.elbow.max_deg],
                "workspace_m": workspace.polygon(),
                "window_s": cfg.window_s,
            })
            .to_string(),
        );
        let server = Server::start(addr, board.clone())?;
        if is_exposed(&server.addr()) {
            // The command line says so too, once, before the run.
            tracing::info!(addr = %server.addr(), "the live view is reachable from the network");
        }
        tracing::info!(url = %format!("http://{}/", server.addr()), "live view");
        let slot = Arc::new(Slot::default());
        let (s2, b2, quality, max_width, stamp) = (
            slot.clone(),
            board.clone(),
            cfg.quality,
            cfg.max_width,
            cfg.stamp,
        );
        let encoder = std::thread::Builder::new()
            .name("view-encode".into())
            .spawn(move || encode_loop(&s2, &b2, quality, max_width, stamp))
            .map_err(ViewError::Thread)?;
        Ok(Self {
            cfg: cfg.clone(),
            board,
            server: Some(server),
            slot,
            encoder: Some(encoder),
            started_ns: monotonic_ns(),
            pending: VecDeque::new(),
            spare: Vec::new(),
            last_job_ns: 0,
            dets: VecDeque::new(),
            cmd: None,
            trail: VecDeque::new(),
            rejected: VecDeque::new(),
            latency: VecDeque::new(),
            frames_seen: VecDeque::new(),
            commands_seen: VecDeque::new(),
            last_cmd_seq: None,
            cmd_gaps: 0,
            view_skipped: [0; 2],
            frames_shown: 0,
            paired: true,
            record: None,
            ack: None,
            arm,
        })
    }

    /// The address served (the port chosen, for port 0).
    pub fn addr(&self) -> Option<SocketAddr> {
        self.server.as_ref().map(|s| s.addr())
    }

    /// Pages connected now.
    pub fn viewers(&self) -> usize {
        self.board.viewers.load(Ordering::Acquire)
    }

    /// Frames handed to the encoder so far.
    pub fn frames_shown(&self) -> u64 {
        self.frames_shown
    }

    /// Whether frames wait for their commands (`false`: a pipeline without
    /// commands, such as a recording: each frame is shown as it comes).
    pub fn set_paired(&mut self, paired: bool) {
        self.paired = paired;
    }

    /// What the serial arm acknowledged, drawn with the next frame.
    pub fn ack(&mut self, a: &AckMsg) {
        self.ack = Some(*a);
    }

    /// The recording's state, shown with the next frame.
    pub fn record_status(&mut self, r: &RecordStatusMsg) {
        self.record = Some(*r);
    }

    /// What the view's own latest-only connections skipped (frames, commands).
    pub fn set_skipped(&mut self, frames: u64, commands: u64) {
        self.view_skipped = [frames, commands];
    }

    /// Whether a frame arriving now would be shown (not faster than
    /// `max_fps`, twice a second while nobody watches): a frame that would
    /// not is not even copied.
    fn due(&self, now: u64) -> bool {
        let period = if self.viewers() > 0 {
            Duration::from_secs_f64(1.0 / self.cfg.max_fps)
        } else {
            IDLE_PERIOD
        };
        // A fifth of a period early still counts: frames of a source at
        // exactly max_fps arrive with jitter, and each would otherwise miss.
        now.saturating_sub(self.last_job_ns) >= (period.as_nanos() as u64) * 4 / 5
    }

    /// A frame: kept (copied) until its command comes, or [`PAIR_WAIT`]
    /// passes. While no page is open only frames that would be shown are copied.
    pub fn frame(&mut self, h: &FrameHeader, pixels: &[u8]) -> Result<(), ViewError> {
        let now = monotonic_ns();
        self.frames_seen.push_back((h.capture_ns, h.seq));
        trim_front(&mut self.frames_seen, now, 2.0, |f| f.0);
        self.expire(now)?;
        if (self.viewers() == 0 || !self.paired) && !self.due(now) {
            return Ok(());
        }
        let bad = |reason: String| ViewError::BadFrame {
            frame: h.frame,
            reason,
        };
        if h.format != PixelFormat::BGR8 || h.width == 0 || h.height == 0 {
            return Err(bad(format!(
                "{}x{} {:?} is not a BGR8 image",
                h.width, h.height, h.format
            )));
        }
        let row = 3 * h.width as usize;
        let stride = h.stride as usize;
        if stride < row || pixels.len() < stride * (h.height as usize - 1) + row {
            return Err(bad(h.buffer_mismatch(pixels.len())));
        }
        // The oldest waiting frame makes room (its command is very late).
        if self.pending.len() >= MAX_PENDING {
            if let Some((old, _, _)) = self.pending.pop_front() {
                self.spare.push(old);
            }
        }
        let mut m = match self.spare.pop() {
            Some(m) if m.cols() == h.width as i32 && m.rows() == h.height as i32 => m,
            _ => Mat::new_rows_cols_with_default(
                h.height as i32,
                h.width as i32,
                opencv::core::CV_8UC3,
                Scalar::all(0.0),
            )?,
        };
        {
            let dst = m.data_bytes_mut()?;
            for y in 0..h.height as usize {
                dst[y * row..(y + 1) * row].copy_from_slice(&pixels[y * stride..y * stride + row]);
            }
        }
        if !self.paired {
            return self.show(now, m, *h, false);
        }
        self.pending.push_back((m, *h, now));
        // Its command may have come first (a frame the view took late).
        if let Some(c) = self.cmd.filter(|c| c.seq == h.seq) {
            self.pair(now, c.seq)?;
        }
        Ok(())
    }

    /// The detections of the outlier filter (or the detector).
    pub fn detection(&mut self, d: &DetectionMsg) {
        let now = monotonic_ns();
        if d.detected != 0 && d.kept == 0 {
            self.rejected.push_back((d.capture_ns, [d.x_px, d.y_px]));
        }
        trim_front(&mut self.rejected, now, REJECTED_S, |r| r.0);
        self.dets.push_back(*d);
        while self.dets.len() > MAX_PENDING + 2 {
            self.dets.pop_front();
        }
    }

    /// A command: its latency is measured now, and the frame it is for is shown.
    pub fn command(&mut self, c: &CommandMsg) -> Result<(), ViewError> {
        let now = monotonic_ns();
        let us = now.saturating_sub(c.capture_ns) / 1000;
        self.latency.push_back((c.capture_ns, us));
        trim_front(&mut self.latency, now, self.cfg.window_s, |l| l.0);
        self.commands_seen.push_back(now);
        trim_front(&mut self.commands_seen, now, 2.0, |t| *t);
        if let Some(last) = self.last_cmd_seq {
            self.cmd_gaps += c.seq.saturating_sub(last + 1);
        }
        self.last_cmd_seq = Some(c.seq);
        let t = c.track;
        self.trail
            .push_back((c.capture_ns, [t.smooth_x_px, t.smooth_y_px]));
        trim_front(&mut self.trail, now, TRAIL_S, |p| p.0);
        self.cmd = Some(*c);
        self.pair(now, c.seq)
    }

    /// Called when no message came for a while: frames left waiting for a
    /// command that did not come (dropped upstream) are shown alone.
    pub fn idle(&mut self) -> Result<(), ViewError> {
        self.expire(monotonic_ns())
    }

    /// Shows the frame the command for `seq` is for, if it is waiting;
    /// the frames before it will have no command of their own.
    fn pair(&mut self, now: u64, seq: u64) -> Result<(), ViewError> {
        let Some(i) = self.pending.iter().position(|p| p.1.seq == seq) else {
            return Ok(());
        };
        for _ in 0..i {
            if let Some((m, _, _)) = self.pending.pop_front() {
                self.spare.push(m);
            }
        }
        match self.pending.pop_front() {
            Some((m, h, _)) if self.due(now) => self.show(now, m, h, true),
            Some((m, _, _)) => {
                self.spare.push(m);
                Ok(())
            }
            None => Ok(()),
        }
    }

    /// Frames older than [`PAIR_WAIT`]: the newest of them is shown alone
    /// (if one is due), the rest go back to the spares.
    fn expire(&mut self, now: u64) -> Result<(), ViewError> {
        let wait = PAIR_WAIT.as_nanos() as u64;
        let old = self
            .pending
            .iter()
            .take_while(|p| now.saturating_sub(p.2) >= wait)
            .count();
        if old == 0 {
            return Ok(());
        }
        for _ in 1..old {
            if let Some((m, _, _)) = self.pending.pop_front() {
                self.spare.push(m);
            }
        }
        match self.pending.pop_front() {
            Some((m, h, _)) if self.due(now) => self.show(now, m, h, false),
            Some((m, _, _)) => {
                self.spare.push(m);
                Ok(())
            }
            None => Ok(()),
        }
    }

    fn show(
        &mut self,
        now: u64,
        frame: Mat,
        h: FrameHeader,
        paired: bool,
    ) -> Result<(), ViewError> {
        let state = self.state(now, &h, paired);
        // The detection of this very frame, if it came; else the newest.
        let det = self
            .dets
            .iter()
            .rev()
            .find(|d| d.seq == h.seq)
            .or(self.dets.back())
            .copied();
        let c = self.cmd.filter(|c| paired && c.seq == h.seq);
        let now_s = h.capture_ns as f64 * 1e-9;
        let overlay = Overlay {
            trail: self
                .trail
                .iter()
                .map(|p| {
                    (
                        p.0 as f64 * 1e-9,
                        crate::output::overlay::trail_point(p.1[0], p.1[1]),
                    )
                })
                .collect(),
            now: now_s,
            rejected: self.rejected.iter().map(|r| r.1).collect(),
            raw: det
                .filter(|d| d.detected != 0)
                .map(|d| ([d.x_px, d.y_px], d.kept != 0)),
            landmarks: det.filter(|d| d.has_landmarks != 0).map(|d| d.landmarks),
            smooth: c.map(|c| [c.track.smooth_x_px, c.track.smooth_y_px]),
        };
        self.last_job_ns = now;
        self.frames_shown += 1;
        if let Some(j) = self.slot.put(Job {
            frame,
            seq: h.seq,
            overlay,
            state,
        }) {
            self.spare.push(j);
        }
        Ok(())
    }

    /// The readouts, as the page's `state` message.
    fn state(&self, now: u64, h: &FrameHeader, paired: bool) -> String {
        let mut lat: Vec<u64> = self.latency.iter().map(|l| l.1).collect();
        let recent: Vec<f64> = lat
            .iter()
            .skip(lat.len().saturating_sub(PLOT_POINTS))
            .map(|&us| us as f64 / 1000.0)
            .collect();
        lat.sort_unstable();
        let q = |p: f64| -> Option<f64> {
            (!lat.is_empty()).then(|| {
                let i = ((lat.len() - 1) as f64 * p).round() as usize;
                lat[i.min(lat.len() - 1)] as f64 / 1000.0
            })
        };
        let fps_in = match (self.frames_seen.front(), self.frames_seen.back()) {
            (Some(a), Some(b)) if b.0 > a.0 => (b.1 - a.1) as f64 / ((b.0 - a.0) as f64 * 1e-9),
            _ => 0.0,
        };
        let fps_out = match (self.commands_seen.front(), self.commands_seen.back()) {
            (Some(a), Some(b)) if b > a => {
                (self.commands_seen.len() - 1) as f64 / ((b - a) as f64 * 1e-9)
            }
            _ => 0.0,
        };
        let elapsed_s = now.saturating_sub(self.started_ns) as f64 * 1e-9;
        // Unix time of the capture, for a page measuring its own delay.
        let wall_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64() * 1000.0)
            .unwrap_or(0.0)
            - now.saturating_sub(h.capture_ns) as f64 * 1e-6;
        let d = self.dets.back().copied();
        // The readouts are the newest command's, whether or not it is this frame's.
        let c = self.cmd;
        serde_json::json!({
            "type": "state",
            "seq": h.seq,
            "frame": h.frame,
            "width": h.width,
            "height": h.height,
            "capture_wall_ms": wall_ms,
            "fps_in": fps_in,
            "fps_out": fps_out,
            "dropped_upstream": self.cmd_gaps.saturating_sub(self.view_skipped[1]),
            "view_skipped": self.view_skipped[0],
            "hand": d.map(|d| d.detected != 0),
            "confidence": d.filter(|d| d.detected != 0).map(|d| d.confidence),
            "detector": d.map(|d| DetectionMsg::detector_name(d.detector)),
            "landmarks": d.map(|d| d.has_landmarks != 0),
            "command_seq": c.map(|c| c.seq),
            "paired": paired,
            "theta_deg": c.map(|c| [c.theta1_deg, c.theta2_deg]),
            "pulse_us": c.map(|c| c.pulse_us),
            "target_m": c.map(|c| [c.track.arm_x_m, c.track.arm_y_m]),
            "latency_ms": {
                "last": self.latency.back().map(|l| l.1 as f64 / 1000.0),
                "p50": q(0.5),
                "p99": q(0.99),
                "n": lat.len(),
                "recent": recent,
            },
            "elapsed_s": elapsed_s,
            "viewers": self.viewers(),
            // The arm as its firmware outputs it (a joint not active yet: none).
            "ack": self.ack.map(|a| serde_json::json!({
                "pulse_us": a.pulse_us,
                "theta_deg": (a.pulse_us[0] > 0 && a.pulse_us[1] > 0)
                    .then(|| self.arm.joints_from_pulses(a.pulse_us).to_deg()),
                "acked": a.acked,
                "refused": a.refused,
                "command_seq": a.seq,
            })),
            "record": self.record.map(|r| serde_json::json!({
                "state": match r.state {
                    RecordStatusMsg::STATE_COUNTDOWN => "countdown",
                    RecordStatusMsg::STATE_RECORDING => "recording",
                    _ => "done",
                },
                "countdown_s": r.countdown_ms as f64 / 1000.0,
                "recorded_s": r.written as f64 / r.fps.max(1e-9),
                "seconds": r.limit as f64 / r.fps.max(1e-9),
                "frames": r.written,
                "repeated": r.repeated,
                "limit": r.limit,
                "frame": r.frame,
            })),
        })
        .to_string()
    }

    /// Stops the encoder and the server (pages are disconnected).
    pub fn finish(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.slot.stop();
        if let Some(h) = self.encoder.take() {
            let _ = h.join();
        }
        self.server = None;
    }
}

impl Drop for ViewNode {
    fn drop(&mut self) {
        self.stop();
    }
}

fn trim_front<T>(q: &mut VecDeque<T>, now: u64, keep_s: f64, t: impl Fn(&T) -> u64) {
    let keep = (keep_s * 1e9) as u64;
    while q.front().is_some_and(|x| now.saturating_sub(t(x)) > keep) {
        q.pop_front();
    }
}

fn encode_loop(slot: &Slot, board: &Board, quality: i32, max_width: i32, stamp: bool) {
    let mut encoder = crate::video::jpeg::JpegEncoder::new(quality);
    let mut small = Mat::default();
    let mut jpeg = Vec::new();
    while let Some(mut job) = slot.take() {
        let r = encode(
            &mut job,
            &mut small,
            &mut jpeg,
            &mut encoder,
            max_width,
            stamp,
        );
        match r {
            Ok(()) => board.publish(Post {
                jpeg: Arc::new(std::mem::take(&mut jpeg)),
                state: Arc::new(job.state),
            }),
            Err(e) => tracing::warn!(error = %e, seq = job.seq, "view: cannot encode a frame"),
        }
    }
}

fn encode(
    job: &mut Job,
    small: &mut Mat,
    jpeg: &mut Vec<u8>,
    encoder: &mut crate::video::jpeg::JpegEncoder,
    max_width: i32,
    stamp: bool,
) -> opencv::Result<()> {
    let o = &job.overlay;
    let h = job.frame.rows();
    crate::output::overlay::draw_frame_overlay(
        &mut job.frame,
        &crate::output::overlay::FrameOverlay {
            trail: &o.trail,
            now: o.now,
            span: (o.now - TRAIL_S, o.now),
            rejected: &o.rejected,
            raw: o.raw,
            landmarks: o.landmarks.as_ref(),
            smooth: o.smooth,
        },
        (h / 240).max(2),
    )?;
    let out: &mut Mat = if job.frame.cols() > max_width {
        let scale = max_width as f64 / job.frame.cols() as f64;
        let size = Size::new(max_width, (h as f64 * scale).round().max(1.0) as i32);
        imgproc::resize(&job.frame, small, size, 0.0, 0.0, imgproc::INTER_AREA)?;
        small
    } else {
        &mut job.frame
    };
    if stamp {
        stamp_seq(out, job.seq)?;
    }
    encoder
        .encode(out, jpeg)
        .map_err(|e| opencv::Error::new(opencv::core::StsError, e.to_string()))
}

/// Side of one block of the seq stamp, pixels.
pub const STAMP_BLOCK: i32 = 8;
/// Bits of the seq stamp (the low 16 of `seq`).
pub const STAMP_BITS: u32 = 16;

/// Writes the low 16 bits of `seq` as blocks along the top-left edge,
/// white for 1, black for 0, bit 0 first: big enough to survive JPEG.
pub fn stamp_seq(m: &mut Mat, seq: u64) -> opencv::Result<()> {
    for bit in 0..STAMP_BITS {
        let on = (seq >> bit) & 1 == 1;
        let c = if on {
            Scalar::all(255.0)
        } else {
            Scalar::all(0.0)
        };
        imgproc::rectangle(
            m,
            Rect::new(bit as i32 * STAMP_BLOCK, 0, STAMP_BLOCK, STAMP_BLOCK),
            c,
            -1,
            imgproc::LINE_8,
            0,
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(seq: u64) -> FrameHeader {
        FrameHeader {
            seq,
            capture_ns: monotonic_ns(),
            frame: seq,
            t_ns: 0,
            width: 64,
            height: 48,
            stride: 64 * 3,
            format: PixelFormat::BGR8,
        }
    }

    fn view() -> ViewNode {
        ViewNode::start(&ViewConfig {
            addr: "127.0.0.1:0".into(),
            max_fps: 120.0,
            ..ViewConfig::default()
        })
        .unwrap()
    }

    fn wait_for_post(board: &Board, after: u64) -> (u64, Post) {
        assert!(crate::engine::transport::poll_until(
            Duration::from_secs(5),
            || { board.newest().0 > after }
        ));
        board.newest()
    }

    #[test]
    fn a_frame_is_shown_with_its_own_command() {
        let mut v = view();
        let px = vec![90u8; 64 * 48 * 3];
        v.frame(&header(5), &px).unwrap();
        assert_eq!(v.frames_shown(), 0, "waits for its command");
        let c = CommandMsg {
            seq: 5,
            capture_ns: monotonic_ns(),
            theta1_deg: 12.5,
            theta2_deg: -3.0,
            pulse_us: [1500, 1400],
            ..CommandMsg::default()
        };
        v.command(&c).unwrap();
        assert_eq!(v.frames_shown(), 1);
        let (_, post) = wait_for_post(&v.board, 0);
        let s: serde_json::Value = serde_json::from_str(&post.state).unwrap();
        assert_eq!(s["seq"], 5);
        assert_eq!(s["command_seq"], 5);
        assert_eq!(s["theta_deg"][0], 12.5);
        assert_eq!(s["pulse_us"][1], 1400);
        assert!(s["latency_ms"]["p50"].as_f64().unwrap() >= 0.0);
        assert_eq!(&post.jpeg[..2], [0xff, 0xd8], "a JPEG");
        // A frame whose command never comes is shown alone, without the
        // last command's smooth point drawn as its own (after the idle
        // period: no page is open, so frames are shown twice a second).
        std::thread::sleep(IDLE_PERIOD);
        v.frame(&header(6), &px).unwrap();
        std::thread::sleep(PAIR_WAIT + Duration::from_millis(10));
        v.idle().unwrap();
        let (_, post) = wait_for_post(&v.board, 1);
        let s: serde_json::Value = serde_json::from_str(&post.state).unwrap();
        assert_eq!(
            (s["seq"].as_u64(), s["paired"].as_bool()),
            (Some(6), Some(false))
        );
        assert_eq!(
            s["command_seq"], 5,
            "the readouts say which command they show"
        );
    }

    #[test]
    fn a_short_or_foreign_frame_is_an_error_not_a_panic() {
        let mut v = view();
        assert!(v.frame(&header(1), &[0u8; 10]).is_err());
        let mut h = header(2);
        h.format = PixelFormat::YUYV;
        assert!(v.frame(&h, &vec![0u8; 64 * 48 * 3]).is_err());
        h = header(3);
        h.stride = 10;
        assert!(v.frame(&h, &vec![0u8; 64 * 48 * 3]).is_err());
    }

    #[test]
    fn the_stamp_survives_jpeg() {
        let mut m =
            Mat::new_rows_cols_with_default(48, 200, opencv::core::CV_8UC3, Scalar::all(120.0))
                .unwrap();
        stamp_seq(&mut m, 0xA5C3).unwrap();
        let mut buf = Vec::new();
        crate::video::jpeg::JpegEncoder::new(50)
            .encode(&m, &mut buf)
            .unwrap();
        let mut back = Mat::default();
        assert!(crate::video::jpeg::JpegDecoder::new()
            .unwrap()
            .decode(&buf, &mut back)
            .unwrap());
        let mut seq = 0u64;
        for bit in 0..STAMP_BITS {
            let px = back
                .at_2d::<opencv::core::Vec3b>(
                    STAMP_BLOCK / 2,
                    bit as i32 * STAMP_BLOCK + STAMP_BLOCK / 2,
                )
                .unwrap();
            if px[1] > 128 {
                seq |= 1 << bit;
            }
        }
        assert_eq!(seq, 0xA5C3);
    }

    #[test]
    fn exposure_is_anything_but_loopback() {
        assert!(!is_exposed(&"127.0.0.1:8080".parse().unwrap()));
        assert!(!is_exposed(&"[::1]:8080".parse().unwrap()));
        assert!(is_exposed(&"0.0.0.0:8080".parse().unwrap()));
        assert!(is_exposed(&"192.168.1.5:8080".parse().unwrap()));
    }
}
