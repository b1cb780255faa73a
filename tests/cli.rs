//! Every subcommand through the binary, once, on a small input: it runs,
//! exits 0 and prints what it promises. (The subcommands' details are tested
//! in their own files; this catches a command that no longer starts.)

mod common;

use common::{mimic, stderr, stdout, words, Scratch};

fn ok(o: &std::process::Output) -> String {
    assert!(o.status.success(), "exit {:?}: {}", o.status, stderr(o));
    assert!(!stderr(o).contains("panicked"), "{}", stderr(o));
    stdout(o)
}

#[test]
fn every_subcommand_runs() {
    let s = Scratch::new("cli");
    let out = ok(&mimic(
        &s.0,
        &words("synth --seconds 2 --size 320x240 --out clip.mp4"),
    ));
    assert!(out.contains("wrote clip.mp4 (60 frames)"), "{out}");
    assert!(s.path("clip.truth.csv").is_file());

    let out = ok(&mimic(
        &s.0,
        &words("demo --seconds 2 --out demo --detector skin"),
    ));
    assert!(out.contains("accuracy") && out.contains("RMSE"), "{out}");
    // The summary names the clip where it ended up, not the scratch file it
    // was rendered into.
    let info = mimic::eval::RunInfo::read(&s.path("demo")).expect("demo summary.json");
    assert_eq!(info.video, "demo/demo.mp4");
    assert!(s.path(&info.video).is_file());

    // The demo draws its ground truth in detections.png, and the series
    // behind it has the truth's columns filled.
    let det = std::fs::read_to_string(s.path("demo/detections.csv")).unwrap();
    assert!(det.starts_with("frame,t_s,raw_x_px"), "{det:.200}");
    let first = det.lines().nth(1).unwrap();
    assert!(!first.ends_with(",,"), "truth columns empty: {first}");

    let out = ok(&mimic(
        &s.0,
        &words("replay clip.mp4 --out r --detector skin --render"),
    ));
    assert!(out.contains("frames           60"), "{out}");
    for f in ["trajectory.csv", "summary.json"] {
        assert!(s.path(&format!("r/{f}")).is_file(), "{f}");
    }
    // Every figure, as PNG, as SVG and its series as CSV: written, not empty.
    for fig in mimic::output::replay::FIGURES {
        let png = s.path(&format!("r/{fig}"));
        let bytes = std::fs::read(&png).unwrap_or_else(|e| panic!("{fig}: {e}"));
        assert_eq!(&bytes[1..4], b"PNG", "{fig}");
        let (w, h) = image::load_from_memory(&bytes)
            .unwrap_or_else(|e| panic!("{fig}: {e}"))
            .to_rgb8()
            .dimensions();
        assert!(w > 600 && h > 500, "{fig}: {w}x{h}");
        let svg = std::fs::read_to_string(png.with_extension("svg")).unwrap();
        assert!(svg.contains("<svg") && svg.len() > 1000, "{fig}.svg");
        let csv = std::fs::read_to_string(png.with_extension("csv")).unwrap();
        assert!(csv.lines().count() > 2, "{fig}.csv: {csv}");
    }
    let joints = std::fs::read_to_string(s.path("r/joints.csv")).unwrap();
    assert!(
        joints.starts_with("frame,t_s,t_arm_s,theta1_deg,theta2_deg,pulse1_us"),
        "{joints:.200}"
    );
    // The overlay: H.264 when an encoder is there (Debian's libavcodec has
    // libx264), every frame readable.
    let overlay = std::fs::read(s.path("r/overlay.mp4")).unwrap();
    assert!(
        overlay.len() > 10_000,
        "overlay.mp4: {} bytes",
        overlay.len()
    );
    assert!(
        overlay.windows(4).any(|w| w == b"avc1"),
        "overlay.mp4 is not H.264"
    );
    mimic::stages::source::file::check_written(&s.path("r/overlay.mp4"), 60).unwrap();

    // The synthetic truth in the reference format, for `eval`.
    let truth = std::fs::read_to_string(s.path("clip.truth.csv")).unwrap();
    let mut reference = String::from("frame,t_s,cx,cy,found\n");
    for l in truth.lines().skip(1) {
        let c: Vec<&str> = l.split(',').collect();
        let (x, y): (f64, f64) = (c[2].parse().unwrap(), c[3].parse().unwrap());
        reference.push_str(&format!("{},{},{},{},1\n", c[0], c[1], x + 0.5, y + 0.5));
    }
    std::fs::write(s.path("ref.csv"), reference).unwrap();
    let out = ok(&mimic(&s.0, &["eval", "r/trajectory.csv", "ref.csv"]));
    assert!(out.contains("compared         60 points"), "{out}");
    let out = ok(&mimic(
        &s.0,
        &["eval", "r/trajectory.csv", "ref.csv", "--json"],
    ));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["error"]["n"], 60);

    let out = ok(&mimic(
        &s.0,
        &words("mirror --source clip.mp4 --out m --detector skin"),
    ));
    assert!(out.contains("end to end"), "{out}");
    assert!(s.path("m/trajectory.csv").is_file());

    let out = ok(&mimic(
        &s.0,
        &words("run builtin:replay --detector skin --set source.path=\"clip.mp4\" --set sink.out=\"run\""),
    ));
    assert!(out.contains("wall time"), "{out}");

    let out = ok(&mimic(
        &s.0,
        &words("record --source clip.mp4 --seconds 1 --countdown 0 --out rec.mp4"),
    ));
    assert!(out.contains("recorded 30 frames"), "{out}");

    let out = ok(&mimic(
        &s.0,
        &words("bench --seconds 1 --warmup 0.2 --probe 0 --detector skin --mode threads"),
    ));
    assert!(out.contains("end to end"), "{out}");

    let out = ok(&mimic(&s.0, &["arm"]));
    assert!(out.contains("# workspace: area"), "{out}");

    // Lists what it finds; on a machine without ports, says so.
    let out = ok(&mimic(&s.0, &["ports"]));
    assert!(!out.trim().is_empty());

    let o = mimic(&s.0, &["models"]);
    if common::models_installed("mimic models") {
        let out = ok(&o);
        assert!(out.contains("landmarks (full)   ready"), "{out}");
    } else {
        assert_eq!(o.status.code(), Some(1));
    }

    let out = ok(&mimic(&s.0, &["--help"]));
    for cmd in [
        "replay", "demo", "synth", "mirror", "run", "bench", "record", "ports", "play", "jog",
        "eval", "models", "arm",
    ] {
        assert!(out.contains(cmd), "--help does not list {cmd}: {out}");
    }
}

/// The suite's guard against hangs: a command that does not end fails its
/// test at the timeout, with its output, and takes its processes with it.
#[test]
fn a_hung_command_fails_its_test_within_the_timeout() {
    let s = Scratch::new("hung");
    let child = common::bench_processes(&s.0, "600", &[]);
    let leader = child.pid();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        child.wait(std::time::Duration::from_secs(3))
    }));
    let msg = match r {
        Ok(o) => panic!("a 600 s run ended within 3 s: {:?}", o.status),
        Err(p) => p.downcast_ref::<String>().cloned().unwrap_or_default(),
    };
    assert!(msg.contains("timed out after 3 s"), "{msg}");
    // Nothing of the group is left once the killed processes are reaped
    // (killpg on a gone group fails with ESRCH).
    let t0 = std::time::Instant::now();
    // SAFETY: signal 0 only checks for the group's existence.
    while unsafe { libc::killpg(leader, 0) } == 0 {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(10),
            "the command's process group is still there"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}
