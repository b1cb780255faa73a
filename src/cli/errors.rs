//! Errors of the built-in fronts (`replay`, `demo`, `mirror`) in the user's
//! terms: the file or flag they gave, not the node of the pipeline behind
//! it, and what to try when no hand was found.

use std::path::Path;

use mimic::app::replay::JobError;
use mimic::engine::runtime::RunError;
use mimic::plan::sink::BatchSinkError;
use mimic::plan::ReplayError;

use super::exit::Interrupted;

/// What to try when the detector found no hand.
pub const NO_HAND_HINT: &str = "try more even light, a plain background behind the hand, \
     another detector (--detector landmarks, skin or motion), or --from/--to around the movement";

/// A run's error with the node id replaced by `name(node)` (what the user
/// called it: a file, a camera, a port), or left out when `name` has none.
pub fn run(e: RunError, name: &dyn Fn(&str) -> Option<String>) -> anyhow::Error {
    let (node, text) = match &e {
        RunError::Stage { node, source } => {
            let text = match source.downcast_ref::<BatchSinkError>() {
                Some(BatchSinkError::Replay(ReplayError::NoHand { .. })) => {
                    format!("{source}; {NO_HAND_HINT}")
                }
                _ => source.to_string(),
            };
            (node, text)
        }
        RunError::Transport { node, source } => (node, source.to_string()),
        RunError::Other { node, reason } => (node, reason.clone()),
        RunError::Stopped(_) => return Interrupted("stopped before the end".into()).into(),
        RunError::Panic(_) | RunError::NoSuchNode(_) => return e.into(),
    };
    match name(node) {
        Some(n) if !text.contains(&n) => anyhow::anyhow!("{n}: {text}"),
        _ => anyhow::anyhow!("{text}"),
    }
}

/// A replay's error: Ctrl-C says the previous result is kept; a pipeline
/// error names the video.
pub fn replay(e: JobError, video: &Path, out: &Path) -> anyhow::Error {
    match e {
        JobError::Run(RunError::Stopped(_)) => {
            Interrupted(format!("nothing written; {} is as it was", out.display())).into()
        }
        JobError::Run(r) => {
            let v = video.display().to_string();
            run(r, &|node| match node {
                "source" | "detect" | "sink" => Some(v.clone()),
                _ => None,
            })
        }
        other => other.into(),
    }
}
