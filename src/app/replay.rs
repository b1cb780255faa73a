//! The batch replay as a library call: `pipelines/replay.toml` run in
//! threads mode for one video, its batch sink's summary returned.

use std::path::{Path, PathBuf};

use crate::engine::builtin::{toml_str, LoadError};
use crate::engine::config::{ConfigError, Override};
use crate::engine::runtime::{run_threads, ProgressFn, RunError, RunOptions};
use crate::plan::Summary;
use crate::stages::source::file::Trim;

/// Settings of a replay beyond the video.
#[derive(Clone, Debug, Default)]
pub struct ReplayJob {
    pub video: PathBuf,
    pub trim: Trim,
    pub out: PathBuf,
    pub arm: Option<PathBuf>,
    pub cascade: Option<PathBuf>,
    /// "mean_std" or "median_mad".
    pub outliers: Option<String>,
    pub k: Option<f64>,
    pub lambda: Option<f64>,
    pub render: bool,
    /// The static detector; `None`: the default (landmarks when installed).
    pub detector: Option<crate::stages::detect::Detector>,
    pub model: Option<crate::stages::detect::landmarks::Variant>,
    pub detector_threads: Option<usize>,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
    /// Files moved into `out` with the results.
    pub adopt: Vec<PathBuf>,
    /// A synthetic clip's ground truth (`synth` CSV), drawn in `detections.png`.
    pub truth: Option<PathBuf>,
}

/// A path as pipeline text (TOML strings are UTF-8): refused by name when
/// it is not, rather than mangled into a path that does not exist.
pub fn path_text(path: &Path, what: &'static str) -> Result<String, JobError> {
    path.to_str()
        .map(toml_str)
        .ok_or_else(|| JobError::NotUtf8 {
            what,
            path: path.to_path_buf(),
        })
}

impl ReplayJob {
    /// The `--set` overrides of `pipelines/replay.toml` for this job.
    pub fn overrides(&self) -> Result<Vec<String>, JobError> {
        for (what, p) in [("video", &self.video), ("output directory", &self.out)] {
            path_text(p, what)?;
        }
        for p in self
            .arm
            .iter()
            .chain(&self.cascade)
            .chain(&self.adopt)
            .chain(&self.truth)
        {
            path_text(p, "file")?;
        }
        let p = |p: &Path| toml_str(&p.display().to_string());
        let mut s = vec![
            format!("source.path={}", p(&self.video)),
            format!("sink.out={}", p(&self.out)),
            format!("sink.video={}", p(&self.video)),
        ];
        if let Some(f) = self.trim.from_s {
            s.push(format!("source.from_s={f:?}"));
        }
        if let Some(t) = self.trim.to_s {
            s.push(format!("source.to_s={t:?}"));
        }
        if let Some(a) = &self.arm {
            s.push(format!("arm.file={}", p(a)));
        }
        if let Some(c) = &self.cascade {
            s.push(format!("detect.cascade={}", p(c)));
        }
        if let Some(o) = &self.outliers {
            s.push(format!("sink.outliers={}", toml_str(o)));
        }
        if let Some(k) = self.k {
            s.push(format!("sink.k={k:?}"));
        }
        if let Some(l) = self.lambda {
            s.push(format!("sink.lambda={l:?}"));
        }
        if self.render {
            s.push("sink.render=true".into());
        }
        if let Some(d) = self.detector {
            s.push(format!("detect.detector={}", toml_str(d.name())));
        }
        if let Some(m) = self.model {
            s.push(format!("detect.model={}", toml_str(m.name())));
        }
        if let Some(t) = self.detector_threads {
            s.push(format!("detect.threads={t}"));
        }
        if self.force {
            s.push("sink.force=true".into());
        }
        if let Some(t) = &self.truth {
            s.push(format!("sink.truth={}", p(t)));
        }
        if !self.adopt.is_empty() {
            let files: Vec<String> = self.adopt.iter().map(|f| p(f)).collect();
            s.push(format!("sink.adopt=[{}]", files.join(",")));
        }
        Ok(s)
    }
}

/// Why a replay failed.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("{0}")]
    Set(#[from] ConfigError),
    #[error("the {what} path {path:?} is not UTF-8 text, which mimic cannot pass on: rename it")]
    NotUtf8 { what: &'static str, path: PathBuf },
}

/// Runs `pipelines/replay.toml` (threads mode) for `job`; `progress` is
/// told how it gets on. Ctrl-C stops it with [`RunError::Stopped`] and
/// nothing written (the previous result in `job.out` stays).
pub fn replay(job: &ReplayJob, progress: Option<ProgressFn>) -> Result<Summary, JobError> {
    let sets: Vec<Override> = job
        .overrides()?
        .iter()
        .map(|s| s.parse())
        .collect::<Result<_, ConfigError>>()?;
    let p = crate::stages::registry::load("builtin:replay", &sets)?;
    static RUNS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let run = RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut opts = RunOptions::new(&format!("mimicreplay{}x{run}", std::process::id()));
    opts.progress = progress;
    let (_, sink) = run_threads(&p, &opts)?;
    match sink.and_then(|o| o.downcast::<crate::plan::sink::BatchOutcome>()) {
        Some(b) => Ok(b.0),
        None => Err(JobError::Run(RunError::Other {
            node: "sink".into(),
            reason: "the replay pipeline ended without a plan".into(),
        })),
    }
}
