//! Every bad input gets a clear one-line error, a non-zero exit, no panic,
//! and leaves nothing half-written.

mod common;

use common::{assert_clear_failure, mimic, stderr, stdout, write_video, Scratch};
use std::path::Path;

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
fn camera_device_given_as_a_video_file() {
    // Whether or not the machine has the camera: a device is not a file,
    // and the message says where a camera goes.
    let s = Scratch::new("device_as_file");
    for args in [
        &["replay", "/dev/video0", "--out", "out"][..],
        &["mirror", "--source", "/dev/video0", "--seconds", "1"][..],
    ] {
        let o = mimic(&s.0, args);
        assert_clear_failure(&o, "/dev/video0");
        assert_clear_failure(&o, "for a camera, use --device");
    }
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

/// A copy of the installed models in `dir` (links to the real files, a copy
/// of the manifest), for damaging one file at a time.
fn model_copy(dir: &Path) -> Option<std::path::PathBuf> {
    let install = mimic::stages::detect::landmarks::Install::locate().ok()?;
    let d = dir.join("models");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::copy(install.dir.join("manifest.toml"), d.join("manifest.toml")).unwrap();
    for f in &install.files {
        std::os::unix::fs::symlink(install.dir.join(&f.name), d.join(&f.name)).unwrap();
    }
    Some(d)
}

/// A scratch directory with a [`model_copy`] in it, or `None` (with the
/// reason printed) where the models are not installed.
fn scratch_with_models(name: &str) -> Option<(Scratch, std::path::PathBuf)> {
    let s = Scratch::new(name);
    match model_copy(&s.0) {
        Some(models) => Some((s, models)),
        None => {
            println!("skipped: the landmark models are not installed");
            None
        }
    }
}

/// Rewrites the manifest of the model copy `models` after `edit` has
/// changed its list of files.
fn edit_manifest(models: &Path, edit: impl FnOnce(&mut Vec<toml::Value>)) {
    let path = models.join("manifest.toml");
    let mut t: toml::Table = std::fs::read_to_string(&path).unwrap().parse().unwrap();
    edit(t.get_mut("file").and_then(|f| f.as_array_mut()).unwrap());
    // A new file, not a write through the copy's link to the real manifest.
    std::fs::remove_file(&path).unwrap();
    std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
}

fn replay_with_models(s: &Scratch, models: &Path) -> std::process::Output {
    replay_on(s, models, None)
}

/// [`replay_with_models`] with `--backend backend`, when given.
fn replay_on(s: &Scratch, models: &Path, backend: Option<&str>) -> std::process::Output {
    moving_hand_clip(&s.path("clip.mp4"));
    let mut args = vec![
        "replay",
        "clip.mp4",
        "--out",
        "out",
        "--detector",
        "landmarks",
    ];
    if let Some(b) = backend {
        args.extend(["--backend", b]);
    }
    common::mimic_env(&s.0, &args, &[("MIMIC_MODELS_DIR", models.as_os_str())])
}

#[test]
fn landmarks_without_models_say_how_to_install_them() {
    let s = Scratch::new("nomodels");
    std::fs::create_dir_all(s.path("empty")).unwrap();
    let o = replay_with_models(&s, &s.path("empty"));
    assert_clear_failure(&o, "not installed");
    assert!(stderr(&o).contains("setup.sh"), "{}", stderr(&o));
    assert_no_output(&s.0);
    // Without --detector the same machine falls back to skin with one warning.
    let o = common::mimic_env(
        &s.0,
        &["replay", "clip.mp4", "--out", "out"],
        &[("MIMIC_MODELS_DIR", s.path("empty").as_os_str())],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let warnings: Vec<String> = stderr(&o)
        .lines()
        .filter(|l| l.starts_with("mimic: warning:"))
        .map(str::to_string)
        .collect();
    assert_eq!(warnings.len(), 1, "{}", stderr(&o));
    assert!(warnings[0].contains("skin") && warnings[0].contains("setup.sh"));
    let o = common::mimic_env(
        &s.0,
        &["models"],
        &[("MIMIC_MODELS_DIR", s.path("empty").as_os_str())],
    );
    assert_clear_failure(&o, "not installed");
}

#[test]
fn damaged_models_are_named_with_the_fix() {
    let Some((s, models)) = scratch_with_models("badmodels") else {
        return;
    };
    let real = mimic::stages::detect::landmarks::Install::locate()
        .unwrap()
        .dir;
    let palm = "palm_detection_full.onnx";
    let bytes = std::fs::read(real.join(palm)).unwrap();
    let put = |name: &str, data: &[u8]| {
        let p = models.join(name);
        let _ = std::fs::remove_file(&p);
        std::fs::write(p, data).unwrap();
    };
    // Truncated.
    put(palm, &bytes[..bytes.len() / 2]);
    let o = replay_with_models(&s, &models);
    assert_clear_failure(&o, "truncated or replaced");
    assert!(stderr(&o).contains(palm) && stderr(&o).contains("setup.sh"));
    // Same size, one byte changed.
    let mut flipped = bytes.clone();
    flipped[1000] ^= 0xff;
    put(palm, &flipped);
    let o = replay_with_models(&s, &models);
    assert_clear_failure(&o, "fails its checksum");
    let o = common::mimic_env(
        &s.0,
        &["models"],
        &[("MIMIC_MODELS_DIR", models.as_os_str())],
    );
    assert_clear_failure(&o, "fails its checksum");
    assert!(stdout(&o).contains("DAMAGED"), "{}", stdout(&o));
    put(palm, &bytes);
    // The onnxruntime library missing.
    let lib = mimic::stages::detect::landmarks::models::ORT_LIBRARY;
    std::fs::remove_file(models.join(lib)).unwrap();
    let o = replay_with_models(&s, &models);
    assert_clear_failure(&o, "is missing");
    assert!(stderr(&o).contains(lib));
    assert_no_output(&s.0);
}

#[test]
fn openvino_damaged_or_absent_is_named_and_the_cpu_backend_still_runs() {
    let Some((s, models)) = scratch_with_models("badopenvino") else {
        return;
    };
    use mimic::stages::detect::landmarks::models::OPENVINO_LIBRARIES;
    // A damaged plugin stops a run that would load it, naming it ...
    let plugin = "libopenvino_intel_cpu_plugin.so";
    assert!(OPENVINO_LIBRARIES.contains(&plugin));
    let real = std::fs::read(models.join(plugin)).unwrap();
    std::fs::remove_file(models.join(plugin)).unwrap();
    std::fs::write(models.join(plugin), &real[..4096]).unwrap();
    let o = replay_with_models(&s, &models);
    assert_clear_failure(&o, "truncated or replaced");
    assert!(stderr(&o).contains(plugin), "{}", stderr(&o));
    assert_no_output(&s.0);
    // ... but not one that runs the networks on onnxruntime's own kernels.
    let o = replay_on(&s, &models, Some("cpu"));
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::remove_dir_all(s.path("out")).unwrap();

    // An install from before OpenVINO (its manifest lists none of it): the
    // default falls back to the cpu backend; asking for OpenVINO says how
    // to get it.
    edit_manifest(&models, |files| {
        files.retain(|f| !OPENVINO_LIBRARIES.contains(&f["name"].as_str().unwrap_or("")))
    });
    let o = replay_with_models(&s, &models);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::remove_dir_all(s.path("out")).unwrap();
    let o = replay_on(&s, &models, Some("openvino"));
    assert_clear_failure(&o, "OpenVINO is not installed");
    assert!(stderr(&o).contains("--backend cpu"), "{}", stderr(&o));
    assert_no_output(&s.0);
}

/// Replaces `name` in the model copy `models` with `content` and rewrites the
/// manifest to describe it, as a foreign or broken install would.
fn replace_described(models: &Path, name: &str, content: &[u8]) {
    std::fs::remove_file(models.join(name)).unwrap();
    std::fs::write(models.join(name), content).unwrap();
    let sha = mimic::stages::detect::landmarks::models::sha256_file(&models.join(name)).unwrap();
    edit_manifest(models, |files| {
        for f in files {
            let f = f.as_table_mut().unwrap();
            if f["name"].as_str() == Some(name) {
                f.insert("bytes".into(), toml::Value::Integer(content.len() as i64));
                f.insert("sha256".into(), toml::Value::String(sha.clone()));
            }
        }
    });
}

#[test]
fn an_openvino_provider_that_does_not_load_is_named_and_the_default_still_gives_a_result() {
    let Some((s, models)) = scratch_with_models("brokenopenvino") else {
        return;
    };
    // Intact by its manifest, but not a library: the default backend falls
    // back to onnxruntime's own kernels ...
    let provider = mimic::stages::detect::landmarks::models::OPENVINO_PROVIDER;
    replace_described(&models, provider, &b"not a shared library\n".repeat(50));
    let o = replay_with_models(&s, &models);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(s.path("out/trajectory.csv").is_file());
    std::fs::remove_dir_all(s.path("out")).unwrap();
    // ... and asked for by name, it is an error naming the library, the
    // loader's reason and the ways out.
    let o = replay_on(&s, &models, Some("openvino"));
    assert_clear_failure(&o, "does not load (invalid ELF header)");
    for part in [provider, "setup.sh", "--backend cpu"] {
        assert!(stderr(&o).contains(part), "{part}: {}", stderr(&o));
    }
    assert_no_output(&s.0);
}

#[test]
fn a_library_that_is_not_onnxruntime_is_refused_by_name() {
    let Some((s, models)) = scratch_with_models("badlib") else {
        return;
    };
    // A "library" that matches its manifest entry but is not a shared object:
    // the manifest is rewritten to describe it, as a foreign install would.
    let lib = mimic::stages::detect::landmarks::models::ORT_LIBRARY;
    replace_described(&models, lib, &b"not a shared library\n".repeat(100));
    let o = replay_with_models(&s, &models);
    assert_clear_failure(&o, "onnxruntime");
    assert!(stderr(&o).contains(lib), "{}", stderr(&o));
    assert_no_output(&s.0);
}
