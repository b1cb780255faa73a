//! The batch replay's sink: it collects a clip's detections from the
//! pipeline and, at the end of the stream, runs [`crate::plan::plan`] over
//! them and writes the outputs (all files or none).

use serde::Deserialize;
use std::path::PathBuf;

use crate::arm::Arm;
use crate::engine::runtime::{Progress, ProgressFn};
use crate::engine::stage::{Ending, Outcome, Received, RunCtx, Sink, StageError, Stopped};
use crate::engine::supervisor::NodeSummary;
use crate::msg::DetectionMsg;
use crate::output::staged::Staged;
use crate::plan::{self, Observation, PlanConfig, ReplayError, Summary};
use crate::stages::detect::{Detection, Source as DetSource};
use crate::stages::outlier::Statistic;
use crate::stages::smooth::spline::Lambda;
use crate::stages::source::file::{FrameMeta, Trim, VideoInfo, VideoSource};
use crate::stages::{load_arm, ArmFileError, SinkError};

fn source_of(code: u8) -> DetSource {
    match code {
        DetectionMsg::SOURCE_CASCADE => DetSource::Cascade,
        DetectionMsg::SOURCE_MOTION => DetSource::Motion,
        DetectionMsg::SOURCE_LANDMARKS => DetSource::Landmarks,
        _ => DetSource::Skin,
    }
}

/// Why the batch sink failed: what any sink may meet, or stages 3–7 and
/// their outputs.
#[derive(Debug, thiserror::Error)]
pub enum BatchSinkError {
    #[error(transparent)]
    Sink(#[from] SinkError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    Write(#[from] crate::output::replay::WriteError),
}

impl From<ArmFileError> for BatchSinkError {
    fn from(e: ArmFileError) -> Self {
        Self::Sink(e.into())
    }
}

impl From<crate::output::staged::OutputError> for BatchSinkError {
    fn from(e: crate::output::staged::OutputError) -> Self {
        Self::Sink(e.into())
    }
}

/// Collects a clip's detections and runs the batch stages at its end.
pub struct BatchPlanSink {
    cfg: BatchPlanConfig,
    /// The output directory (`cfg.out`, which must be set).
    out: PathBuf,
    /// Created at the start so an unwritable output fails before any decoding.
    staged: Staged,
    obs: Vec<Observation>,
    /// The pipeline's arm.
    arm: Arm,
    size: (u32, u32),
    detector: u8,
    started: std::time::Instant,
    /// `started` on the frames' clock (`monotonic_ns`).
    started_ns: u64,
    /// The first frame's capture time and when the last detection came in
    /// (`monotonic_ns`): the stream's span, start-up and planning left out.
    first_capture_ns: Option<u64>,
    last_in_ns: u64,
    /// The file source's trim, for the summary and the overlay.
    trim: Trim,
    /// `cfg.video` opened once more, for what the stream does not carry: its
    /// properties, and its first frame as the figures' background. Done at
    /// the stream's first detection, while the detector works on the next
    /// frames, instead of after the last one (40-50 ms of a 720p clip); with
    /// `--from`, by a seek to a second before the trim instead of decoding
    /// every frame before it a second time (`--from 8` on a 12.6 s 720p
    /// clip: the stream 0.70-0.72 s against 0.78-0.84 s).
    reopened: Option<Reopened>,
}

type Reopened = Result<(VideoInfo, Option<crate::output::figures::replay::Frame>), ReplayError>;

impl BatchPlanSink {
    pub fn new(cfg: &BatchPlanConfig, trim: Trim) -> Result<Self, BatchSinkError> {
        let Some(out) = cfg.out.clone() else {
            return Err(SinkError::Other(
                "batch_plan: `out` (the output directory) is not set; use --set sink.out=DIR"
                    .into(),
            )
            .into());
        };
        // Loaded once, now: a bad arm file fails before any frame is decoded.
        let arm = load_arm(cfg.arm.as_deref())?;
        Ok(Self {
            arm,
            staged: Staged::new(&out, crate::output::staged::Replace::from_force(cfg.force))?,
            out,
            cfg: cfg.clone(),
            obs: Vec::new(),
            size: (0, 0),
            detector: 0,
            started: std::time::Instant::now(),
            started_ns: crate::msg::monotonic_ns(),
            first_capture_ns: None,
            last_in_ns: 0,
            trim,
            reopened: None,
        })
    }

    pub fn push(&mut self, m: &DetectionMsg) {
        if self.reopened.is_none() {
            self.reopened = reopen(&self.cfg, self.trim);
        }
        self.size = (m.width, m.height);
        self.detector = m.detector;
        self.first_capture_ns.get_or_insert(m.capture_ns);
        self.last_in_ns = crate::msg::monotonic_ns();
        let hand = (m.detected != 0).then(|| Detection {
            x: m.x_px,
            y: m.y_px,
            radius: m.radius_px,
            confidence: m.confidence as f64,
            source: source_of(m.source),
        });
        self.obs.push(Observation {
            meta: FrameMeta {
                index: m.frame,
                t_s: m.t_ns as f64 * 1e-9,
            },
            hand,
            landmarks: (m.has_landmarks != 0).then_some(m.landmarks),
        });
    }

    /// Runs stages 3–7 and writes DIR (all files or none). `progress` is
    /// told when planning and rendering start and how rendering gets on;
    /// when `stopped` says so (Ctrl-C), nothing is committed.
    pub fn finish(
        self,
        progress: Option<&ProgressFn>,
        stopped: &dyn Fn() -> bool,
    ) -> Result<Summary, BatchSinkError> {
        let tell = |p: Progress| {
            if let Some(f) = progress {
                f(p)
            }
        };
        tell(Progress::Planning);
        let trim = self.trim;
        let arm = &self.arm;
        let staged = self.staged;
        if self.obs.is_empty() {
            return Err(BatchSinkError::Replay(match &self.cfg.video {
                Some(v) if trim == Trim::default() => ReplayError::Source(
                    crate::stages::source::file::SourceError::ZeroFrames(v.clone()),
                ),
                _ => ReplayError::EmptyWindow,
            }));
        }
        let (video, first_frame) = match self.reopened.or_else(|| reopen(&self.cfg, trim)) {
            None => (
                VideoInfo {
                    path: PathBuf::new(),
                    width: self.size.0 as i32,
                    height: self.size.1 as i32,
                    fps: estimate_fps(&self.obs),
                    frame_count: self.obs.len() as u64,
                },
                None,
            ),
            Some(r) => r?,
        };
        let detect_s = self.started.elapsed().as_secs_f64();
        let first_ns = self.first_capture_ns.unwrap_or(self.started_ns);
        let start_s = first_ns.saturating_sub(self.started_ns) as f64 * 1e-9;
        let stream_s = self.last_in_ns.saturating_sub(first_ns) as f64 * 1e-9;
        let cfg = PlanConfig {
            statistic: self.cfg.outliers,
            k: self.cfg.k,
            lambda: self.cfg.lambda.map(Lambda::Fixed).unwrap_or(Lambda::Gcv),
            reacquire_radii: self.cfg.reacquire_radii,
        };
        let size = [self.size.0 as f64, self.size.1 as f64];
        let plan = plan::plan(&self.obs, size, arm, &cfg)?;
        // A video that moves into the output with it (the demo's) is named
        // by where it will be, not by the scratch file it is read from now.
        let recorded = match self
            .cfg
            .video
            .as_deref()
            .and_then(|v| Some((v, v.file_name()?)))
        {
            Some((v, name)) if self.cfg.adopt.iter().any(|a| a == v) => VideoInfo {
                path: self.out.join(name),
                ..video.clone()
            },
            _ => video.clone(),
        };
        let extra = figure_inputs(&self.cfg, first_frame)?;
        crate::output::replay::write_outputs(
            &staged,
            &plan,
            &recorded,
            arm,
            DetectionMsg::detector_name(self.detector),
            &extra,
        )?;
        let plan_s = self.started.elapsed().as_secs_f64() - detect_s;
        let mut render_s = None;
        if let Some(v) = self
            .cfg
            .video
            .as_deref()
            .filter(|_| self.cfg.render && !stopped())
        {
            let t0 = std::time::Instant::now();
            let total = video.frame_count;
            tell(Progress::Rendering { done: 0, total });
            crate::output::replay::render(&staged, &plan, v, trim, arm, &mut |done| {
                tell(Progress::Rendering { done, total })
            })?;
            render_s = Some(t0.elapsed().as_secs_f64());
        }
        if stopped() {
            // The staging directory goes with `staged`; the previous result stays.
            return Err(SinkError::Stopped.into());
        }
        for from in &self.cfg.adopt {
            let Some(name) = from.file_name().and_then(|n| n.to_str()) else {
                return Err(SinkError::Other(format!(
                    "cannot adopt {}: no file name",
                    from.display()
                ))
                .into());
            };
            std::fs::rename(from, staged.path(name)).map_err(|source| SinkError::Io {
                what: format!("moving {} into the output", from.display()),
                source,
            })?;
        }
        let out_dir = staged.commit()?;
        Ok(Summary {
            frames: self.obs.len(),
            video: recorded,
            plan,
            wall_s: self.started.elapsed().as_secs_f64(),
            detect_s,
            start_s,
            stream_s,
            plan_s,
            render_s,
            out_dir,
        })
    }
}

/// `cfg.video` opened for its properties and first frame (see
/// `BatchPlanSink::reopened`); `None` without a video.
fn reopen(cfg: &BatchPlanConfig, trim: Trim) -> Option<Reopened> {
    let v = cfg.video.as_ref()?;
    Some(
        VideoSource::open(v, trim)
            .map_err(ReplayError::from)
            .map(|mut src| {
                // With `--from`, not every frame before the trim once more.
                if let Err(e) = src.skip_to_trim() {
                    tracing::debug!(error = %e, "decoding up to the trim for the background");
                }
                (src.info().clone(), first_frame(&mut src))
            }),
    )
}

/// The first frame of `src`, for the figures' background. A first frame
/// that cannot be read again only leaves the background out (the clip was
/// just decoded).
fn first_frame(src: &mut VideoSource) -> Option<crate::output::figures::replay::Frame> {
    let mut mat = opencv::core::Mat::default();
    match src.read(&mut mat) {
        Ok(Some(_)) => crate::output::figures::replay::Frame::from_bgr(&mat),
        Ok(None) => None,
        Err(e) => {
            tracing::warn!(video = %src.info().path.display(), error = %e, "detections.png drawn without the first frame");
            None
        }
    }
}

/// The figures' inputs: the first frame and the ground truth (a truth
/// file that cannot be read is an error).
fn figure_inputs(
    cfg: &BatchPlanConfig,
    first_frame: Option<crate::output::figures::replay::Frame>,
) -> Result<crate::output::replay::FigureInputs, BatchSinkError> {
    let truth = match &cfg.truth {
        None => Vec::new(),
        Some(t) => crate::synth::read_truth_csv(t)
            .map_err(|e| SinkError::Other(format!("ground truth {}: {e}", t.display())))?,
    };
    Ok(crate::output::replay::FigureInputs { first_frame, truth })
}

fn estimate_fps(obs: &[Observation]) -> f64 {
    match (obs.first(), obs.last()) {
        (Some(a), Some(b)) if b.meta.t_s > a.meta.t_s && obs.len() > 1 => {
            (obs.len() - 1) as f64 / (b.meta.t_s - a.meta.t_s)
        }
        _ => 30.0,
    }
}

/// What a batch run produced: the summary of stages 3–7.
#[derive(Debug)]
pub struct BatchOutcome(pub Summary);

impl Outcome for BatchOutcome {
    fn summarize(&self, s: &mut NodeSummary) {
        s.summary = Some(plan::summary_text(&self.0));
    }
}

impl Sink for BatchPlanSink {
    fn take(&mut self, m: Received<'_>, ctx: &RunCtx) -> Result<(), StageError> {
        let Received::Detection(d) = m else {
            return Err(format!("batch_plan takes detections, not {}", m.ty()).into());
        };
        self.push(d);
        if let Some(p) = ctx.progress {
            p(Progress::Received(self.obs.len() as u64));
        }
        Ok(())
    }

    fn finish(self: Box<Self>, complete: bool, ctx: &RunCtx) -> Ending {
        // A source stopped by Ctrl-C ends its stream early too: never write
        // a plan of half a clip.
        if !complete || ctx.stopped() {
            return Err(Box::new(Stopped));
        }
        match (*self).finish(ctx.progress, &|| ctx.stopped()) {
            Ok(s) => Ok(Some(Box::new(BatchOutcome(s)))),
            Err(BatchSinkError::Sink(SinkError::Stopped)) => Err(Box::new(Stopped)),
            Err(e) => Err(Box::new(e)),
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BatchPlanConfig {
    /// The output directory (required).
    #[serde(deserialize_with = "crate::files::path_or_none")]
    pub out: Option<PathBuf>,
    pub arm: Option<String>,
    pub outliers: Statistic,
    pub k: f64,
    pub lambda: Option<f64>,
    /// The network's hand this many of its palm radii from a model-free run
    /// next to it rejects that run (`stages::outlier::reacquire`); 0: never.
    pub reacquire_radii: f64,
    /// Also write overlay.mp4 (re-reads `video`).
    pub render: bool,
    /// The video, for the overlay and the summary (normally the file source's path).
    #[serde(deserialize_with = "crate::files::path_or_none")]
    pub video: Option<PathBuf>,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
    /// Files moved into the output with the results (the demo's clip and truth).
    pub adopt: Vec<PathBuf>,
    /// A synthetic clip's ground truth (`mimic synth`'s `.truth.csv`), drawn
    /// in `detections.png`.
    #[serde(deserialize_with = "crate::files::path_or_none")]
    pub truth: Option<PathBuf>,
}

impl Default for BatchPlanConfig {
    fn default() -> Self {
        Self {
            out: None,
            arm: None,
            outliers: Statistic::MeanStd,
            k: 2.0,
            lambda: None,
            reacquire_radii: crate::stages::outlier::reacquire::Reacquire::default().radii,
            render: false,
            video: None,
            force: false,
            adopt: Vec::new(),
            truth: None,
        }
    }
}
