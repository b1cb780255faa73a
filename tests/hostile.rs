//! The hostile-input corpus: every defect a round of hostile testing found,
//! and the classes of bad input that already passed, each asserting the
//! exit code, a one-line message, no panic, bounded time (every command runs
//! under the common timeout) and that no previous result was touched.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{assert_clear_failure, mimic, mimic_cmd, stderr, words, write_video, Child, Scratch};

/// A short clip with a skin-coloured disc moving across a grey wall.
fn clip(path: &Path) {
    write_video(path, 320, 240, 45, |k, m| {
        let c = opencv::core::Point::new(60 + 4 * k as i32, 120);
        let skin = opencv::core::Scalar::new(120.0, 150.0, 215.0, 0.0);
        opencv::imgproc::circle(m, c, 22, skin, -1, opencv::imgproc::LINE_8, 0).unwrap();
    });
}

/// Every file under `dir` with its content, to compare before and after.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut v = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                v.push((p.clone(), std::fs::read(&p).unwrap_or_default()));
            }
        }
    }
    v.sort();
    v
}

fn replay(s: &Scratch, video: &str, out: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["replay", video, "--out", out, "--detector", "skin"];
    args.extend_from_slice(extra);
    mimic(&s.0, &args)
}

// 1. `--out DIR` never deletes what mimic did not write.
#[test]
fn an_output_directory_with_other_files_is_refused_and_left_alone() {
    let s = Scratch::new("hostile-out");
    clip(&s.path("fs.mp4"));
    std::fs::create_dir_all(s.path("d/photos")).unwrap();
    std::fs::write(s.path("d/photos/a.jpg"), "x").unwrap();
    let before = snapshot(&s.path("d"));
    let o = replay(&s, "fs.mp4", "d", &[]);
    assert_clear_failure(&o, "was not written by mimic");
    let o = mimic(
        &s.0,
        &["demo", "--seconds", "1", "--out", "d", "--detector", "skin"],
    );
    assert_clear_failure(&o, "was not written by mimic");
    let o = mimic(
        &s.0,
        &words("mirror --source fs.mp4 --out d --detector skin"),
    );
    assert_clear_failure(&o, "was not written by mimic");
    assert_eq!(snapshot(&s.path("d")), before, "the photos were touched");
    // Its own earlier output is replaced; --force replaces anything.
    assert!(replay(&s, "fs.mp4", "mine", &[]).status.success());
    assert!(replay(&s, "fs.mp4", "mine", &[]).status.success());
    let o = replay(&s, "fs.mp4", "d", &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!s.path("d/photos").exists());
}

/// A small tmpfs mounted for one test (root only), unmounted on drop.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(dir: &Path, size: &str) -> Option<Self> {
        std::fs::create_dir_all(dir).ok()?;
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .output()
            .ok()?
            .status
            .success();
        if !ok {
            println!("skipped: cannot mount a small tmpfs here (needs root)");
            return None;
        }
        Some(Self(dir.to_path_buf()))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).output();
    }
}

// 2. A full disk is an error, and the previous result stays intact.
#[test]
fn a_full_disk_is_an_error_that_keeps_the_previous_result() {
    let s = Scratch::new("hostile-full");
    clip(&s.path("fs.mp4"));
    let Some(_disk) = SmallDisk::mount(&s.path("disk"), "3m") else {
        return;
    };
    let o = replay(&s, "fs.mp4", "disk/r", &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = snapshot(&s.path("disk/r"));
    // Leave about 60 kB: not enough for another result beside this one.
    let free = || {
        let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
        let c = std::ffi::CString::new(s.path("disk").to_str().unwrap()).unwrap();
        // SAFETY: a valid path and a writable statvfs struct.
        unsafe { libc::statvfs(c.as_ptr(), &mut st) };
        st.f_bavail as u64 * st.f_frsize as u64
    };
    let pad = free().saturating_sub(60_000);
    std::fs::write(s.path("disk/pad"), vec![0u8; pad as usize]).unwrap();
    // The overlay does not fit beside the previous result.
    let o = replay(&s, "fs.mp4", "disk/r", &["--render"]);
    assert_clear_failure(&o, "No space left on device");
    assert_eq!(snapshot(&s.path("disk/r")), before);
    // A synthetic clip or a recording that cannot be finished is an error
    // and leaves no file.
    let o = mimic(&s.0, &["synth", "--seconds", "30", "--out", "disk/s.mp4"]);
    assert_clear_failure(&o, "cannot write video");
    assert!(!s.path("disk/s.mp4").exists());
    let o = mimic(
        &s.0,
        &words("record --source fs.mp4 --seconds 2 --countdown 0 --out disk/rec.mp4"),
    );
    // A 320x240 clip of 45 frames may fit in what is left; if it does not,
    // the failure is clean.
    if !o.status.success() {
        assert_clear_failure(&o, "");
        assert!(!s.path("disk/rec.mp4").exists());
    }
    assert_eq!(snapshot(&s.path("disk/r")), before);
}

fn leftovers(dir: &Path) -> Vec<String> {
    common::hidden_entries(dir)
}

// 5, 9. Leftovers of crashed or interrupted runs never block a later one.
#[test]
fn leftovers_of_dead_runs_are_removed_and_never_block() {
    let s = Scratch::new("hostile-left");
    clip(&s.path("fs.mp4"));
    // What a crash between two renames (the old scheme) or a kill left.
    for d in [".r.old", ".r.partial-4194305-0x1", ".r.scratch-4194306-2x2"] {
        std::fs::create_dir_all(s.path(d)).unwrap();
        std::fs::write(s.path(&format!("{d}/f")), "x").unwrap();
    }
    let o = replay(&s, "fs.mp4", "r", &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let left = leftovers(&s.0);
    assert_eq!(
        left,
        [".r.old"],
        "a directory of a foreign name is kept: {left:?}"
    );
    // Ctrl-C in the middle of a run leaves nothing behind.
    let mut cmd = mimic_cmd(
        &s.0,
        &words("mirror --source fs.mp4 --out live --detector skin"),
    );
    cmd.env("MIMIC_LOG", "error");
    let child = Child::spawn(cmd);
    wait_for(
        || s.path("live/trajectory.csv").is_file(),
        "the live record",
    );
    child.signal(libc::SIGINT);
    let o = child.wait(Duration::from_secs(20));
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert_eq!(stderr(&o), "mimic: interrupted\n");
    assert_eq!(leftovers(&s.0), [".r.old"]);
    assert!(s.path("live/trajectory.csv").is_file());
}

/// Waits for `cond` (the suite's own timeout bounds it).
fn wait_for(cond: impl Fn() -> bool, what: &str) {
    let t0 = Instant::now();
    while !cond() {
        assert!(t0.elapsed() < common::TIMEOUT, "waited too long for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

// 6. Pipelines are bounded, and start-up honours Ctrl-C.
#[test]
fn a_huge_pipeline_is_refused_by_its_size() {
    let s = Scratch::new("hostile-big");
    let mut text = String::from("name = \"big\"\n[[node]]\nid = \"n0\"\nstage = \"synthetic\"\n");
    for i in 1..10_000 {
        text.push_str(&format!(
            "[[node]]\nid = \"n{i}\"\nstage = \"detect\"\ninputs = [\"n{}.frames\"]\n",
            i - 1
        ));
    }
    std::fs::write(s.path("big.toml"), text).unwrap();
    for mode in ["threads", "processes"] {
        let o = mimic(&s.0, &["run", "big.toml", "--mode", mode]);
        assert_clear_failure(&o, "10000 nodes is more than the limit of 32");
    }
    std::fs::write(
        s.path("raise.toml"),
        "name = \"x\"\nmax_nodes = 100000\n[[node]]\nid = \"a\"\nstage = \"synthetic\"\n",
    )
    .unwrap();
    let o = mimic(&s.0, &["run", "raise.toml"]);
    assert_clear_failure(&o, "max_nodes = 100000 is above the largest allowed");
}

#[test]
fn ctrl_c_while_processes_start_stops_the_run() {
    let s = Scratch::new("hostile-start");
    let child = common::bench_processes(&s.0, "30", &[]);
    // As soon as the first node (the sink) has been started.
    let me = child.pid();
    wait_for(|| !children_of(me).is_empty(), "the first node");
    child.signal(libc::SIGINT);
    // Before the fix start-up ignored it for over a minute: it must end now,
    // long before the 30 s run would.
    let o = child.wait(Duration::from_secs(10));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert!(children_of(me).is_empty());
}

/// The pids whose parent is `pid`.
fn children_of(pid: i32) -> Vec<i32> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: the comm may contain spaces.
        let Some(after) = stat.rsplit_once(')').map(|x| x.1) else {
            continue;
        };
        let ppid = after
            .split_whitespace()
            .nth(1)
            .and_then(|x| x.parse::<i32>().ok());
        if ppid == Some(pid) {
            v.push(p);
        }
    }
    v
}

fn alive(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.rsplit_once(')')
                .is_some_and(|x| x.1.trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

// 4. kill -9 of the supervisor leaves no orphans.
#[test]
fn killing_the_supervisor_takes_its_nodes_with_it() {
    let s = Scratch::new("hostile-orphans");
    let child = common::bench_processes(&s.0, "30", &["sink.out=\"out\""]);
    let me = child.pid();
    // All seven nodes running, and commands recorded.
    wait_for(|| children_of(me).len() == 7, "all nodes");
    let rows = || {
        std::fs::read_to_string(s.path("out/trajectory.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    wait_for(|| rows() > 1, "the first rows");
    let nodes = children_of(me);
    assert_eq!(nodes.len(), 7, "{nodes:?}");
    child.signal(libc::SIGKILL);
    let t0 = Instant::now();
    while nodes.iter().any(|p| alive(*p)) && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let left: Vec<i32> = nodes.iter().copied().filter(|p| alive(*p)).collect();
    assert!(left.is_empty(), "orphans still running: {left:?}");
    drop(child);
    // What the killed run recorded is there.
    assert!(
        std::fs::read_to_string(s.path("out/trajectory.csv"))
            .unwrap()
            .lines()
            .count()
            > 1
    );
}

// 7. Out-of-range settings are refused when the pipeline is loaded.
#[test]
fn settings_out_of_range_are_refused_with_node_key_and_range() {
    let s = Scratch::new("hostile-sets");
    clip(&s.path("fs.mp4"));
    for (set, needle) in [
        ("detect.extra_delay_ms=1e308", "extra_delay_ms = 1e308"),
        ("detect.extra_delay_ms=-5", "extra_delay_ms = -5.0"),
        ("detect.extra_delay_ms=nan", "extra_delay_ms = NaN"),
        ("outliers.window=100000000000", "window = 100000000000"),
        ("smooth.window=100000000000", "window = 100000000000"),
        ("detect.work_size=0", "work_size = 0"),
        ("detect.work_size=-1", "work_size = -1"),
        ("serial.baud=0", "baud = 0"),
        ("outliers.reacquire_radii=-1", "reacquire_radii = -1.0"),
    ] {
        let o = mimic(
            &s.0,
            &[
                "mirror",
                "--source",
                "fs.mp4",
                "--detector",
                "skin",
                "--set",
                set,
            ],
        );
        assert_clear_failure(&o, needle);
        assert!(stderr(&o).contains("outside its range"), "{}", stderr(&o));
    }
    let o = mimic(
        &s.0,
        &words("mirror --source fs.mp4 --serial /dev/null --baud 0"),
    );
    assert_clear_failure(&o, "baud = 0");
    // The batch plan's settings too, before anything is written.
    let o = mimic(
        &s.0,
        &words("run builtin:replay --set source.path=fs.mp4 --set sink.out=out --set sink.reacquire_radii=nan"),
    );
    assert_clear_failure(&o, "reacquire_radii = NaN");
    assert!(!s.path("out").exists());
}

// 10. A FIFO or a device as input never hangs.
#[test]
fn fifos_and_devices_are_refused_instead_of_read_forever() {
    let s = Scratch::new("hostile-fifo");
    let fifo = s.path("v.mp4");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path; mkfifo only creates the node.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let o = replay(&s, "v.mp4", "out", &[]);
    assert_clear_failure(&o, "a FIFO, not a regular file");
    let o = mimic(&s.0, &["arm", "--arm", "/dev/zero"]);
    assert_clear_failure(&o, "not a regular file (a device)");
    let o = mimic(&s.0, &["run", "/dev/zero"]);
    assert_clear_failure(&o, "not a regular file (a device)");
    let o = mimic(&s.0, &["play", "/dev/zero", "--serial", "/dev/null"]);
    assert_clear_failure(&o, "not a regular file (a device)");
}

// 11. Paths that are not UTF-8 are refused by name.
#[test]
fn paths_that_are_not_utf8_are_refused_by_name() {
    use std::os::unix::ffi::OsStrExt;
    let s = Scratch::new("hostile-utf8");
    let name = std::ffi::OsStr::from_bytes(b"x\xff.mp4");
    clip(&s.0.join(name));
    let mut cmd = mimic_cmd(&s.0, &["replay"]);
    cmd.arg(name).args(["--out", "o", "--detector", "skin"]);
    let o = Child::spawn(cmd).wait(common::TIMEOUT);
    assert_clear_failure(&o, "is not UTF-8");
    assert!(stderr(&o).contains("x\\xFF.mp4"), "{}", stderr(&o));
    clip(&s.path("ok.mp4"));
    let mut cmd = mimic_cmd(&s.0, &["replay", "ok.mp4", "--detector", "skin", "--out"]);
    cmd.arg(std::ffi::OsStr::from_bytes(b"o\xff"));
    let o = Child::spawn(cmd).wait(common::TIMEOUT);
    assert_clear_failure(&o, "output directory path");
    assert!(leftovers(&s.0).is_empty());
}

/// Sets the rotation of an MP4 written by OpenCV to `degrees` (its track
/// header's display matrix).
fn set_rotation(path: &Path, degrees: f64) {
    let mut b = std::fs::read(path).unwrap();
    let at = b
        .windows(4)
        .position(|w| w == b"tkhd")
        .expect("a track header");
    // tkhd (version 0): 4 type, 4 version+flags, 4 created, 4 modified,
    // 4 track id, 4 reserved, 4 duration, 8 reserved, 2 layer, 2 group,
    // 2 volume, 2 reserved, then the 3×3 matrix.
    let m = at + 4 + 4 + 4 + 4 + 4 + 4 + 4 + 8 + 2 + 2 + 2 + 2;
    let (sn, cs) = degrees.to_radians().sin_cos();
    let fixed = |v: f64| ((v * 65536.0).round() as i32).to_be_bytes();
    b[m..m + 4].copy_from_slice(&fixed(cs));
    b[m + 4..m + 8].copy_from_slice(&fixed(sn));
    b[m + 12..m + 16].copy_from_slice(&fixed(-sn));
    b[m + 16..m + 20].copy_from_slice(&fixed(cs));
    std::fs::write(path, b).unwrap();
}

// 12. An odd rotation tag is ignored (as FFmpeg does), not misreported.
#[test]
fn odd_rotation_tags_are_ignored_and_right_angles_honoured() {
    let s = Scratch::new("hostile-rot");
    for (deg, size) in [(45.0, (320, 240)), (90.0, (240, 320)), (180.0, (320, 240))] {
        let f = s.path(&format!("r{deg}.mp4"));
        clip(&f);
        set_rotation(&f, deg);
        let v = mimic::stages::source::file::VideoSource::open(
            &f,
            mimic::stages::source::file::Trim::default(),
        )
        .unwrap();
        assert_eq!((v.info().width, v.info().height), size, "{deg}°");
        let o = replay(&s, f.to_str().unwrap(), &format!("o{deg}"), &[]);
        assert!(o.status.success(), "{deg}°: {}", stderr(&o));
    }
}

// Classes that passed before: broken videos, odd sizes, trims, arm and
// pipeline files.
#[test]
fn broken_videos_are_refused_cleanly() {
    let s = Scratch::new("hostile-videos");
    clip(&s.path("good.mp4"));
    let good = std::fs::read(s.path("good.mp4")).unwrap();
    std::fs::write(s.path("half.mp4"), &good[..good.len() / 2]).unwrap();
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let noise: Vec<u8> = (0..50_000)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    std::fs::write(s.path("noise.mp4"), noise).unwrap();
    std::fs::write(s.path("empty.mp4"), "").unwrap();
    for f in ["noise.mp4", "empty.mp4"] {
        let o = replay(&s, f, "out", &[]);
        assert_clear_failure(&o, "not a readable video");
    }
    // A truncated clip either plays what it has or is refused, cleanly.
    let o = replay(&s, "half.mp4", "out", &[]);
    if !o.status.success() {
        assert_clear_failure(&o, "");
    }
    for (from, to, needle) in [("-100", "1", "--from"), ("1", "0.5", "--to")] {
        let o = replay(&s, "good.mp4", "t", &["--from", from, "--to", to]);
        assert_clear_failure(&o, needle);
    }
    // Not numbers at all: the command line is refused (status 2).
    for (from, to, needle) in [("nan", "1", "--from"), ("0", "inf", "--to")] {
        let o = replay(&s, "good.mp4", "t", &["--from", from, "--to", to]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).starts_with("mimic: error: ") && stderr(&o).contains(needle));
        assert_eq!(stderr(&o).lines().count(), 1, "{}", stderr(&o));
    }
}

#[test]
fn frames_of_one_pixel_and_of_eight_thousand_are_handled() {
    let s = Scratch::new("hostile-sizes");
    write_video(&s.path("tiny.mp4"), 2, 2, 10, |_, _| {});
    let o = replay(&s, "tiny.mp4", "o1", &[]);
    assert_clear_failure(&o, "");
    // FFmpeg's MPEG-4 encoder tops out below 8000 px; a large frame is the
    // largest it writes. (The smallest frame it writes is 2x2.)
    let big = s.path("big.mp4");
    write_video(&big, 4000, 3000, 3, |_, _| {});
    let o = replay(&s, "big.mp4", "o2", &[]);
    if !o.status.success() {
        assert_clear_failure(&o, "");
    }
}

#[test]
fn bad_arm_files_name_the_field() {
    let s = Scratch::new("hostile-arms");
    let default =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("arms/default.toml"))
            .unwrap();
    let cases: Vec<(String, &str)> = vec![
        (default.replacen("l1_m = 0.10", "l1_m = nan", 1), "l1_m"),
        (default.replacen("l1_m = 0.10", "l1_m = inf", 1), "l1_m"),
        (default.replacen("l1_m = 0.10", "l1_m = 1e308", 1), "l1_m"),
        (
            default.replacen("l1_m = 0.10", "l1_m = \"long\"", 1),
            "invalid type: string \"long\"",
        ),
        (format!("{default}\nextra = 1\n"), "extra"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        assert_ne!(text, &default, "case {i} changed nothing");
        let f = s.path(&format!("a{i}.toml"));
        std::fs::write(&f, text).unwrap();
        let o = mimic(&s.0, &["arm", "--arm", f.to_str().unwrap()]);
        assert_clear_failure(&o, needle);
    }
    std::fs::write(s.path("bin.toml"), [0xffu8, 0xfe, 0x00]).unwrap();
    let o = mimic(&s.0, &["arm", "--arm", "bin.toml"]);
    assert_clear_failure(&o, "not UTF-8");
}

#[test]
fn pipelines_with_cycles_or_type_mismatches_are_refused() {
    let s = Scratch::new("hostile-graphs");
    for (text, needle) in [
        (
            "name = \"c\"\n[[node]]\nid = \"a\"\nstage = \"outlier_online\"\ninputs = [\"b.detections\"]\n[[node]]\nid = \"b\"\nstage = \"outlier_online\"\ninputs = [\"a.detections\"]\n",
            "cycle",
        ),
        (
            "name = \"t\"\n[[node]]\nid = \"s\"\nstage = \"synthetic\"\n[[node]]\nid = \"o\"\nstage = \"outlier_online\"\ninputs = [\"s.frames\"]\n",
            "frame",
        ),
    ] {
        std::fs::write(s.path("p.toml"), text).unwrap();
        let o = mimic(&s.0, &["run", "p.toml"]);
        assert_clear_failure(&o, needle);
    }
}

#[test]
fn an_unwritable_output_is_an_error_before_any_work() {
    let s = Scratch::new("hostile-ro");
    clip(&s.path("fs.mp4"));
    // A file where a directory of the path should be: no permission trick
    // (root ignores those) can make it writable.
    std::fs::write(s.path("blocker"), "").unwrap();
    let o = replay(&s, "fs.mp4", "blocker/out", &[]);
    assert_clear_failure(&o, "cannot write output directory");
    let o = mimic(
        &s.0,
        &words("mirror --source fs.mp4 --detector skin --out blocker/live"),
    );
    assert_clear_failure(&o, "cannot write output directory");
}
