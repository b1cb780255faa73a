//! Real webcam clips (../shared/data/dev): robustness, not ground truth.
//! A detection in ≥ 90 % of frames, the path in the workspace, no panic.
//! Skipped, with a reason, where the clips are not present.

mod common;

use mimic::arm::Arm;
use mimic::pipeline::builtin::{replay, ReplayJob};

#[test]
fn dev_clips_are_tracked_and_stay_in_the_workspace() {
    let Some(dir) = common::dev_clips() else {
        println!("skipped: ../shared/data/dev is not present on this machine");
        return;
    };
    let arm = Arm::default_arm();
    let mut clips: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mp4"))
        .collect();
    clips.sort();
    assert!(!clips.is_empty(), "no clips in {}", dir.display());
    let scratch = common::Scratch::new("real");
    for clip in clips {
        let job = ReplayJob {
            video: clip.clone(),
            out: scratch.path("out"),
            ..ReplayJob::default()
        };
        let summary = replay(&job, None).expect("replay");
        let (info, p) = (&summary.video, &summary.plan);
        let rate = p.detected as f64 / summary.frames as f64;
        println!(
            "{}: {}x{} {} frames, detected {:.1} %, rejected {}, arm error max {:.3} %",
            clip.file_name().unwrap_or_default().to_string_lossy(),
            info.width,
            info.height,
            summary.frames,
            100.0 * rate,
            p.rejected,
            p.error_max_pct()
        );
        assert!(rate >= 0.9, "{}: detection rate {rate}", clip.display());
        for r in &p.rows {
            assert!(
                arm.kin.reachable(r.arm.unwrap()),
                "{}: frame {} out of reach",
                clip.display(),
                r.frame
            );
        }
        assert!(p.error_max_pct() <= 1.0);
    }
}
