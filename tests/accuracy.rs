//! Ground truth: synthetic demonstrations of every motion, replayed end to
//! end, with each detector, on the plain scene and on the scene with a face.
//!
//! The truth is the synthetic hand's palm centre (the mean of the wrist and
//! the four knuckles, as the dev references define it). Each case asserts the
//! smoothed path's RMSE against a bound set just above what was measured
//! (measured values in the table below, from `cargo test --release --test
//! accuracy -- --nocapture`), so a regression of a fraction of a percent
//! fails. Seeds 11–13 (the face scene) were never used to tune anything.

mod common;

use common::Scratch;
use mimic::app::replay::{replay, ReplayJob};
use mimic::stages::detect::Detector;
use mimic::synth::{write_demo, Motion, SynthConfig};

struct Case {
    motion: Motion,
    seed: u64,
    face: bool,
    /// RMSE bound, % of the frame diagonal, per detector.
    landmarks_pct: f64,
    skin_pct: f64,
}

// Measured (landmarks / skin RMSE, % of diagonal; landmarks in bfloat16 on
// an AVX-512 BF16 machine, and in brackets an f32 run): wave-1 0.588 (0.486)
// / 0.984, circle-2 0.174 (0.176) / 1.158, figure8-3 0.419 (0.363) / 0.803,
// wave-11-face 0.473 (0.518) / 1.184, circle-12-face 0.154 (0.153) / 1.098,
// figure8-13-face 0.389 (0.425) / 0.947. The
// skin detector misses the 1 % target on four of six: its palm point (the
// widest place of the skin blob) sits off the knuckle-centred palm.
#[rustfmt::skip]
const CASES: [Case; 6] = [
    Case { motion: Motion::Wave, seed: 1, face: false, landmarks_pct: 0.75, skin_pct: 1.30 },
    Case { motion: Motion::Circle, seed: 2, face: false, landmarks_pct: 0.30, skin_pct: 1.50 },
    Case { motion: Motion::Figure8, seed: 3, face: false, landmarks_pct: 0.55, skin_pct: 1.05 },
    Case { motion: Motion::Wave, seed: 11, face: true, landmarks_pct: 0.80, skin_pct: 1.55 },
    Case { motion: Motion::Circle, seed: 12, face: true, landmarks_pct: 0.25, skin_pct: 1.45 },
    Case { motion: Motion::Figure8, seed: 13, face: true, landmarks_pct: 0.65, skin_pct: 1.25 },
];

/// Replays one case; returns (RMSE % of diagonal, line to print).
fn run(case: &Case, detector: Detector) -> (f64, String) {
    let what = format!(
        "{}-{}{}-{detector:?}",
        case.motion.name(),
        case.seed,
        if case.face { "-face" } else { "" }
    );
    let s = Scratch::new(&format!("acc-{what}"));
    let cfg = SynthConfig {
        motion: case.motion,
        seed: case.seed,
        seconds: 5.0,
        face: case.face,
        ..SynthConfig::default()
    };
    let video = s.path("demo.mp4");
    let truth = write_demo(&cfg, &video).expect("render");
    let job = ReplayJob {
        video: video.clone(),
        out: s.path("out"),
        detector: Some(detector),
        ..ReplayJob::default()
    };
    let summary = replay(&job, None).expect("replay");
    assert_eq!(summary.frames, truth.len(), "{what}: every frame decoded");
    assert!(s.path("out/trajectory.csv").is_file());
    let (info, p) = (&summary.video, &summary.plan);
    let diag = ((info.width * info.width + info.height * info.height) as f64).sqrt();
    let mut se = 0.0;
    for (row, t) in p.rows.iter().zip(&truth) {
        assert_eq!(row.frame, t.frame);
        let sm = row.smooth.expect("every frame has a smooth point");
        se += (sm[0] - t.x_px).powi(2) + (sm[1] - t.y_px).powi(2);
    }
    let rmse_pct = 100.0 * (se / truth.len() as f64).sqrt() / diag;
    let detected = p.detected as f64 / summary.frames as f64;
    assert!(detected >= 0.95, "{what}: detection rate {detected}");
    // The commands' rounding to whole µs, through the same calibration:
    // 0.08–0.26 % measured; a bound at 0.3 % catches a change of scale.
    assert!(
        p.quantisation_max_pct() <= 0.3,
        "{what}: quantisation {}",
        p.quantisation_max_pct()
    );
    let line = format!(
        "{what:<22} detected {:.1} %, rejected {}, smooth RMSE {rmse_pct:.3} % of diagonal, quantisation max {:.3} %",
        100.0 * detected,
        p.rejected,
        p.quantisation_max_pct()
    );
    (rmse_pct, line)
}

fn check_all(detector: Detector, bound: impl Fn(&Case) -> f64) {
    let mut failures = Vec::new();
    for case in &CASES {
        let (rmse, line) = run(case, detector);
        println!("{line}");
        if rmse > bound(case) {
            failures.push(format!("{line} > bound {} %", bound(case)));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn skin_follows_every_synthetic_motion() {
    check_all(Detector::Skin, |c| c.skin_pct);
}

#[test]
fn landmarks_follow_every_synthetic_motion() {
    if !common::models_installed("the landmark accuracy test") {
        return;
    }
    check_all(Detector::Landmarks, |c| c.landmarks_pct);
}
