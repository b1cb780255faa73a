//! The built-in demonstration as a library call: a synthetic clip rendered
//! into a scratch directory beside the output, replayed like any video, and
//! moved into the output with the results, so the output still appears all
//! at once (a crash leaves only a scratch directory the next run removes).
//!
//! ```no_run
//! # use mimic::app::{demo::{Demo, DemoJob}, replay::ReplayJob};
//! let job = DemoJob { clip: Default::default(), replay: ReplayJob { out: "runs/demo".into(), ..Default::default() } };
//! let mut demo = Demo::new(job)?;  // the scratch directory
//! demo.render()?;                  // the clip and its ground truth
//! let run = demo.replay(None)?;    // the replay, and its accuracy
//! println!("{:.2} px", run.accuracy.smooth_rmse_px);
//! # Ok::<(), mimic::app::demo::DemoError>(())
//! ```

use std::path::{Path, PathBuf};

use crate::app::replay::{self, JobError, ReplayJob};
use crate::engine::runtime::ProgressFn;
use crate::output::staged::Scratch;
use crate::plan::{Plan, Summary};
use crate::synth::{self, SynthConfig, SynthError, TruthRow};

/// A demonstration: the clip to render and the replay of it (whose
/// `video`, `adopt` and `truth` the demo fills in).
#[derive(Clone, Debug, Default)]
pub struct DemoJob {
    pub clip: SynthConfig,
    pub replay: ReplayJob,
}

/// A demonstration under way: its scratch directory, removed on drop.
pub struct Demo {
    job: DemoJob,
    video: PathBuf,
    /// The clip's ground truth, once rendered.
    truth: Vec<TruthRow>,
    _scratch: Scratch,
}

/// What a demonstration gave: the replay's summary and how close its path
/// came to the clip's ground truth.
#[derive(Debug)]
pub struct DemoRun {
    pub summary: Summary,
    pub accuracy: Accuracy,
}

/// The learned path against the ground truth, over the frames that have both.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Accuracy {
    /// RMS distance of the smoothed path, pixels (NaN: no smoothed point).
    pub smooth_rmse_px: f64,
    /// The same as a percentage of the frame diagonal.
    pub smooth_rmse_pct: f64,
    /// RMS distance of the raw detections, pixels (NaN: none).
    pub raw_rmse_px: f64,
}

/// Why a demonstration failed.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("cannot write output directory {}", out.display())]
    Scratch {
        out: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Synth(#[from] SynthError),
    /// The replay of the rendered clip `video` failed.
    #[error("the replay of the demonstration {} failed", video.display())]
    Replay { source: JobError, video: PathBuf },
}

impl Demo {
    /// Makes the scratch directory beside `job.replay.out`.
    pub fn new(job: DemoJob) -> Result<Demo, DemoError> {
        let out = &job.replay.out;
        let parent = out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "demo".into());
        let scratch = Scratch::new(parent, &name).map_err(|source| DemoError::Scratch {
            out: out.clone(),
            source,
        })?;
        let video = scratch.path("demo.mp4");
        Ok(Demo {
            job,
            video,
            truth: Vec::new(),
            _scratch: scratch,
        })
    }

    /// The clip's frame count.
    pub fn frames(&self) -> u64 {
        self.job.clip.frame_count()
    }

    /// Renders the clip and its ground truth CSV into the scratch directory.
    pub fn render(&mut self) -> Result<(), DemoError> {
        self.truth = synth::write_demo(&self.job.clip, &self.video)?;
        Ok(())
    }

    /// Replays the clip [`render`](Self::render) made into the output (the
    /// clip and its truth move in with the results); `progress` is told how
    /// it gets on.
    pub fn replay(self, progress: Option<ProgressFn>) -> Result<DemoRun, DemoError> {
        let truth_csv = synth::truth_csv_path(&self.video);
        let job = ReplayJob {
            video: self.video.clone(),
            adopt: vec![self.video.clone(), truth_csv.clone()],
            truth: Some(truth_csv),
            ..self.job.replay.clone()
        };
        let summary = replay::replay(&job, progress).map_err(|source| DemoError::Replay {
            source,
            video: self.video.clone(),
        })?;
        let (w, h) = (
            f64::from(self.job.clip.width),
            f64::from(self.job.clip.height),
        );
        let accuracy = accuracy(&summary.plan, &self.truth, w, h);
        Ok(DemoRun { summary, accuracy })
    }
}

/// How close the plan's path is to `truth`, in a `w`×`h` frame.
pub fn accuracy(plan: &Plan, truth: &[TruthRow], w: f64, h: f64) -> Accuracy {
    let (mut s2, mut ns, mut r2, mut nr) = (0.0, 0usize, 0.0, 0usize);
    for row in &plan.rows {
        let Some(t) = truth.iter().find(|t| t.frame == row.frame) else {
            continue;
        };
        if let Some(s) = row.smooth {
            s2 += (s[0] - t.x_px).powi(2) + (s[1] - t.y_px).powi(2);
            ns += 1;
        }
        if let Some(r) = row.raw {
            r2 += (r[0] - t.x_px).powi(2) + (r[1] - t.y_px).powi(2);
            nr += 1;
        }
    }
    let rmse = |s: f64, n: usize| {
        if n > 0 {
            (s / n as f64).sqrt()
        } else {
            f64::NAN
        }
    };
    let smooth = rmse(s2, ns);
    Accuracy {
        smooth_rmse_px: smooth,
        smooth_rmse_pct: 100.0 * smooth / w.hypot(h),
        raw_rmse_px: rmse(r2, nr),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_demo_lands_in_its_output_with_its_clip() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("demo");
        let job = DemoJob {
            clip: SynthConfig {
                seconds: 1.0,
                ..SynthConfig::default()
            },
            replay: ReplayJob {
                out: out.clone(),
                detector: Some(crate::stages::detect::Detector::Skin),
                ..ReplayJob::default()
            },
        };
        let mut demo = Demo::new(job).unwrap();
        assert_eq!(demo.frames(), 30);
        demo.render().unwrap();
        let run = demo.replay(None).unwrap();
        assert!(out.join("demo.mp4").is_file() && out.join("trajectory.csv").is_file());
        // Only the output is left: the scratch directory went with the demo.
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().flatten().collect();
        assert_eq!(left.len(), 1, "{left:?}");
        let a = run.accuracy;
        assert!(
            a.smooth_rmse_px.is_finite() && a.smooth_rmse_pct < 2.0,
            "{a:?}"
        );
        // Against its own smooth path, over the frames that have one: zero.
        let own: Vec<TruthRow> = (run.summary.plan.rows.iter())
            .filter_map(|r| {
                let [x_px, y_px] = r.smooth?;
                Some(TruthRow {
                    frame: r.frame,
                    t_s: r.t_s,
                    x_px,
                    y_px,
                })
            })
            .collect();
        assert!(own.len() > 20);
        let zero = accuracy(&run.summary.plan, &own, 640.0, 480.0);
        assert_eq!((zero.smooth_rmse_px, zero.smooth_rmse_pct), (0.0, 0.0));
    }
}
