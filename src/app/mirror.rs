//! Live mirroring (`mimic mirror`): `pipelines/mirror.toml` with the camera
//! or a file played as if it were the camera, an arm on a serial port or a
//! dry run, in the mode asked for.
//!
//! ```ignore
//! let job = MirrorJob { source: MirrorSource::File("wave.mp4".into()), serial: None, ..MirrorJob::default() };
//! let ran = app::mirror::mirror(&job, &Tuning::default())?;
//! job.verdict(&ran)?; // the source broke off, or no hand was seen: an error
//! ```
//!
//! The settings become `--set` lines ([`MirrorJob::sets`]): in processes
//! mode every node is a child process that reads the pipeline and its
//! settings from its command line.

use std::path::PathBuf;

use crate::app::replay::{path_text, utf8, JobError};
use crate::app::run::{self, Ran, RunJobError, Tuning};
use crate::engine::builtin::toml_str;
use crate::engine::config::Override;

/// What the arm mirrors.
#[derive(Clone, Debug)]
pub enum MirrorSource {
    /// A V4L2 camera device.
    Camera(String),
    /// A video file, paced at its frame rate.
    File(PathBuf),
}

impl Default for MirrorSource {
    fn default() -> Self {
        MirrorSource::Camera("/dev/video0".into())
    }
}

/// A mirroring run.
#[derive(Clone, Debug, Default)]
pub struct MirrorJob {
    pub source: MirrorSource,
    /// Stop after this many seconds (a file: its first seconds).
    pub seconds: Option<f64>,
    /// The arm's serial port and baud rate; `None`: a dry run.
    pub serial: Option<(String, u32)>,
    /// Where `trajectory.csv` of the commands goes.
    pub out: Option<PathBuf>,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
    /// The pipeline's arm file.
    pub arm: Option<PathBuf>,
    /// Further `NODE.KEY=VALUE` lines, after these (the view, the detector, the user's).
    pub sets: Vec<String>,
}

/// Why mirroring failed.
#[derive(Debug, thiserror::Error)]
pub enum MirrorError {
    #[error(transparent)]
    Source(#[from] crate::stages::source::file::SourceError),
    #[error(transparent)]
    Path(#[from] JobError),
    #[error(transparent)]
    Run(#[from] RunJobError),
    /// The source's stream broke off (an unplugged camera).
    #[error("{reason}{}", .out.as_ref().map(|o| format!(" (what came before is in {})", o.display())).unwrap_or_default())]
    SourceFailed {
        reason: String,
        out: Option<PathBuf>,
    },
    /// The run ended without a single command for the arm.
    #[error("no command for the arm: no hand detected in {frames} frames of {from}")]
    NoCommand { frames: u64, from: String },
}

impl MirrorJob {
    /// The `--set` lines of `pipelines/mirror.toml` for this job.
    pub fn sets(&self) -> Result<Vec<String>, MirrorError> {
        let mut sets = Vec::new();
        match &self.source {
            MirrorSource::File(src) => {
                if !src.exists() {
                    return Err(
                        crate::stages::source::file::SourceError::NotFound(src.clone()).into(),
                    );
                }
                // The same pipeline with the camera swapped for the paced file source.
                sets.push("source.stage=file".to_string());
                sets.push(format!("source.path={}", path_text(src, "video")?));
                sets.push("source.realtime=true".to_string());
                // The first `seconds` of the file (it plays in real time).
                if let Some(s) = self.seconds {
                    sets.push(format!("source.to_s={s:?}"));
                }
            }
            MirrorSource::Camera(device) => {
                sets.push(format!("source.device={}", toml_str(device)));
                if let Some(s) = self.seconds {
                    sets.push(format!("source.seconds={s}"));
                }
            }
        }
        if let Some(a) = &self.arm {
            sets.push(Override::arm(utf8(a, "arm file")?).text);
        }
        if let Some((port, baud)) = &self.serial {
            sets.push(format!("serial.port={}", toml_str(port)));
            sets.push(format!("serial.baud={baud}"));
        }
        if let Some(out) = &self.out {
            sets.push(format!(
                "serial.out={}",
                path_text(out, "output directory")?
            ));
            if self.force {
                sets.push("serial.force=true".into());
            }
        }
        sets.extend(self.sets.iter().cloned());
        Ok(sets)
    }

    /// A run that ended: an error when its source broke off, or when it
    /// sent the arm nothing and was not stopped.
    pub fn verdict(&self, ran: &Ran) -> Result<(), MirrorError> {
        if let Some(f) = ran.failure() {
            return Err(MirrorError::SourceFailed {
                reason: f.to_string(),
                out: self.out.clone(),
            });
        }
        let commands: u64 = ran.nodes.iter().filter_map(|n| n.commands).sum();
        if commands == 0 && !crate::engine::signals::requested() {
            return Err(MirrorError::NoCommand {
                frames: ran.nodes.first().map_or(0, |n| n.sent),
                from: self.source_name(),
            });
        }
        Ok(())
    }

    /// What the source is, in the user's words.
    pub fn source_name(&self) -> String {
        match &self.source {
            MirrorSource::File(f) => f.display().to_string(),
            MirrorSource::Camera(d) => format!("camera {d}"),
        }
    }
}

/// Runs `job` as `tuning` says; [`MirrorJob::verdict`] says whether it went well.
pub fn mirror(job: &MirrorJob, tuning: &Tuning) -> Result<Ran, MirrorError> {
    Ok(run::run("builtin:mirror", &job.sets()?, tuning)?)
}
