//! Recording a demonstration with a live view (`mimic record --view`):
//! `pipelines/record.toml` — the source, the record stage writing the
//! video after a countdown, the view on the same frames and the recorder's
//! status — run in threads, its typed configuration set here.
//!
//! ```ignore
//! let job = RecordJob { source, out: "wave.mp4".into(), seconds: 8.0, countdown_s: 3.0, view };
//! let (reports, recorded) = app::record::record(&job, Some(status))?;
//! ```
//!
//! Plain `mimic record` needs no pipeline: it is
//! [`crate::stages::source::record::record`].

use std::path::PathBuf;
use std::sync::Arc;

use crate::engine::builtin::LoadError;
use crate::engine::config::{ConfigError, Override};
use crate::engine::runtime::{self, LiveStatus, NodeReport, RunError, RunOptions};
use crate::stages::registry::{self, CameraConfig, FileConfig, RecordConfig, StageConfig};
use crate::stages::source::paced::SourceSpec;
use crate::stages::source::record::Recorded;
use crate::stages::source::record_node::RecordOutcome;

/// A recording with a view.
#[derive(Clone, Debug)]
pub struct RecordJob {
    /// A camera or a file (paced); a synthetic source is not recorded.
    pub source: SourceSpec,
    pub out: PathBuf,
    pub seconds: f64,
    /// Seconds of frames shown, not written, first.
    pub countdown_s: f64,
    /// What attaches the view (`view.addr=…`).
    pub view: Override,
}

/// Why a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("a synthetic source is not recorded: pass a camera or a file")]
    Synthetic,
    #[error("the recording ended without a video")]
    NoVideo,
}

/// Runs the recording: the nodes' reports and what was written.
pub fn record(
    job: &RecordJob,
    status: Option<Arc<LiveStatus>>,
) -> Result<(Vec<NodeReport>, Recorded), RecordError> {
    let mut p = registry::load("builtin:record", std::slice::from_ref(&job.view))?;
    match &job.source {
        SourceSpec::File {
            path,
            realtime,
            trim,
            fps,
        } => registry::swap(
            &mut p,
            "source",
            StageConfig::File(FileConfig {
                path: Some(path.clone()),
                realtime: *realtime,
                from_s: trim.from_s,
                to_s: trim.to_s,
                fps: *fps,
            }),
        )?,
        SourceSpec::Camera(req) => {
            registry::configure(&mut p, "source", |c: &mut CameraConfig| {
                c.device = req.device.display().to_string();
                c.width = req.width;
                c.height = req.height;
                c.fps = req.fps;
                c.format.clone_from(&req.format);
            })?
        }
        SourceSpec::Synthetic { .. } => return Err(RecordError::Synthetic),
    }
    registry::configure(&mut p, "record", |r: &mut RecordConfig| {
        r.out = Some(job.out.clone());
        r.seconds = job.seconds;
        r.countdown_s = job.countdown_s;
    })?;
    let mut opts = RunOptions::fresh("rec");
    opts.status = status;
    runtime::cleanup_stale(crate::engine::transport::DEFAULT_DOMAIN);
    let (reports, sink) = runtime::run_threads(&p, &opts)?;
    let recorded = sink
        .and_then(|o| o.downcast::<RecordOutcome>())
        .ok_or(RecordError::NoVideo)?;
    Ok((reports, recorded.0))
}
