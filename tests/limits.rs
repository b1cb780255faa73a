//! Joint limits in time, read back from what a replay wrote: on the demo
//! and on every dev clip (`../shared/data/dev`, skipped with a reason where
//! absent), `trajectory.csv` has no elbow branch change, and every joint's
//! speed and acceleration — recomputed from its angle and `t_arm_s` columns,
//! and as written in its own columns — are within the arm file's
//! `max_speed_deg_s` / `max_accel_deg_s2`, up to the rounding of the cells.
//! `replay --serial` refuses a plan slowed down beyond ×4 unless `--force`.

mod common;

use std::path::{Path, PathBuf};

use common::Scratch;
use mimic::app::replay::{replay, ReplayJob};
use mimic::arm::{Arm, JointMotion};
use mimic::stages::detect::Detector;

/// Every test here keeps both cores busy: one at a time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// The landmark detector where its models are installed, else skin colour.
fn detector() -> Detector {
    match mimic::stages::detect::landmarks::models::check(
        mimic::stages::detect::landmarks::Variant::Full,
        None,
    ) {
        Ok(_) => Detector::Landmarks,
        Err(e) => {
            println!("landmark models not installed ({e}): the skin detector");
            Detector::Skin
        }
    }
}

/// What a trajectory file says about its joints.
#[derive(Debug)]
struct Joints {
    t_s: Vec<f64>,
    t_arm_s: Vec<f64>,
    theta: Vec<[f64; 2]>,
    speed: Vec<Option<[f64; 2]>>,
    accel: Vec<Option<[f64; 2]>>,
}

fn read(path: &Path) -> Joints {
    let mut r = csv::Reader::from_path(path).expect("trajectory.csv");
    let header = r.headers().expect("header").clone();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {path:?}"))
    };
    let [t, ta, t1, t2, v1, v2, a1, a2] = [
        "t_s",
        "t_arm_s",
        "theta1_deg",
        "theta2_deg",
        "speed1_deg_s",
        "speed2_deg_s",
        "accel1_deg_s2",
        "accel2_deg_s2",
    ]
    .map(col);
    // The timing columns come last (after the landmarks), in this order.
    assert_eq!(a2, header.len() - 1, "timing columns are not at the end");
    let mut j = Joints {
        t_s: vec![],
        t_arm_s: vec![],
        theta: vec![],
        speed: vec![],
        accel: vec![],
    };
    for rec in r.records() {
        let rec = rec.expect("row");
        let num = |i: usize| rec[i].parse::<f64>().ok();
        let pair = |a: usize, b: usize| num(a).zip(num(b)).map(|(x, y)| [x, y]);
        j.t_s.push(num(t).expect("t_s"));
        j.t_arm_s.push(num(ta).expect("t_arm_s"));
        j.theta.push(pair(t1, t2).expect("angles"));
        j.speed.push(pair(v1, v2));
        j.accel.push(pair(a1, a2));
    }
    assert!(j.theta.len() >= 10, "{} rows", j.theta.len());
    j
}

/// Measured numbers of one trajectory, for the report.
struct Checked {
    branch_changes: usize,
    ramps: [usize; 2],
    peak_speed: [f64; 2],
    peak_accel: [f64; 2],
    factor: f64,
}

/// Asserts the limits on a trajectory file and returns its numbers.
fn check(what: &str, path: &Path, limits: [JointMotion; 2]) -> Checked {
    let j = read(path);
    let n = j.theta.len();
    // Elbow branch: the sign of θ2 (a cell of exactly 0 belongs to both).
    let mut sign = 0.0f64;
    let mut branch_changes = 0;
    for th in &j.theta {
        let s = if th[1].abs() < 1e-9 {
            0.0
        } else {
            th[1].signum()
        };
        if s != 0.0 {
            if sign != 0.0 && s != sign {
                branch_changes += 1;
            }
            sign = s;
        }
    }
    // The arm's time is the video's stretched by one factor, except for a
    // few intervals at each end that are lengthened more so that the arm
    // eases in from rest and out to a stop.
    let ratio: Vec<f64> = (1..n)
        .map(|i| (j.t_arm_s[i] - j.t_arm_s[i - 1]) / (j.t_s[i] - j.t_s[i - 1]))
        .collect();
    let factor = ratio.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(factor >= 1.0 - 1e-4, "{what}: factor {factor}");
    // Times have 6 decimals: an interval's ratio is exact to ~1e-6 / dt.
    let eased: Vec<bool> = ratio.iter().map(|r| *r > factor * 1.01).collect();
    let ramps = [
        eased.iter().take_while(|&&e| e).count(),
        eased.iter().rev().take_while(|&&e| e).count(),
    ];
    let inside = &eased[ramps[0]..eased.len() - ramps[1].min(eased.len() - ramps[0])];
    assert!(
        inside.iter().all(|e| !e),
        "{what}: intervals other than the first {} and last {} are stretched by more than x{factor}: {:?}",
        ramps[0],
        ramps[1],
        eased.iter().enumerate().filter(|(_, e)| **e).map(|(i, _)| i).collect::<Vec<_>>()
    );
    for (i, r) in ratio.iter().enumerate() {
        assert!(
            !eased[i] || *r >= factor,
            "{what}: interval {i} is shorter than stretched by {factor}"
        );
        if !eased[i] {
            assert!(
                (r - factor).abs() <= 2e-4 * factor,
                "{what}: interval {i}: x{r} is not x{factor}"
            );
        }
    }
    // Rates recomputed from the cells: angles have 4 decimals (±5e-5°), times
    // 6 (±5e-7 s); the tolerances are those roundings carried through.
    let t = &j.t_arm_s;
    let mut v: Vec<[f64; 2]> = vec![[0.0; 2]; n];
    let mut v_tol = vec![0.0; n];
    let (mut peak_speed, mut peak_accel) = ([0.0f64; 2], [0.0f64; 2]);
    for i in 1..n {
        let dt = t[i] - t[i - 1];
        assert!(dt > 0.0, "{what}: row {i}: t_arm_s does not increase");
        for k in 0..2 {
            v[i][k] = (j.theta[i][k] - j.theta[i - 1][k]) / dt;
            peak_speed[k] = peak_speed[k].max(v[i][k].abs());
        }
        v_tol[i] = (1e-4 + v[i][0].abs().max(v[i][1].abs()) * 1e-6) / dt;
        for k in 0..2 {
            let max = limits[k].max_speed_deg_s;
            assert!(
                v[i][k].abs() <= max + v_tol[i],
                "{what}: row {i}: joint {} at {:.3} deg/s, limit {max}",
                k + 1,
                v[i][k]
            );
            let written = j.speed[i].expect("speed cells")[k];
            assert!(
                written.abs() <= max + 5e-5,
                "{what}: row {i}: written speed {written}"
            );
            assert!(
                (written - v[i][k]).abs() <= v_tol[i] + 5e-5,
                "{what}: row {i}: speed cell {written} vs {}",
                v[i][k]
            );
        }
    }
    assert!(j.speed[0].is_none(), "{what}: the first row has no speed");
    // The arm is at rest before the first row and after the last: the start
    // and the stop count, as from an interval of no length.
    for i in 0..n {
        let (v0, tol0, d0) = if i == 0 {
            ([0.0; 2], 0.0, 0.0)
        } else {
            (v[i], v_tol[i], t[i] - t[i - 1])
        };
        let (v1, tol1, d1) = if i == n - 1 {
            ([0.0; 2], 0.0, 0.0)
        } else {
            (v[i + 1], v_tol[i + 1], t[i + 1] - t[i])
        };
        let dt = 0.5 * (d0 + d1);
        let tol = (tol0 + tol1) / dt;
        for k in 0..2 {
            let a = (v1[k] - v0[k]) / dt;
            peak_accel[k] = peak_accel[k].max(a.abs());
            let max = limits[k].max_accel_deg_s2;
            assert!(
                a.abs() <= max + tol,
                "{what}: row {i}: joint {} at {a:.1} deg/s2, limit {max} (+{tol:.2} rounding)",
                k + 1
            );
            let written = j.accel[i].expect("accel cells")[k];
            assert!(
                written.abs() <= max + 5e-5,
                "{what}: row {i}: written accel {written}"
            );
        }
    }
    println!(
        "{what:<18} branch changes {branch_changes}, peak speed {:.0} / {:.0} deg/s, peak accel {:.0} / {:.0} deg/s2, time scale x{factor:.3}, eased {} / {} intervals",
        peak_speed[0], peak_speed[1], peak_accel[0], peak_accel[1], ramps[0], ramps[1]
    );
    assert_eq!(branch_changes, 0, "{what}: the elbow changes branch");
    Checked {
        branch_changes,
        ramps,
        peak_speed,
        peak_accel,
        factor,
    }
}

/// The summary.json numbers agree with the file.
fn check_summary(what: &str, dir: &Path, c: &Checked) {
    let info = mimic::eval::RunInfo::read(dir).expect("summary.json");
    let j = info.joints.expect("summary.json has the joint timing");
    assert_eq!(j.branch_changes, c.branch_changes, "{what}");
    assert_eq!(j.ramp_intervals, c.ramps, "{what}: {j:?}");
    assert!(
        (j.time_scale - c.factor).abs() <= 1e-4 * c.factor,
        "{what}: {j:?}"
    );
    for k in 0..2 {
        assert!(
            j.peak_speed_deg_s[k] <= j.max_speed_deg_s[k],
            "{what}: {j:?}"
        );
        assert!(
            j.peak_accel_deg_s2[k] <= j.max_accel_deg_s2[k],
            "{what}: {j:?}"
        );
        assert!((j.peak_speed_deg_s[k] - c.peak_speed[k]).abs() <= 0.01 * c.peak_speed[k] + 0.1);
        assert!((j.peak_accel_deg_s2[k] - c.peak_accel[k]).abs() <= 0.01 * c.peak_accel[k] + 5.0);
    }
    let scaled = j.time_scale > 1.0;
    assert_eq!(
        j.timing.starts_with("time-scaled x"),
        scaled,
        "{what}: {}",
        j.timing
    );
    assert_eq!(j.timing == "within limits", !scaled, "{what}: {}", j.timing);
}

#[test]
fn the_demo_keeps_one_branch_and_the_arm_files_limits() {
    let _one = exclusive();
    let s = Scratch::new("limits-demo");
    let o = common::mimic(&s.0, &["demo", "--out", "demo"]);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let out = common::stdout(&o);
    assert!(
        out.contains("branch changes   0 (one elbow branch throughout)"),
        "{out}"
    );
    for line in [
        "joint speed      peak ",
        "joint accel      peak ",
        "joint timing     ",
    ] {
        assert!(out.contains(line), "no {line:?} in:\n{out}");
    }
    let c = check(
        "demo",
        &s.path("demo/trajectory.csv"),
        Arm::default_arm().joint_motion,
    );
    check_summary("demo", &s.path("demo"), &c);
}

#[test]
fn every_dev_clip_keeps_one_branch_and_the_arm_files_limits() {
    let Some(dir) = common::dev_clips() else {
        println!("skipped: ../shared/data/dev is not present on this machine");
        return;
    };
    let mut clips: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("read dev dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mp4"))
        .collect();
    clips.sort();
    assert!(!clips.is_empty(), "no clips in {dir:?}");
    let _one = exclusive();
    let s = Scratch::new("limits-dev");
    let detector = detector();
    let arm = Arm::default_arm();
    for clip in &clips {
        let name = clip
            .file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let out = s.path(&name);
        let job = ReplayJob {
            video: clip.clone(),
            out: out.clone(),
            detector: Some(detector),
            ..ReplayJob::default()
        };
        let summary = replay(&job, None).expect("replay");
        let c = check(&name, &out.join("trajectory.csv"), arm.joint_motion);
        check_summary(&name, &out, &c);
        assert_eq!(summary.plan.timing.branch_changes, 0, "{name}");
    }
}

#[test]
fn replay_serial_refuses_a_plan_slowed_beyond_four_times_unless_forced() {
    let _one = exclusive();
    let s = Scratch::new("limits-force");
    let o = common::mimic(
        &s.0,
        &[
            "synth",
            "--motion",
            "wave",
            "--seconds",
            "2",
            "--out",
            "wave.mp4",
        ],
    );
    assert!(o.status.success(), "{}", common::stderr(&o));
    // An arm whose joints are ten times slower than the default's.
    let slow = mimic::arm::DEFAULT_ARM_TOML
        .replace("max_speed_deg_s = 300.0", "max_speed_deg_s = 10.0")
        .replace("max_accel_deg_s2 = 3000.0", "max_accel_deg_s2 = 30.0");
    assert_ne!(slow, mimic::arm::DEFAULT_ARM_TOML);
    std::fs::write(s.path("slow.toml"), &slow).expect("arm file");
    // A port that exists (replay checks that before any work) but is no
    // serial device: opening it fails, which shows whether it was opened.
    let port = "/dev/null";
    let args = |force: bool| {
        let mut v = vec![
            "replay",
            "wave.mp4",
            "--arm",
            "slow.toml",
            "--out",
            "out",
            "--detector",
            "skin",
            "--serial",
            port,
        ];
        if force {
            v.push("--force");
        }
        v
    };
    let o = common::mimic(&s.0, &args(false));
    common::assert_clear_failure(&o, "not sent to the arm");
    let err = common::stderr(&o);
    assert!(
        err.contains("time-scaled x") && err.contains("--force"),
        "{err}"
    );
    assert!(!err.contains(port), "the port was opened: {err}");
    // The outputs are written all the same, and say why.
    let c = check(
        "slow arm",
        &s.path("out/trajectory.csv"),
        Arm::load(&s.path("slow.toml")).expect("arm").joint_motion,
    );
    assert!(c.factor > 4.0, "{}", c.factor);
    assert!(common::stdout(&o).contains("replay --serial needs --force"));
    // With --force it goes on to the port (which is no serial device here).
    let o = common::mimic(&s.0, &args(true));
    let err = common::stderr(&o);
    assert!(
        !o.status.success() && !err.contains("not sent to the arm"),
        "{err}"
    );
    assert!(err.contains(port), "{err}");
}
