//! Stage 1's recording as a pipeline node (`record --view`): frames in on a
//! lossless connection, the first `countdown_s` (by capture time) passed
//! over, then written until `seconds` of them are ([`Recorder`]: lost frames
//! repeated, a temporary name until complete). Each frame taken is answered
//! on the `status` output (countdown, frames written) for a view, and the
//! status line says the same. At the limit it ends the run (a camera would
//! go on).

use opencv::core::Mat;
use opencv::prelude::*;
use serde::Deserialize;
use std::path::PathBuf;

use crate::engine::stage::{
    Ending, FrameView, Frames, Outcome, Processed, RunCtx, Stage, StageError,
};
use crate::engine::supervisor::NodeSummary;
use crate::msg::{PixelFormat, RecordStatusMsg};
use crate::stages::source::node::SourceConfig;
use crate::stages::source::record::{Recorded, Recorder};

/// The recording node.
pub struct RecordNode {
    out: std::path::PathBuf,
    seconds: f64,
    fps: f64,
    limit: u64,
    countdown_ns: u64,
    rec: Option<Recorder>,
    size: (i32, i32),
    first_ns: Option<u64>,
    done: bool,
    /// What the status line says now.
    phase: String,
}

impl RecordNode {
    /// A recorder of the frames of `source` (`None`: its input is not a
    /// source node, so `cfg.fps` must say the rate).
    pub fn new(cfg: &RecordConfig, source: Option<SourceConfig>) -> Result<Self, StageError> {
        let out = cfg
            .out
            .clone()
            .ok_or("`out` is not set; use --set record.out=VIDEO")?;
        let fps = match source {
            _ if cfg.fps > 0.0 => cfg.fps,
            Some(s) => s.fps()?,
            None => return Err("reads frames from a node that is not a source: set fps = F".into()),
        };
        if !(fps.is_finite() && fps > 0.0) {
            return Err(format!("the source's frame rate {fps} is not positive").into());
        }
        Ok(Self {
            out,
            seconds: cfg.seconds,
            fps,
            limit: (cfg.seconds * fps).round().max(1.0) as u64,
            countdown_ns: (cfg.countdown_s * 1e9) as u64,
            rec: None,
            size: (0, 0),
            first_ns: None,
            done: false,
            phase: String::new(),
        })
    }

    /// Writes one frame; whether the recording is complete.
    fn write(&mut self, f: &dyn FrameView, ctx: &RunCtx) -> Result<bool, StageError> {
        let h = *f.header();
        let bad = |reason: String| format!("frame {}: {reason}", h.frame);
        let (w, hgt) = (h.width as i32, h.height as i32);
        let row = 3 * h.width as usize;
        let stride = h.stride as usize;
        let pixels = f.pixels();
        if h.format != PixelFormat::BGR8
            || w <= 0
            || hgt <= 0
            || stride < row
            || pixels.len() < stride * (h.height as usize - 1) + row
        {
            return Err(bad(format!(
                "{}x{} {:?} in {} bytes is not a BGR8 image",
                h.width,
                h.height,
                h.format,
                pixels.len()
            ))
            .into());
        }
        if self.rec.is_none() {
            self.rec = Some(Recorder::create(&self.out, self.seconds, self.fps, w, hgt)?);
            self.size = (w, hgt);
        }
        if self.size != (w, hgt) {
            return Err(bad(format!(
                "the frame size changed from {}x{} to {w}x{hgt}",
                self.size.0, self.size.1
            ))
            .into());
        }
        let Some(r) = self.rec.as_mut() else {
            return Err("no recorder".into());
        };
        let mut m = match r.spare() {
            m if m.cols() == w && m.rows() == hgt => m,
            _ => Mat::new_rows_cols_with_default(
                hgt,
                w,
                opencv::core::CV_8UC3,
                opencv::core::Scalar::all(0.0),
            )
            .map_err(|e| e.message)?,
        };
        {
            let dst = m.data_bytes_mut().map_err(|e| e.message)?;
            for y in 0..h.height as usize {
                dst[y * row..(y + 1) * row].copy_from_slice(&pixels[y * stride..y * stride + row]);
            }
        }
        let stop = r.push(m, h.frame, &mut |_, _| ctx.stopped())?;
        Ok(stop || r.full())
    }
}

impl Stage for RecordNode {
    type In = Frames;
    type Out = RecordStatusMsg;

    fn process(&mut self, f: &dyn FrameView, ctx: &RunCtx) -> Processed<RecordStatusMsg> {
        if self.done {
            return Ok(None);
        }
        let h = *f.header();
        let since = h
            .capture_ns
            .saturating_sub(*self.first_ns.get_or_insert(h.capture_ns));
        let mut msg = RecordStatusMsg {
            seq: h.seq,
            capture_ns: h.capture_ns,
            frame: h.frame,
            limit: self.limit,
            fps: self.fps,
            ..RecordStatusMsg::default()
        };
        if since < self.countdown_ns {
            msg.state = RecordStatusMsg::STATE_COUNTDOWN;
            msg.countdown_ms = (self.countdown_ns - since).div_ceil(1_000_000);
        } else {
            self.done = self.write(f, ctx)?;
            if let Some(r) = &self.rec {
                (msg.written, msg.repeated) = r.written();
            }
            msg.state = if self.done {
                RecordStatusMsg::STATE_DONE
            } else {
                RecordStatusMsg::STATE_RECORDING
            };
        }
        if let Some(st) = ctx.status {
            let text = match msg.state {
                RecordStatusMsg::STATE_COUNTDOWN => {
                    format!("recording in {}…", msg.countdown_ms.div_ceil(1000))
                }
                _ => format!(
                    "● REC {:.1} of {:.1} s ({} frames{})",
                    msg.written as f64 / self.fps,
                    self.limit as f64 / self.fps,
                    msg.written,
                    if msg.repeated > 0 {
                        format!(", {} repeated", msg.repeated)
                    } else {
                        String::new()
                    }
                ),
            };
            if text != self.phase {
                st.set_phase(Some(text.clone()));
                self.phase = text;
            }
            st.frames_in
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        if self.done {
            // The rest of the run stops; what is still coming is not written.
            ctx.end_run();
        }
        Ok(Some(msg))
    }

    fn finish(&mut self, _complete: bool, ctx: &RunCtx) -> Ending {
        if let Some(st) = ctx.status {
            st.set_phase(None);
        }
        let Some(rec) = self.rec.take() else {
            return Err(Box::new(
                crate::stages::source::record::RecordError::NoFrames,
            ));
        };
        let (frames, repeated) = rec.finish()?;
        Ok(Some(Box::new(RecordOutcome(Recorded {
            path: self.out.clone(),
            frames,
            width: self.size.0,
            height: self.size.1,
            fps: self.fps,
            repeated,
            source: None,
        }))))
    }
}

/// What a recording produced: the video written.
#[derive(Debug)]
pub struct RecordOutcome(pub Recorded);

impl Outcome for RecordOutcome {
    fn summarize(&self, s: &mut NodeSummary) {
        let r = &self.0;
        s.summary = Some(format!(
            "recorded         {} frames ({}x{}, {:.2} fps, {} repeated) to {}\n",
            r.frames,
            r.width,
            r.height,
            r.fps,
            r.repeated,
            r.path.display()
        ));
    }
}

/// A recording (`mimic record`, as a pipeline: `record --view`).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// The video file to write (written under a temporary name, renamed when
    /// complete); required.
    #[serde(deserialize_with = "crate::files::path_or_none")]
    pub out: Option<PathBuf>,
    /// Seconds to record, at the source's rate.
    pub seconds: f64,
    /// Seconds of frames passed on (to a view) but not written before recording starts.
    pub countdown_s: f64,
    /// The rate to write at; 0: the frame source's (a camera: the rate asked of it).
    pub fps: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            out: None,
            seconds: 10.0,
            countdown_s: 0.0,
            fps: 0.0,
        }
    }
}
