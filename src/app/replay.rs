//! The batch replay as a library call: `pipelines/replay.toml` run in
//! threads mode for one video, its batch sink's summary returned.

use std::path::{Path, PathBuf};

use crate::engine::builtin::{toml_str, LoadError};
use crate::engine::config::{ConfigError, Override};
use crate::engine::runtime::{run_threads, ProgressFn, RunError, RunOptions};
use crate::engine::Pipeline;
use crate::plan::Summary;
use crate::stages::outlier::Statistic;
use crate::stages::registry::{self, BatchPlanConfig, DetectConfig, FileConfig};
use crate::stages::source::file::Trim;

/// Settings of a replay beyond the video.
#[derive(Clone, Debug, Default)]
pub struct ReplayJob {
    pub video: PathBuf,
    pub trim: Trim,
    pub out: PathBuf,
    pub arm: Option<PathBuf>,
    pub cascade: Option<PathBuf>,
    /// The outlier rule; `None`: the pipeline's (mean + k·σ).
    pub outliers: Option<Statistic>,
    pub k: Option<f64>,
    pub lambda: Option<f64>,
    pub render: bool,
    /// The static detector; `None`: the default (landmarks when installed).
    pub detector: Option<crate::stages::detect::Detector>,
    pub model: Option<crate::stages::detect::landmarks::Variant>,
    pub backend: Option<crate::stages::detect::landmarks::Backend>,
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
    utf8(path, what).map(toml_str)
}

/// `path` as UTF-8 text, or [`JobError::NotUtf8`] naming it.
pub fn utf8<'a>(path: &'a Path, what: &'static str) -> Result<&'a str, JobError> {
    path.to_str().ok_or_else(|| JobError::NotUtf8 {
        what,
        path: path.to_path_buf(),
    })
}

impl ReplayJob {
    /// `pipelines/replay.toml` set up for this job: its typed stage
    /// configurations changed, each checked again.
    pub fn pipeline(&self) -> Result<Pipeline, JobError> {
        // OpenCV and the outputs take paths as UTF-8 text: refuse others by name.
        for (what, p) in [("video", &self.video), ("output directory", &self.out)] {
            utf8(p, what)?;
        }
        for p in self.cascade.iter().chain(&self.adopt).chain(&self.truth) {
            utf8(p, "file")?;
        }
        // The arm is the pipeline's, named in its text.
        let arm = match &self.arm {
            Some(a) => vec![Override::arm(utf8(a, "arm file")?)],
            None => Vec::new(),
        };
        let mut p = registry::load("builtin:replay", &arm)?;
        registry::configure(&mut p, "source", |f: &mut FileConfig| {
            f.path = Some(self.video.clone());
            f.from_s = self.trim.from_s;
            f.to_s = self.trim.to_s;
        })?;
        registry::configure(&mut p, "detect", |d: &mut DetectConfig| {
            d.cascade.clone_from(&self.cascade);
            d.detector = self.detector.or(d.detector);
            d.model = self.model.unwrap_or(d.model);
            d.backend = self.backend.or(d.backend);
            d.threads = self.detector_threads.unwrap_or(d.threads);
        })?;
        registry::configure(&mut p, "sink", |b: &mut BatchPlanConfig| {
            b.out = Some(self.out.clone());
            b.video = Some(self.video.clone());
            b.outliers = self.outliers.unwrap_or(b.outliers);
            b.k = self.k.unwrap_or(b.k);
            b.lambda = self.lambda.or(b.lambda);
            b.render = self.render;
            b.force = self.force;
            b.adopt.clone_from(&self.adopt);
            b.truth.clone_from(&self.truth);
        })?;
        Ok(p)
    }
}

/// The library entry for the movement a replay of `video` (trimmed to
/// `trim`) learned for `arm`, saved now.
pub fn movement(
    name: &str,
    video: &Path,
    trim: Trim,
    arm: &crate::arm::Arm,
    summary: &Summary,
) -> crate::library::Movement {
    let commands = crate::arm::playback::commands_of(&summary.plan.rows);
    let duration_s = match (commands.first(), commands.last()) {
        (Some(f), Some(l)) => l.t_s - f.t_s,
        _ => 0.0,
    };
    crate::library::Movement {
        name: name.to_owned(),
        source: video.display().to_string(),
        from_s: trim.from_s,
        to_s: trim.to_s,
        arm: arm.name.clone(),
        saved_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
        frames: summary.frames as u64,
        duration_s,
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
    let p = job.pipeline()?;
    let mut opts = RunOptions::fresh("mimicreplay");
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::runtime::Progress;
    use std::sync::{Arc, Mutex};

    #[test]
    fn rendering_reports_the_frames_written_so_far() {
        let d = tempfile::tempdir().unwrap();
        let video = d.path().join("clip.mp4");
        let cfg = crate::synth::SynthConfig {
            seconds: 1.0,
            ..crate::synth::SynthConfig::default()
        };
        let truth = crate::synth::write_demo(&cfg, &video).unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let s2 = seen.clone();
        let progress: ProgressFn = Arc::new(move |p| {
            if let Progress::Rendering { done, total } = p {
                s2.lock().unwrap().push((done, total));
            }
        });
        let job = ReplayJob {
            video,
            out: d.path().join("out"),
            detector: Some(crate::stages::detect::Detector::Skin),
            render: true,
            ..ReplayJob::default()
        };
        replay(&job, Some(progress)).unwrap();
        let n = truth.len() as u64;
        let seen = seen.lock().unwrap();
        // 0 when it starts, then one more after each frame, up to all of them.
        let want: Vec<(u64, u64)> = (0..=n).map(|done| (done, n)).collect();
        assert_eq!(*seen, want);
        assert!(d.path().join("out/overlay.mp4").is_file());
    }
}
