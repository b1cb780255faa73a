//! The webcam path end to end, against the fake V4L2 camera of
//! `tools/fakecam` (an `LD_PRELOAD` library that plays a clip or a synthetic
//! hand as `/dev/video0`; these machines have no camera and cannot load
//! v4l2loopback). The library is built here with `make` (a build failure
//! fails every test with the compiler's output; a missing compiler skips
//! them with the reason, except under `CI=true`).
//!
//! Two kinds of test: `mimic` itself run under the fake camera (mirror,
//! record and bench, with faults injected through `MIMIC_FAKECAM_FAULTS`),
//! and `Camera` driven directly, in a child process of this test binary
//! started with the library preloaded (see [`in_child`]).
//!
//! Every process runs under a timeout that fails the test with its output.
//! The dev clips (../shared/data/dev) are used where a real hand matters;
//! without them those tests say so and skip.

mod common;

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Duration;

use common::{assert_clear_failure, stderr, stdout, words, Scratch};
use mimic::stages::source::camera::{Camera, CameraError, CameraRequest, FrameInfo};
use opencv::core::Mat;
use opencv::prelude::*;

/// The clip the end-to-end tests play: 720x720 at exactly 30 fps, 378 frames.
const CLIP: &str = "temuge_cam0_test.mp4";

/// Every test here runs mimic paced at 30 fps on a 2-core machine: one at a
/// time, so none counts the frames another one's load made it drop.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn exclusive() -> MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

// ------------------------------------------------------------ the fake camera

/// Builds `libmimic_fakecam.so` beside the `mimic` binary (once per test
/// binary; make skips an up-to-date build). `None`: no compiler, skipped.
fn fakecam() -> Option<PathBuf> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let built = BUILT.get_or_init(|| {
        let cxx = std::env::var("CXX").unwrap_or_else(|_| "g++".into());
        // On the PATH (looked up, not run: every process here has a timeout).
        let have = |prog: &str| {
            std::env::var_os("PATH")
                .is_some_and(|path| std::env::split_paths(&path).any(|d| d.join(prog).is_file()))
        };
        for tool in [cxx.as_str(), "make", "pkg-config"] {
            if !have(tool) {
                return Err(format!("{tool} is not installed (./setup.sh installs it)"));
            }
        }
        let out_dir = Path::new(env!("CARGO_BIN_EXE_mimic"))
            .parent()
            .expect("binary directory")
            .to_path_buf();
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/fakecam");
        let o = run(
            Command::new("make")
                .arg("-C")
                .arg(&src)
                .arg(format!("OUT={}", out_dir.display())),
            Duration::from_secs(300),
        );
        assert!(
            o.status.success(),
            "building tools/fakecam failed:\n{}\n{}",
            stdout(&o),
            stderr(&o)
        );
        let lib = out_dir.join("libmimic_fakecam.so");
        assert!(lib.is_file(), "make did not produce {}", lib.display());
        Ok(lib)
    });
    match built {
        Ok(p) => Some(p.clone()),
        Err(why) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!("CI=true but the fake camera cannot be built: {why}");
            }
            println!("skipped (no fake camera): {why}");
            None
        }
    }
}

/// The dev clip, or `None` (with the reason printed).
fn clip() -> Option<PathBuf> {
    let Some(dir) = common::dev_clips() else {
        println!("skipped: ../shared/data/dev is not present on this machine");
        return None;
    };
    let p = dir.join(CLIP);
    if !p.is_file() {
        println!("skipped: {} is not present", p.display());
        return None;
    }
    Some(p)
}

/// Runs `cmd` to completion, or kills it after `limit` and fails the test
/// with what it printed.
fn run(cmd: &mut Command, limit: Duration) -> Output {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    let pid = child.id() as libc::pid_t;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(limit) {
        Ok(o) => o.expect("waiting for the child"),
        Err(_) => {
            // SAFETY: `pid` is this test's own child, not yet reaped (the
            // waiting thread reaps it only after it exits), so the number
            // cannot have been reused by another process.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            let o = rx
                .recv()
                .expect("waiting for the killed child")
                .expect("output of the killed child");
            panic!(
                "timed out after {limit:?}: {cmd:?}\n--- stdout\n{}\n--- stderr\n{}",
                stdout(&o),
                stderr(&o)
            );
        }
    }
}

/// The fake camera's settings for one run.
#[derive(Default)]
struct Fake {
    clip: Option<PathBuf>,
    faults: String,
    log: Option<PathBuf>,
}

impl Fake {
    /// The synthetic hand with the faults `faults` injected.
    fn faults(faults: &str) -> Fake {
        Fake {
            faults: faults.into(),
            ..Fake::default()
        }
    }

    /// Playing `clip` instead of the synthetic hand.
    fn playing(self, clip: &Path) -> Fake {
        Fake {
            clip: Some(clip.to_owned()),
            ..self
        }
    }

    /// Logging to `log`.
    fn logged(self, log: &Path) -> Fake {
        Fake {
            log: Some(log.to_owned()),
            ..self
        }
    }

    fn env(&self, lib: &Path) -> Vec<(&'static str, OsString)> {
        let mut v = vec![
            ("LD_PRELOAD", lib.as_os_str().to_owned()),
            ("MIMIC_FAKECAM_FAULTS", self.faults.clone().into()),
        ];
        if let Some(c) = &self.clip {
            v.push(("MIMIC_FAKECAM", c.as_os_str().to_owned()));
        }
        if let Some(l) = &self.log {
            v.push(("MIMIC_FAKECAM_LOG", l.as_os_str().to_owned()));
        }
        v
    }
}

/// Runs `mimic args` in `cwd` under the fake camera (`None`: without it).
fn mimic_with(
    lib: Option<&Path>,
    cwd: &Path,
    fake: &Fake,
    args: &[&str],
    limit: Duration,
) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mimic"));
    c.args(args).current_dir(cwd).env("MIMIC_LOG", "error");
    c.env_remove("MIMIC_FAKECAM").env_remove("LD_PRELOAD");
    if let Some(lib) = lib {
        for (k, v) in fake.env(lib) {
            c.env(k, v);
        }
    }
    run(&mut c, limit)
}

/// The time a short run (a second or two of camera) may take.
const SHORT: Duration = Duration::from_secs(30);

/// What a test of `mimic` under the fake camera holds while it runs: the
/// library, its turn (see [`exclusive`]) and a scratch directory.
struct Rig {
    lib: PathBuf,
    s: Scratch,
    _one: MutexGuard<'static, ()>,
}

impl Rig {
    /// `None` (with the reason printed) when the fake camera cannot be built.
    fn new(name: &str) -> Option<Rig> {
        let lib = fakecam()?;
        let _one = exclusive();
        Some(Rig {
            lib,
            s: Scratch::new(name),
            _one,
        })
    }

    /// Runs the command line `line` (see [`words`]) as [`mimic`](Self::mimic)
    /// does, for a [`SHORT`] run.
    fn run(&self, fake: &Fake, line: &str) -> Output {
        self.mimic(fake, &words(line), SHORT)
    }

    /// Runs `mimic args` in the scratch directory under the fake camera.
    fn mimic(&self, fake: &Fake, args: &[&str], limit: Duration) -> Output {
        mimic_with(Some(&self.lib), &self.s.0, fake, args, limit)
    }
}

/// Asserts success and returns stdout.
fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "failed ({:?})\n--- stdout\n{}\n--- stderr\n{}",
        o.status,
        stdout(o),
        stderr(o)
    );
    stdout(o)
}

/// The camera asked for on the command line: `--set` items of the source's
/// format and size.
fn camera_sets(format: &str, w: u32, h: u32) -> String {
    format!("--set source.format={format} --set source.width={w} --set source.height={h}")
}

/// The whole video at `path` (`what` names it if it does not open).
fn open_video(path: &Path, what: &str) -> mimic::stages::source::file::VideoSource {
    mimic::stages::source::file::VideoSource::open(
        path,
        mimic::stages::source::file::Trim::default(),
    )
    .expect(what)
}

/// One delivered frame in the fake camera's log.
#[derive(Clone, Copy, Debug)]
struct Logged {
    ts_ns: u64,
    clip_frame: i64,
}

fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(key)?.strip_prefix('='))
}

/// The frames the fake camera delivered, by sequence number.
fn delivered(log: &Path) -> BTreeMap<u64, Logged> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    text.lines()
        .filter(|l| l.starts_with("frame "))
        .map(|l| {
            let num = |k| {
                field(l, k)
                    .and_then(|v| v.parse::<i64>().ok())
                    .unwrap_or_else(|| panic!("{k} in {l:?}"))
            };
            (
                num("seq") as u64,
                Logged {
                    ts_ns: num("ts_ns") as u64,
                    clip_frame: num("clip_frame"),
                },
            )
        })
        .collect()
}

/// Where a clip's pixel lands in the camera's frame: the fake camera fits
/// the clip into the frame with grey bars (`fit ... scale= x0= y0=` in its log).
fn fit(log: &Path) -> (f64, f64, f64) {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let l = text
        .lines()
        .find(|l| l.starts_with("fit "))
        .expect("fit line in the fake camera's log");
    let num = |k| field(l, k).and_then(|v| v.parse::<f64>().ok()).expect(k);
    (num("scale"), num("x0"), num("y0"))
}

// ------------------------------------------------------- trajectory.csv rows

#[derive(Clone, Debug)]
struct Row {
    frame: u64,
    smooth: Option<[f64; 2]>,
    capture_ns: u64,
    latency_us: f64,
    emit_frame: u64,
}

fn rows(dir: &Path) -> Vec<Row> {
    let path = dir.join("trajectory.csv");
    let mut r = csv::Reader::from_path(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let h = r.headers().expect("header").clone();
    let col = |name: &str| h.iter().position(|c| c == name).expect(name);
    let (f, sx, sy, cap, lat, emit) = (
        col("frame"),
        col("smooth_x_px"),
        col("smooth_y_px"),
        col("capture_ns"),
        col("latency_us"),
        col("emit_frame"),
    );
    r.records()
        .map(|rec| {
            let rec = rec.expect("row");
            let num = |i: usize| rec[i].parse::<f64>().ok();
            Row {
                frame: rec[f].parse().expect("frame"),
                smooth: num(sx).zip(num(sy)).map(|(x, y)| [x, y]),
                capture_ns: rec[cap].parse().expect("capture_ns"),
                latency_us: num(lat).expect("latency_us"),
                emit_frame: rec[emit].parse().expect("emit_frame"),
            }
        })
        .collect()
}

/// Column `col` (0: node, 2: in, 3: out, 4: dropped) of node `node` in a
/// run's table.
fn table(out: &str, node: &str, col: usize) -> u64 {
    out.lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .find(|w| w.first() == Some(&node) && w.len() > col)
        .and_then(|w| w[col].parse().ok())
        .unwrap_or_else(|| panic!("no {node} row in:\n{out}"))
}

/// The "end to end  N commands" count of a mirror run's output.
fn commands(out: &str) -> u64 {
    out.lines()
        .find_map(|l| {
            l.strip_prefix("end to end")?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no end-to-end line in:\n{out}"))
}

/// Every command's capture time is the driver's timestamp of the frame
/// that produced it (µs, as the driver's timeval carries it).
fn assert_driver_timestamps(rows: &[Row], log: &BTreeMap<u64, Logged>) {
    assert!(!rows.is_empty());
    for r in rows {
        let l = log
            .get(&r.emit_frame)
            .unwrap_or_else(|| panic!("frame {} was never delivered", r.emit_frame));
        assert_eq!(
            r.capture_ns, l.ts_ns,
            "frame {}: capture_ns is not the driver's timestamp",
            r.emit_frame
        );
        assert!(r.latency_us > 0.0, "{r:?}");
    }
}

// ------------------------------------------------------------ mirror, record

/// `mirror --device` from the dev clip for 5 s in `format` at `w`x`h`, 30 fps.
fn mirror_plays_the_clip(format: &str, w: u32, h: u32) {
    let (Some(rig), Some(clip)) = (Rig::new(&format!("cam-mirror-{format}-{w}")), clip()) else {
        return;
    };
    let s = &rig.s;
    let log = s.path("fakecam.log");
    let fake = Fake::default().playing(&clip).logged(&log);
    let line = format!(
        "mirror --device /dev/video0 --seconds 5 --out d {} --set source.fps=30",
        camera_sets(format, w, h)
    );
    let o = rig.mimic(&fake, &words(&line), Duration::from_secs(60));
    let out = ok(&o);
    let fourcc = if format == "yuyv" { "YUYV" } else { "MJPG" };
    let granted = format!("camera /dev/video0: {fourcc} {w}x{h} at 30 fps");
    assert!(out.contains(&granted), "{granted:?} not in:\n{out}");
    let log_path = log.clone();
    let log = delivered(&log);
    let n = commands(&out);
    let (source_in, detect_dropped) = (table(&out, "source", 2), table(&out, "detect", 4));
    // The clip's frames in those 5 s: 150 at 30 fps.
    let frames = 150;
    println!(
        "{fourcc} {w}x{h}: {n} commands of {frames} clip frames ({:.1} %); {} frames delivered, \
         {source_in} read, {detect_dropped} skipped by the busy detector",
        100.0 * n as f64 / frames as f64,
        log.len()
    );
    // The camera path loses nothing: every frame the driver delivered is
    // read, in order, without gaps. (One more may be in flight at the stop.)
    assert!(source_in + 1 >= log.len() as u64, "{out}");
    // A gap is allowed only where the fake driver itself could not make the
    // frame in time (`lost … reason=late`: the machine starved it, as under
    // the suite at --test-threads 8); a frame lost for want of a buffer
    // would be mimic's capture falling behind.
    let text = std::fs::read_to_string(&log_path).unwrap_or_default();
    let late: std::collections::BTreeSet<u64> = text
        .lines()
        .filter(|l| l.starts_with("lost ") && field(l, "reason") == Some("late"))
        .filter_map(|l| field(l, "seq")?.parse().ok())
        .collect();
    let last = log.keys().next_back().copied().unwrap_or(0);
    let unexplained: Vec<u64> = (0..=last)
        .filter(|k| !log.contains_key(k) && !late.contains(k))
        .collect();
    assert!(
        unexplained.is_empty(),
        "sequence gaps at {unexplained:?}: {:?}",
        text.lines()
            .filter(|l| l.starts_with("lost "))
            .collect::<Vec<_>>()
    );
    // Every frame of the clip is a command, or skipped on the latest-only
    // queue because the detector was still busy with the one before (how
    // many depends on the machine's load, not on the camera: measured here
    // with the landmark detector, 147-148 commands of 150 on a quiet machine
    // and down to 140 on a loaded one).
    // Counted against the frames the driver delivered: on a starved machine
    // (the suite under --test-threads 8 on two cores) the fake driver itself
    // loses frames it could not make in time, as a real one would, and
    // those never reach mimic.
    let delivered_n = log.len() as u64;
    let due = delivered_n.min(frames);
    assert!(
        (n + detect_dropped) as f64 >= 0.95 * due as f64,
        "{n} commands and {detect_dropped} dropped for {due} frames due ({delivered_n} delivered):\n{out}"
    );
    assert!(
        delivered_n as f64 >= 0.5 * frames as f64,
        "the fake driver delivered {delivered_n} of {frames} frames:\n{out}"
    );
    let rows = rows(&s.path("d"));
    assert_driver_timestamps(&rows, &log);
    let info = mimic::eval::RunInfo::read(&s.path("d")).expect("summary.json");
    assert_eq!((info.width, info.height), (w, h));
    // The rate measured from the driver's timestamps.
    assert!((info.fps - 30.0).abs() < 0.01, "{info:?}");
}

#[test]
fn mirror_device_yuyv_640x480() {
    mirror_plays_the_clip("yuyv", 640, 480);
}

#[test]
fn mirror_device_yuyv_1280x720() {
    mirror_plays_the_clip("yuyv", 1280, 720);
}

#[test]
fn mirror_device_mjpeg_640x480() {
    mirror_plays_the_clip("mjpeg", 640, 480);
}

#[test]
fn mirror_device_mjpeg_1280x720() {
    mirror_plays_the_clip("mjpeg", 1280, 720);
}

/// Per-frame distance between two paths from frame `from` on, as % of
/// `diag`: (median, p90, frames compared).
fn agreement(
    a: &BTreeMap<u64, [f64; 2]>,
    b: &BTreeMap<u64, [f64; 2]>,
    diag: f64,
    from: u64,
) -> (f64, f64, usize) {
    let mut d: Vec<f64> = a
        .range(from..)
        .filter_map(|(f, p)| {
            b.get(f)
                .map(|q| 100.0 * (p[0] - q[0]).hypot(p[1] - q[1]) / diag)
        })
        .collect();
    // Both runs drop frames their detector had no time for; most remain.
    assert!(d.len() >= 60, "only {} frames in both paths", d.len());
    d.sort_by(f64::total_cmp);
    (d[d.len() / 2], d[d.len() * 9 / 10], d.len())
}

/// The first frame compared for agreement: the clip's hand is in the
/// picture, and tracked, from about 0.6 s on.
const SETTLED: u64 = 20;

#[test]
fn the_camera_path_matches_mirror_source_of_the_same_clip() {
    let (Some(rig), Some(clip)) = (Rig::new("cam-agree"), clip()) else {
        return;
    };
    let s = &rig.s;
    let clip_s = clip.display().to_string();
    let o = mimic_with(
        None,
        &s.0,
        &Fake::default(),
        &[
            "mirror",
            "--source",
            &clip_s,
            "--set",
            "source.to_s=5",
            "--out",
            "file",
        ],
        Duration::from_secs(60),
    );
    ok(&o);
    let by_frame =
        |rows: Vec<Row>, map: &dyn Fn([f64; 2]) -> [f64; 2]| -> BTreeMap<u64, [f64; 2]> {
            rows.into_iter()
                .filter_map(|r| Some((r.frame, map(r.smooth?))))
                .collect()
        };
    let file = by_frame(rows(&s.path("file")), &|p| p);
    let v = open_video(&clip, "clip");
    let diag = (v.info().width as f64).hypot(v.info().height as f64);
    for (format, w, h) in [("yuyv", 640, 480), ("mjpeg", 1280, 720)] {
        let log = s.path(&format!("{format}.log"));
        let fake = Fake::default().playing(&clip).logged(&log);
        let dir = format!("cam-{format}");
        let line = format!(
            "mirror --seconds 5 --out {dir} {}",
            camera_sets(format, w, h)
        );
        let o = rig.mimic(&fake, &words(&line), Duration::from_secs(60));
        ok(&o);
        // The camera's sequence number is the clip's frame number (same rate).
        for (seq, l) in delivered(&log) {
            assert_eq!(l.clip_frame, seq as i64);
        }
        let (k, x0, y0) = fit(&log);
        let cam = by_frame(rows(&s.path(&dir)), &|p| [(p[0] - x0) / k, (p[1] - y0) / k]);
        let (median_all, p90_all, n_all) = agreement(&cam, &file, diag, 0);
        let (median, p90, n) = agreement(&cam, &file, diag, SETTLED);
        println!(
            "{format} {w}x{h} vs --source, % of the clip's diagonal: all {n_all} frames median \
             {median_all:.3} p90 {p90_all:.3}; from frame {SETTLED}, {n} frames median {median:.3} \
             p90 {p90:.3}"
        );
        // Measured here (2026-12-16, 8 pairs of runs): from frame 20,
        // median 0.074-0.080 % (YUYV 640x480) and 0.020-0.028 % (MJPEG
        // 1280x720); p90 0.094-0.108 % and 0.043-0.045 % on a quiet machine,
        // up to 0.155 % while other builds loaded it (the two runs then drop
        // different frames, and the online smoother sees different points).
        // Over all frames the median is the same and p90 0.05-0.54 %: frames
        // 4-16, where the hand enters the picture and the detector acquires
        // it, differ by up to 30 % from run to run, file or camera. Bounds:
        // about twice the largest measured.
        assert!(
            median <= 0.15 && p90 <= 0.3 && median_all <= 0.15,
            "{format}: from frame {SETTLED} median {median:.3} %, p90 {p90:.3} %; all: median {median_all:.3} %"
        );
    }
}

#[test]
fn negotiation_is_reported_as_the_device_granted_it() {
    let Some(rig) = Rig::new("cam-negotiated") else {
        return;
    };
    let s = &rig.s;
    // No such size or rate: the driver grants the nearest, 800x600 at 30 fps.
    let o = rig.mimic(
        &Fake::default(),
        &words("mirror --seconds 1 --detector skin --out d --set source.format=mjpeg --set source.width=1000 --set source.height=560 --set source.fps=25"),
        SHORT,
    );
    let out = ok(&o);
    assert!(
        out.contains("camera /dev/video0: MJPG 800x600 at 30 fps (asked mjpeg 1000x560 at 25 fps)"),
        "{out}"
    );
    let info = mimic::eval::RunInfo::read(&s.path("d")).expect("summary.json");
    assert_eq!((info.width, info.height), (800, 600));
    // A driver that gives another size than it says it would (S_FMT): the
    // frames come in what it gave, and so does everything after.
    let fake = Fake::faults("size=320x240");
    let o = rig.run(&fake, "record --seconds 1 --countdown 0 --out r.mp4");
    let out = ok(&o);
    assert!(
        out.contains("camera /dev/video0: YUYV 320x240 at 30 fps"),
        "{out}"
    );
    assert!(
        out.contains("recorded 30 frames (320x240, 30.00 fps)"),
        "{out}"
    );
}

#[test]
fn latency_is_measured_from_the_drivers_timestamps() {
    let Some(rig) = Rig::new("cam-latency") else {
        return;
    };
    let s = &rig.s;
    let log = s.path("fakecam.log");
    // Frame 40 is ready 300 ms after the driver stamped it: its command
    // cannot go out sooner after its capture than that.
    let fake = Fake::faults("slow=40:300").logged(&log);
    let o = rig.run(&fake, "mirror --seconds 2 --detector skin --out d");
    ok(&o);
    let rows = rows(&s.path("d"));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let log = delivered(&log);
    assert_driver_timestamps(&rows, &log);
    let slow = rows.iter().find(|r| r.emit_frame == 40).unwrap_or_else(|| {
        panic!(
            "no command for frame 40: {:?}\n{}\n{text}",
            rows.iter().map(|r| r.emit_frame).collect::<Vec<_>>(),
            stdout(&o)
        )
    });
    assert!(slow.latency_us >= 300_000.0, "{slow:?}");
    // The frames due while it was late were lost by the driver: a gap in
    // the sequence numbers, not a jump in time.
    assert!(rows.iter().all(|r| r.emit_frame <= 40 || r.emit_frame > 48));
    for w in rows.windows(2) {
        assert!(w[1].capture_ns > w[0].capture_ns && w[1].frame > w[0].frame);
    }
}

#[test]
fn record_device_yuyv_and_mjpeg() {
    let (Some(rig), Some(clip)) = (Rig::new("cam-record"), clip()) else {
        return;
    };
    let s = &rig.s;
    for (format, w, h, fourcc) in [("yuyv", 640, 480, "YUYV"), ("mjpeg", 1280, 720, "MJPG")] {
        // A lost frame is filled with the one before: the video keeps time.
        let fake = Fake::faults("drop=10").playing(&clip);
        let out = format!("{format}.mp4");
        let o = rig.mimic(
            &fake,
            &[
                "record",
                "--device",
                "/dev/video0",
                "--seconds",
                "2",
                "--countdown",
                "0",
                "--format",
                format,
                "--size",
                &format!("{w}x{h}"),
                "--out",
                &out,
            ],
            SHORT,
        );
        let text = ok(&o);
        assert!(
            text.contains(&format!("camera /dev/video0: {fourcc} {w}x{h} at 30 fps")),
            "{text}"
        );
        assert!(
            text.contains(&format!(
                "recorded 60 frames ({w}x{h}, 30.00 fps, 1 of them repeated for frames the camera lost)"
            )),
            "{text}"
        );
        let mut v = open_video(&s.path(&out), "recorded video");
        assert_eq!((v.info().width, v.info().height), (w, h));
        let mut m = Mat::default();
        let mut n = 0;
        while v.read(&mut m).expect("frame").is_some() {
            n += 1;
        }
        assert_eq!(n, 60, "{format}");
    }
}

// ------------------------------------------------------ faults, end to end

#[test]
fn an_unplugged_camera_ends_mirror_with_one_line_and_keeps_the_commands() {
    let Some(rig) = Rig::new("cam-unplug") else {
        return;
    };
    let s = &rig.s;
    let log = s.path("fakecam.log");
    let fake = Fake::faults("unplug=45").logged(&log);
    let o = rig.run(&fake, "mirror --seconds 5 --detector skin --out d");
    assert_clear_failure(
        &o,
        "camera /dev/video0: disconnected after 45 frames (what came before is in d)",
    );
    let rows = rows(&s.path("d"));
    assert_driver_timestamps(&rows, &delivered(&log));
    // One command per frame but the first (the smoother needs two points),
    // less the frames a latest-only queue dropped when the machine stalled
    // (the run's table counts them per node).
    let stdout = String::from_utf8_lossy(&o.stdout);
    let dropped = dropped_frames(&stdout);
    assert_eq!(rows.len() as u64 + dropped, 44, "{stdout}");
    let last = rows.last().map(|r| r.emit_frame);
    if dropped == 0 {
        assert_eq!(last, Some(44));
    } else {
        assert!(last.is_some_and(|f| f <= 44), "{last:?}");
    }
}

/// The sum of the `dropped` column of a run's node table.
fn dropped_frames(stdout: &str) -> u64 {
    let mut lines = stdout.lines().skip_while(|l| !l.starts_with("node "));
    let header: Vec<&str> = lines
        .next()
        .expect("node table")
        .split_whitespace()
        .collect();
    let col = header
        .iter()
        .position(|c| *c == "dropped")
        .expect("dropped column");
    lines
        .take_while(|l| !l.starts_with("end to end"))
        .map(|l| {
            let cells: Vec<&str> = l.split_whitespace().collect();
            cells[col]
                .parse::<u64>()
                .unwrap_or_else(|_| panic!("dropped in {l:?}"))
        })
        .sum()
}

#[test]
fn an_unplugged_camera_ends_record_and_keeps_the_video() {
    let Some(rig) = Rig::new("cam-unplug-record") else {
        return;
    };
    let s = &rig.s;
    let fake = Fake::faults("unplug=45");
    let o = rig.run(&fake, "record --seconds 5 --countdown 0 --out r.mp4");
    assert_clear_failure(
        &o,
        "camera /dev/video0: disconnected after 45 frames; the 45 frames before are in r.mp4",
    );
    let v = open_video(&s.path("r.mp4"), "the recorded video");
    assert_eq!(v.info().frame_count, 45);
}

#[test]
fn a_busy_camera_is_a_clear_error() {
    let Some(rig) = Rig::new("cam-busy") else {
        return;
    };
    let s = &rig.s;
    // Busy when opened, and busy when the format is set (how a UVC camera
    // streaming to another program answers).
    for faults in ["busy", "busy=fmt", "busy=reqbufs", "busy=streamon"] {
        let fake = Fake::faults(faults);
        for args in [
            &["mirror", "--seconds", "2", "--detector", "skin"][..],
            &words("record --seconds 2 --countdown 0 --out r.mp4")[..],
        ] {
            let o = rig.mimic(&fake, args, SHORT);
            assert_clear_failure(
                &o,
                "camera /dev/video0: device is busy (another program is using it)",
            );
        }
    }
    assert!(!s.path("r.mp4").exists());
}

#[test]
fn a_camera_without_yuyv_or_mjpeg_is_refused_with_what_it_offers() {
    let Some(rig) = Rig::new("cam-formats") else {
        return;
    };
    let grey = Fake::faults("formats=GREY");
    let o = rig.mimic(
        &grey,
        &["mirror", "--seconds", "2", "--detector", "skin"],
        SHORT,
    );
    assert_clear_failure(
        &o,
        "camera /dev/video0: offers neither YUYV nor MJPEG (it offers GREY)",
    );
    let o = rig.run(
        &grey,
        "mirror --seconds 2 --detector skin --set source.format=yuyv",
    );
    assert_clear_failure(
        &o,
        "camera /dev/video0: does not offer YUYV (it offers GREY)",
    );
    let mjpeg_only = Fake::faults("formats=MJPG");
    let o = rig.run(
        &mjpeg_only,
        "record --seconds 1 --countdown 0 --format yuyv --out r.mp4",
    );
    assert_clear_failure(
        &o,
        "camera /dev/video0: does not offer YUYV (it offers MJPG)",
    );
    // Auto takes what there is.
    let o = rig.run(&mjpeg_only, "record --seconds 1 --countdown 0 --out r.mp4");
    assert!(ok(&o).contains("camera /dev/video0: MJPG 640x480 at 30 fps"));
}

#[test]
fn a_camera_that_stops_answering_is_a_clear_error() {
    let Some(rig) = Rig::new("cam-mute") else {
        return;
    };
    let s = &rig.s;
    let fake = Fake::faults("slow=10:4000");
    let o = rig.run(&fake, "mirror --seconds 10 --detector skin --out d");
    assert_clear_failure(
        &o,
        "camera /dev/video0: no frame for 2 s (the device does not answer)",
    );
    assert_eq!(rows(&s.path("d")).len(), 9);
}

#[test]
fn bench_runs_against_the_camera() {
    let Some(rig) = Rig::new("cam-bench") else {
        return;
    };
    let s = &rig.s;
    let o = rig.mimic(
        &Fake::default(),
        &words("bench --source /dev/video0 --seconds 2 --warmup 0.5 --probe 0 --detector skin --json b.json"),
        Duration::from_secs(120),
    );
    let out = ok(&o);
    assert!(out.contains("/dev/video0 640x480"), "{out}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s.path("b.json")).expect("b.json"))
            .expect("json");
    let runs = json["runs"].as_array().expect("runs");
    assert!(!runs.is_empty(), "{json}");
    for r in runs {
        // 2.5 s at 30 fps from the camera, most of them measured.
        let frames_out = r["frames_out"].as_u64().unwrap_or(0);
        assert!(frames_out >= 50, "{r}");
        assert!(r["e2e_us"]["p50"].as_u64().unwrap_or(0) > 0, "{r}");
    }
    // A camera unplugged mid-run fails the benchmark instead of measuring less.
    let fake = Fake::faults("unplug=40");
    let o = rig.mimic(
        &fake,
        &words("bench --source /dev/video0 --seconds 2 --warmup 0.5 --probe 0 --detector skin"),
        Duration::from_secs(120),
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("mimic: error: 30 fps processes: node \"source\": camera /dev/video0: disconnected after 40 frames"),
        "{err}"
    );
}

#[test]
fn a_bad_fault_list_names_the_item() {
    let Some(rig) = Rig::new("cam-badfault") else {
        return;
    };
    let fake = Fake::faults("unplug=soon");
    let o = rig.mimic(
        &fake,
        &["mirror", "--seconds", "1", "--detector", "skin"],
        SHORT,
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("mimic-fakecam: MIMIC_FAKECAM_FAULTS: bad item \"unplug=soon\""),
        "{err}"
    );
    assert!(
        err.contains("mimic: error: camera /dev/video0: open: Invalid argument"),
        "{err}"
    );
}

// ------------------------------------------------- `Camera`, in a child process

/// Runs the test `name` of this binary again, in a child process with the
/// fake camera preloaded and `MIMIC_FAKECAM_CHILD` set, where `body` runs;
/// here, in the parent, waits for it and fails with its output if it failed.
/// Every child keeps a fake-camera log: a child that failed while the fake
/// driver lost frames late (a machine too busy to make them in time, as
/// under the whole suite) runs again, three times at the most, since these
/// tests compare exact sequence numbers.
fn in_child(name: &str, fake: Fake, body: impl FnOnce()) {
    if std::env::var("MIMIC_FAKECAM_CHILD").as_deref() == Ok(name) {
        body();
        return;
    }
    let Some(lib) = fakecam() else { return };
    let _one = exclusive();
    let own_log = ChildLog::new(name);
    let log = fake.log.clone().unwrap_or_else(|| own_log.0.clone());
    let fake = Fake {
        log: Some(log.clone()),
        ..fake
    };
    for attempt in 1..=3 {
        let _ = std::fs::remove_file(&log);
        let mut c = Command::new(std::env::current_exe().expect("test binary"));
        c.args([name, "--exact", "--nocapture", "--test-threads=1"])
            .env("MIMIC_FAKECAM_CHILD", name)
            .env_remove("MIMIC_FAKECAM");
        for (k, v) in fake.env(&lib) {
            c.env(k, v);
        }
        let o = run(&mut c, Duration::from_secs(60));
        let out = stdout(&o);
        if o.status.success() && out.contains("1 passed") {
            return;
        }
        let late = lost_late(&log);
        if late > 0 && attempt < 3 {
            eprintln!("{name}: the fake driver lost {late} frames late (a starved machine): again");
            continue;
        }
        panic!(
            "child {name} failed ({late} frames lost late)\n--- stdout\n{out}\n--- stderr\n{}",
            stderr(&o)
        );
    }
}

fn request(format: &str, w: u32, h: u32) -> CameraRequest {
    CameraRequest {
        device: "/dev/video0".into(),
        width: w,
        height: h,
        fps: 30,
        format: format.into(),
    }
}

/// Opens the camera with `faults` and reads `n` frames.
fn frames(faults: &str, req: &CameraRequest, n: usize) -> (Vec<(FrameInfo, Mat)>, Camera) {
    std::env::set_var("MIMIC_FAKECAM_FAULTS", faults);
    let mut cam = Camera::open(req).unwrap_or_else(|e| panic!("{faults}: {e}"));
    let v = (0..n)
        .map(|_| {
            let mut m = Mat::default();
            let f = cam
                .read_frame(&mut m)
                .unwrap_or_else(|e| panic!("{faults}: {e}"));
            (f, m)
        })
        .collect();
    (v, cam)
}

/// Frames the fake driver lost because the machine starved it (`lost …
/// reason=late` in its log `log`): gaps in the sequence no camera code made.
fn lost_late(log: &Path) -> usize {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.starts_with("lost ") && field(l, "reason") == Some("late"))
        .count()
}

/// A log for the fake camera of a child, removed when dropped.
struct ChildLog(PathBuf);

impl ChildLog {
    fn new(name: &str) -> ChildLog {
        let p = std::env::temp_dir().join(format!("mimic-cam-{name}-{}.log", std::process::id()));
        let _ = std::fs::remove_file(&p);
        ChildLog(p)
    }
}

impl Drop for ChildLog {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn frame_of(v: &[(FrameInfo, Mat)], seq: u64) -> &Mat {
    &v.iter().find(|(f, _)| f.sequence == seq).expect("frame").1
}

/// Largest per-byte difference between two frames of the same size.
fn max_diff(a: &Mat, b: &Mat) -> f64 {
    assert_eq!((a.cols(), a.rows(), a.typ()), (b.cols(), b.rows(), b.typ()));
    let mut d = Mat::default();
    opencv::core::absdiff(a, b, &mut d).expect("absdiff");
    let mut max = 0.0;
    opencv::core::min_max_loc(
        &d.reshape(1, 0).expect("reshape"),
        None,
        Some(&mut max),
        None,
        None,
        &opencv::core::no_array(),
    )
    .expect("min_max_loc");
    max
}

fn mean_diff(a: &Mat, b: &Mat) -> f64 {
    let mut d = Mat::default();
    opencv::core::absdiff(a, b, &mut d).expect("absdiff");
    let m = opencv::core::mean(&d, &opencv::core::no_array()).expect("mean");
    (m[0] + m[1] + m[2]) / 3.0
}

#[test]
fn frames_keep_the_drivers_sequence_and_timestamps() {
    let log = std::env::temp_dir().join(format!("mimic-cam-seq-{}.log", std::process::id()));
    let _ = std::fs::remove_file(&log);
    in_child(
        "frames_keep_the_drivers_sequence_and_timestamps",
        Fake {
            log: Some(log.clone()),
            ..Fake::default()
        },
        || {
            let (v, cam) = frames("drop=5", &request("auto", 640, 480), 10);
            drop(cam);
            let seqs: Vec<u64> = v.iter().map(|(f, _)| f.sequence).collect();
            // Frame 0 is kept (it used to be spent on checking the stream
            // started), and the lost frame 5 is a gap.
            assert_eq!(seqs, [0, 1, 2, 3, 4, 6, 7, 8, 9, 10]);
            // The parent's log file (this process has another pid).
            let child_log = std::env::var_os("MIMIC_FAKECAM_LOG").expect("log path");
            let logged = delivered(Path::new(&child_log));
            for (f, m) in &v {
                assert!(f.driver_timestamp);
                assert_eq!(f.capture_ns, logged[&f.sequence].ts_ns, "{f:?}");
                assert!(f.capture_ns <= f.dequeued_ns, "{f:?}");
                assert_eq!((m.cols(), m.rows()), (640, 480));
            }
        },
    );
    let _ = std::fs::remove_file(log);
}

#[test]
fn a_driver_without_monotonic_timestamps_is_stamped_at_dequeue() {
    in_child(
        "a_driver_without_monotonic_timestamps_is_stamped_at_dequeue",
        Fake::default(),
        || {
            let (v, _cam) = frames("timestamps=unknown", &request("auto", 640, 480), 3);
            for (f, _) in &v {
                assert!(!f.driver_timestamp);
                assert_eq!(f.capture_ns, f.dequeued_ns);
            }
        },
    );
}

#[test]
fn padded_yuyv_lines_decode_like_packed_ones() {
    in_child(
        "padded_yuyv_lines_decode_like_packed_ones",
        Fake::default(),
        || {
            let req = request("yuyv", 640, 480);
            let (packed, cam) = frames("", &req, 4);
            assert_eq!(cam.negotiated().stride, 1280);
            drop(cam);
            let (padded, cam) = frames("pad=64", &req, 4);
            assert_eq!(cam.negotiated().stride, 1344);
            assert_eq!(max_diff(frame_of(&packed, 3), frame_of(&padded, 3)), 0.0);
        },
    );
}

#[test]
fn mjpeg_frames_with_trailing_garbage_decode() {
    in_child(
        "mjpeg_frames_with_trailing_garbage_decode",
        Fake::default(),
        || {
            let req = request("mjpeg", 640, 480);
            let (clean, cam) = frames("", &req, 4);
            assert_eq!(cam.negotiated().fourcc, "MJPG");
            drop(cam);
            let (dirty, cam) = frames("garbage", &req, 4);
            assert_eq!(
                cam.skipped(),
                mimic::stages::source::camera::Skipped::default()
            );
            for k in 0..4 {
                assert_eq!(
                    max_diff(frame_of(&clean, k), frame_of(&dirty, k)),
                    0.0,
                    "frame {k}"
                );
            }
        },
    );
}

#[test]
fn yuyv_and_mjpeg_show_the_same_picture() {
    in_child(
        "yuyv_and_mjpeg_show_the_same_picture",
        Fake::default(),
        || {
            let (y, cam) = frames("", &request("yuyv", 1280, 720), 3);
            drop(cam);
            let (j, _cam) = frames("", &request("mjpeg", 1280, 720), 3);
            // Chroma subsampling and JPEG quantisation only.
            let d = mean_diff(frame_of(&y, 2), frame_of(&j, 2));
            assert!(d < 3.0, "mean difference {d}");
        },
    );
}

#[test]
fn a_size_changed_on_s_fmt_is_the_size_used() {
    in_child(
        "a_size_changed_on_s_fmt_is_the_size_used",
        Fake::default(),
        || {
            for format in ["yuyv", "mjpeg"] {
                let (v, cam) = frames("size=800x600", &request(format, 640, 480), 3);
                let n = cam.negotiated();
                assert_eq!((n.width, n.height), (800, 600), "{format}");
                for (_, m) in &v {
                    assert_eq!((m.cols(), m.rows()), (800, 600), "{format}");
                }
            }
        },
    );
}

#[test]
fn buffers_dequeued_out_of_order() {
    in_child("buffers_dequeued_out_of_order", Fake::default(), || {
        let req = request("yuyv", 640, 480);
        let (plain, cam) = frames("", &req, 12);
        drop(cam);
        // The driver fills the newest queued buffer first, and hands frame 6
        // over after frame 7: buffers come back in another order than they
        // went in, and frame 6 is stale when it arrives.
        let (mixed, cam) = frames("shuffle,reorder=6", &req, 11);
        assert_eq!(cam.skipped().stale, 1);
        let seqs: Vec<u64> = mixed.iter().map(|(f, _)| f.sequence).collect();
        assert_eq!(seqs, [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11]);
        for (f, m) in &mixed {
            assert_eq!(
                max_diff(frame_of(&plain, f.sequence), m),
                0.0,
                "frame {}",
                f.sequence
            );
        }
    });
}

#[test]
fn frames_the_driver_marks_broken_are_skipped() {
    in_child(
        "frames_the_driver_marks_broken_are_skipped",
        Fake::default(),
        || {
            let (v, cam) = frames("error=3,error=4", &request("mjpeg", 640, 480), 5);
            let seqs: Vec<u64> = v.iter().map(|(f, _)| f.sequence).collect();
            assert_eq!(seqs, [0, 1, 2, 5, 6]);
            assert_eq!(cam.skipped().flagged, 2);
        },
    );
}

#[test]
fn an_unplugged_camera_is_disconnected_after_its_frames() {
    in_child(
        "an_unplugged_camera_is_disconnected_after_its_frames",
        Fake::default(),
        || {
            std::env::set_var("MIMIC_FAKECAM_FAULTS", "unplug=7");
            let mut cam = Camera::open(&request("auto", 640, 480)).expect("open");
            let mut m = Mat::default();
            for k in 0..7 {
                assert_eq!(cam.read_frame(&mut m).expect("frame").sequence, k);
            }
            match cam.read_frame(&mut m) {
                Err(CameraError::Disconnected { frames: 7, .. }) => {}
                other => panic!("{other:?}"),
            }
            // Closing an unplugged camera is quiet (no panic in the v4l crate's drops).
            drop(cam);
            std::env::set_var("MIMIC_FAKECAM_FAULTS", "");
            assert!(Camera::open(&request("auto", 640, 480)).is_ok());
        },
    );
}
