//! The files of a batch replay beside its plan: `trajectory.csv`,
//! `summary.json`, the figures and the overlay video. The plan itself
//! (`plan::plan`) writes nothing; the batch sink calls these.

use std::path::Path;

use crate::arm::Arm;
use crate::plan::Plan;
use crate::stages::source::file::{Trim, VideoInfo};
use crate::stages::workspace::{Workspace, WorkspaceError};

/// Why writing a replay's results failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("writing {file}: {reason}")]
    File { file: &'static str, reason: String },
    #[error(transparent)]
    Workspace(#[from] WorkspaceError),
    #[error(transparent)]
    Render(#[from] super::overlay::RenderError),
    #[error(transparent)]
    Figure(#[from] super::figures::FigureError),
}

/// What the figures draw beyond the plan itself.
#[derive(Clone, Debug, Default)]
pub struct FigureInputs {
    /// The video's first frame, behind the detections.
    pub first_frame: Option<super::figures::replay::Frame>,
    /// A synthetic demonstration's ground truth (the demo's).
    pub truth: Vec<crate::synth::TruthRow>,
}

/// The figures a replay writes, each with its `.svg` and `.csv` beside it.
pub const FIGURES: [&str; 4] = [
    "detections.png",
    "workspace.png",
    "arm_path.png",
    "joints.png",
];

/// Writes `trajectory.csv`, `summary.json` and the figures ([`FIGURES`])
/// into a staged directory.
pub fn write_outputs(
    staged: &super::staged::Staged,
    plan: &Plan,
    video: &VideoInfo,
    arm: &Arm,
    detector: &str,
    extra: &FigureInputs,
) -> Result<(), WriteError> {
    let err = |file| {
        move |e: &dyn std::fmt::Display| WriteError::File {
            file,
            reason: e.to_string(),
        }
    };
    let csv = super::trajectory::to_csv(&plan.rows);
    std::fs::write(staged.path("trajectory.csv"), csv).map_err(|e| err("trajectory.csv")(&e))?;
    let info = crate::eval::RunInfo {
        video: video.path.display().to_string(),
        width: video.width.max(0) as u32,
        height: video.height.max(0) as u32,
        fps: video.fps,
        frames: plan.rows.len() as u64,
        detector: detector.to_string(),
        joints: Some(plan.timing.info()),
    };
    std::fs::write(staged.path(crate::eval::RunInfo::FILE), info.to_json())
        .map_err(|e| err("summary.json")(&e))?;
    let ws = Workspace::new(&arm.kin)?;
    let [det, wsf, path, joints] = FIGURES;
    let name = video
        .path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "live source".into());
    use super::figures::{write, ArmPath, Detections, Joints, WorkspaceFig};
    let detections = Detections {
        plan,
        width: video.width.max(1) as u32,
        height: video.height.max(1) as u32,
        background: extra.first_frame.as_ref(),
        truth: &extra.truth,
        title: name,
    };
    let workspace = WorkspaceFig {
        plan,
        workspace: &ws,
    };
    // The four figures are independent: drawn and encoded side by side, they
    // take the time of the slowest one instead of the sum.
    std::thread::scope(|s| {
        let jobs = [
            s.spawn(|| write(&detections, &staged.path(det))),
            s.spawn(|| write(&workspace, &staged.path(wsf))),
            s.spawn(|| write(&ArmPath { plan }, &staged.path(path))),
            s.spawn(|| write(&Joints { plan, arm }, &staged.path(joints))),
        ];
        // A drawing that panicked is a bug: its panic goes on as it would
        // have on this thread.
        jobs.into_iter()
            .try_for_each(|j| j.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
    })?;
    Ok(())
}

/// Writes `overlay.mp4` into a staged directory (decodes the video again).
pub fn render(
    staged: &super::staged::Staged,
    plan: &Plan,
    video: &Path,
    trim: Trim,
    arm: &Arm,
    progress: &mut dyn FnMut(u64),
) -> Result<(), WriteError> {
    let ws = Workspace::new(&arm.kin)?;
    super::overlay::render_overlay(
        video,
        trim,
        &plan.rows,
        arm,
        &ws,
        &staged.path("overlay.mp4"),
        progress,
    )?;
    Ok(())
}
