//! Every bad input gets a clear one-line error, a non-zero exit, no panic,
//! and leaves nothing half-written.

mod common;

use common::{mimic, stderr, write_video, Scratch};
use std::path::Path;

/// Asserts a failed run with one error line containing `needle` and no panic.
fn assert_clear_failure(o: &std::process::Output, needle: &str) {
    let err = stderr(o);
    assert!(
        !o.status.success(),
        "expected failure, got success; stderr: {err}"
    );
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one line expected: {err}");
}

fn assert_no_output(dir: &Path) {
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("out") || n.starts_with(".out"))
        .collect();
    assert!(leftovers.is_empty(), "left behind: {leftovers:?}");
}

/// A short clip with a skin-coloured disc moving across a grey wall.
fn moving_hand_clip(path: &Path) {
    write_video(path, 320, 240, 45, |k, m| {
        let c = opencv::core::Point::new(60 + 4 * k as i32, 120);
        let skin = opencv::core::Scalar::new(120.0, 150.0, 215.0, 0.0);
        opencv::imgproc::circle(m, c, 22, skin, -1, opencv::imgproc::LINE_8, 0).unwrap();
    });
}

#[test]
fn missing_video() {
    let s = Scratch::new("missing");
    let o = mimic(&s.0, &["replay", "nope.mp4", "--out", "out"]);
    assert_clear_failure(&o, "video file not found: nope.mp4");
    assert_no_output(&s.0);
}

#[test]
fn file_that_is_not_a_video() {
    let s = Scratch::new("notvideo");
    std::fs::write(s.path("notes.mp4"), "hello, I am text\n".repeat(100)).unwrap();
    let o = mimic(&s.0, &["replay", "notes.mp4", "--out", "out"]);
    assert_clear_failure(&o, "not a readable video");
    assert_no_output(&s.0);
}

#[test]
fn zero_frame_video() {
    let s = Scratch::new("zero");
    write_video(&s.path("empty.mp4"), 320, 240, 0, |_, _| {});
    let o = mimic(&s.0, &["replay", "empty.mp4", "--out", "out"]);
    let err = stderr(&o);
    assert!(
        err.contains("has no frames") || err.contains("not a readable video"),
        "{err}"
    );
    assert_clear_failure(&o, "empty.mp4");
    assert_no_output(&s.0);
}

#[test]
fn video_without_a_hand() {
    let s = Scratch::new("nohand");
    write_video(&s.path("wall.mp4"), 320, 240, 30, |_, _| {});
    let o = mimic(&s.0, &["replay", "wall.mp4", "--out", "out"]);
    assert_clear_failure(&o, "no hand detected in any of 30 frames");
    assert_no_output(&s.0);
}

#[test]
fn trim_outside_the_clip() {
    let s = Scratch::new("trim");
    moving_hand_clip(&s.path("hand.mp4"));
    let o = mimic(
        &s.0,
        &["replay", "hand.mp4", "--from", "10", "--out", "out"],
    );
    assert_clear_failure(&o, "--from 10 s is outside the clip");
    let o = mimic(
        &s.0,
        &[
            "replay", "hand.mp4", "--from", "1", "--to", "0.5", "--out", "out",
        ],
    );
    assert_clear_failure(&o, "is not before --to");
    let o = mimic(&s.0, &["replay", "hand.mp4", "--to", "-1", "--out", "out"]);
    assert_clear_failure(&o, "--to -1 s is outside the clip");
    assert_no_output(&s.0);
}

#[test]
fn bad_arm_files() {
    let s = Scratch::new("arm");
    moving_hand_clip(&s.path("hand.mp4"));
    let default = mimic::arm::Arm::default_arm().to_toml();
    let cases: [(&str, String, &str); 4] = [
        (
            "unknown.toml",
            format!("{default}\ncolour = \"red\"\n"),
            "colour",
        ),
        (
            "negative.toml",
            default.replacen("l1_m = 0.1", "l1_m = -0.1", 1),
            "l1_m",
        ),
        (
            "inverted.toml",
            default.replacen("max_deg = 125", "max_deg = -10", 1),
            "max_deg",
        ),
        (
            "tiny.toml",
            default.replacen("l1_m = 0.1", "l1_m = 0.0001", 1).replacen(
                "l2_m = 0.1",
                "l2_m = 0.0001",
                1,
            ),
            "too small",
        ),
    ];
    for (name, text, needle) in cases {
        assert_ne!(
            text, default,
            "{name}: the edit did not apply; default arm:\n{default}"
        );
        std::fs::write(s.path(name), text).unwrap();
        let o = mimic(&s.0, &["replay", "hand.mp4", "--arm", name, "--out", "out"]);
        assert_clear_failure(&o, needle);
        assert!(stderr(&o).contains(name), "{name}: {}", stderr(&o));
        let o = mimic(&s.0, &["arm", "--arm", name]);
        assert_clear_failure(&o, needle);
    }
    assert_no_output(&s.0);
}

#[test]
fn missing_or_unreadable_cascade() {
    let s = Scratch::new("cascade");
    moving_hand_clip(&s.path("hand.mp4"));
    let o = mimic(
        &s.0,
        &[
            "replay",
            "hand.mp4",
            "--cascade",
            "hand.xml",
            "--out",
            "out",
        ],
    );
    assert_clear_failure(&o, "cascade hand.xml: no such file");
    std::fs::write(
        s.path("junk.xml"),
        "<?xml version=\"1.0\"?><a>not a cascade</a>",
    )
    .unwrap();
    let o = mimic(
        &s.0,
        &[
            "replay",
            "hand.mp4",
            "--cascade",
            "junk.xml",
            "--out",
            "out",
        ],
    );
    assert_clear_failure(&o, "cascade junk.xml");
    assert_no_output(&s.0);
}

#[test]
fn output_directory_that_cannot_be_written() {
    let s = Scratch::new("unwritable");
    moving_hand_clip(&s.path("hand.mp4"));
    std::fs::write(s.path("afile"), "").unwrap();
    let o = mimic(&s.0, &["replay", "hand.mp4", "--out", "afile/run"]);
    assert_clear_failure(&o, "cannot write output directory afile/run");
    let o = mimic(&s.0, &["replay", "hand.mp4", "--out", "afile"]);
    assert_clear_failure(&o, "afile exists and is not a directory");
}

#[test]
fn failed_run_keeps_previous_results() {
    let s = Scratch::new("keep");
    moving_hand_clip(&s.path("hand.mp4"));
    let o = mimic(&s.0, &["replay", "hand.mp4", "--out", "run"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = std::fs::read_to_string(s.path("run/trajectory.csv")).unwrap();
    write_video(&s.path("wall.mp4"), 320, 240, 10, |_, _| {});
    let o = mimic(&s.0, &["replay", "wall.mp4", "--out", "run"]);
    assert!(!o.status.success());
    assert_eq!(
        std::fs::read_to_string(s.path("run/trajectory.csv")).unwrap(),
        before
    );
    let names: Vec<String> = std::fs::read_dir(&s.0)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains("partial")), "{names:?}");
}

#[test]
fn missing_camera_is_a_clear_error() {
    let s = Scratch::new("camera");
    let o = mimic(
        &s.0,
        &[
            "mirror",
            "--device",
            "/dev/video-mimic-none",
            "--seconds",
            "1",
        ],
    );
    assert_clear_failure(&o, "/dev/video-mimic-none: no such device");
    let o = mimic(
        &s.0,
        &[
            "record",
            "--device",
            "/dev/video-mimic-none",
            "--countdown",
            "0",
            "--out",
            "x.mp4",
        ],
    );
    assert_clear_failure(&o, "/dev/video-mimic-none: no such device");
    assert!(!s.path("x.mp4").exists());
}

#[test]
fn bad_pipeline_files_name_file_node_and_reason() {
    let s = Scratch::new("pipeline");
    std::fs::write(
        s.path("p.toml"),
        "name = \"p\"\n[[node]]\nid = \"source\"\nstage = \"synthetic\"\n[[node]]\nid = \"sink\"\nstage = \"commands\"\ninputs = [\"source.frames\"]\n",
    )
    .unwrap();
    let o = mimic(&s.0, &["run", "p.toml"]);
    assert_clear_failure(&o, "p.toml: node \"sink\": input \"source.frames\" carries frame but stage commands reads command");
    let o = mimic(&s.0, &["run", "nope.toml"]);
    assert_clear_failure(&o, "nope.toml");
    let o = mimic(&s.0, &["run", "builtin:bench", "--set", "nobody.x=1"]);
    assert_clear_failure(&o, "has no node \"nobody\"");
}

#[test]
fn record_from_a_file_source_writes_a_replayable_video() {
    let s = Scratch::new("record");
    moving_hand_clip(&s.path("hand.mp4"));
    let o = mimic(
        &s.0,
        &[
            "record",
            "--source",
            "hand.mp4",
            "--seconds",
            "1",
            "--countdown",
            "0",
            "--out",
            "rec/demo.mp4",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        common::stdout(&o).contains("recorded 30 frames (320x240"),
        "{}",
        common::stdout(&o)
    );
    let o = mimic(&s.0, &["replay", "rec/demo.mp4", "--out", "run"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(s.path("run/trajectory.csv").is_file());
}
