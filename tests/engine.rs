//! The streaming engine end to end, through the `mimic` binary: threads and
//! processes agree, the online path matches the batch path, a slow stage
//! drops frames instead of piling up latency, and a killed node comes back.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{mimic, stderr, stdout, words, Scratch};
use mimic::synth::{write_demo, Motion, SynthConfig};

/// The tests whose bounds count frames of a source paced in real time (a
/// restart's lost frames, a slow stage's drops) run one at a time: two of
/// them at once on two cores measure each other's load (seen under
/// `--test-threads 8`: more than 25 frames lost in a restart instead of
/// 10-11).
static PACED: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn paced() -> std::sync::MutexGuard<'static, ()> {
    PACED.lock().unwrap_or_else(|e| e.into_inner())
}

fn demo(s: &Scratch, motion: Motion, seconds: f64) -> std::path::PathBuf {
    demo_seed(s, motion, seconds, 1)
}

fn demo_seed(s: &Scratch, motion: Motion, seconds: f64, seed: u64) -> std::path::PathBuf {
    let v = s.path(&format!("clip-{}-{seed}.mp4", motion.name()));
    let cfg = SynthConfig {
        motion,
        seconds,
        seed,
        ..SynthConfig::default()
    };
    write_demo(&cfg, &v).expect("render");
    v
}

fn lossless() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/live_lossless.toml")
        .display()
        .to_string()
}

/// Rows of a trajectory.csv as cells; `drop_tail` removes the timing columns.
/// The rows of a live trajectory without the columns that differ between
/// two runs of the same input: times (capture, emit, latency) and the run's
/// own id.
fn rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let varying = ["capture_ns", "emit_ns", "latency_us", "run"];
    lines
        .map(|l| {
            l.split(',')
                .zip(&header)
                .filter(|(_, h)| !varying.contains(h))
                .map(|(c, _)| c.to_string())
                .collect()
        })
        .collect()
}

fn col(path: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header
        .iter()
        .position(|h| *h == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    lines
        .map(|l| {
            l.split(',')
                .nth(i)
                .and_then(|v| v.parse().ok())
                .unwrap_or(f64::NAN)
        })
        .collect()
}

#[test]
fn threads_and_processes_give_identical_trajectories() {
    let s = Scratch::new("modes");
    let clip = demo(&s, Motion::Circle, 3.0);
    for mode in ["threads", "processes"] {
        let out = s.path(mode);
        let o = mimic(
            &s.0,
            &[
                "run",
                &lossless(),
                "--mode",
                mode,
                "--set",
                &format!("source.path={:?}", clip.display().to_string()),
                "--set",
                &format!("sink.out={:?}", out.display().to_string()),
            ],
        );
        assert!(o.status.success(), "{mode}: {}", stderr(&o));
    }
    let a = rows(&s.path("threads/trajectory.csv"));
    let b = rows(&s.path("processes/trajectory.csv"));
    assert_eq!(
        a.len(),
        87,
        "every frame after the smoother's lag has a command"
    );
    assert_eq!(a, b, "threads and processes differ");
}

/// The synthetic clips of the accuracy tests (same motions and seeds).
/// Seeds where the hand brushes the skin-coloured cabinet in its first
/// frames show a start transient online (the batch filter rejects those
/// points with hindsight, the online one is still warming up): see the
/// issue notes; these seeds do not.
#[test]
fn online_path_tracks_the_batch_path_with_little_lag_and_jitter() {
    let s = Scratch::new("online");
    // Bounds at 2× the measured online-vs-batch RMSE (0.091 %, 0.023 %,
    // 0.041 % of the diagonal: `cargo test --release --test engine
    // online_path -- --nocapture`).
    for (motion, seed, bound_pct) in [
        (Motion::Wave, 1, 0.18),
        (Motion::Circle, 2, 0.046),
        (Motion::Figure8, 3, 0.082),
    ] {
        let clip = demo_seed(&s, motion, 6.0, seed);
        let name = motion.name();
        let live = s.path(&format!("live-{name}"));
        let o = mimic(
            &s.0,
            &[
                "run",
                &lossless(),
                "--set",
                &format!("source.path={:?}", clip.display().to_string()),
                "--set",
                &format!("sink.out={:?}", live.display().to_string()),
            ],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        let batch = format!("batch-{name}");
        let o = mimic(
            &s.0,
            &[
                "replay",
                &clip.display().to_string(),
                "--out",
                &batch,
                "--detector",
                "skin",
            ],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        let lt = live.join("trajectory.csv");
        let bt = s.path(&format!("{batch}/trajectory.csv"));
        let (lf, lx, ly) = (
            col(&lt, "frame"),
            col(&lt, "smooth_x_px"),
            col(&lt, "smooth_y_px"),
        );
        let (bx, by) = (col(&bt, "smooth_x_px"), col(&bt, "smooth_y_px"));
        let (rx, ry) = (col(&bt, "raw_x_px"), col(&bt, "raw_y_px"));
        let truth =
            mimic::synth::read_truth_csv(&mimic::synth::truth_csv_path(&clip)).expect("truth");
        // Live rows are for `frame`, the point's own frame: aligned by the lag.
        let lag = col(&lt, "frame").len();
        assert_eq!(lag + 3, bx.len(), "{name}: the lag is 3 frames");
        let mut se = 0.0;
        for (k, f) in lf.iter().enumerate() {
            let i = *f as usize;
            se += (lx[k] - bx[i]).powi(2) + (ly[k] - by[i]).powi(2);
        }
        let rmse = (se / lf.len() as f64).sqrt();
        let diag = (640f64 * 640.0 + 480.0 * 480.0).sqrt();
        // Jitter: RMS second difference of the deviation from the true path
        // (the motion's own curvature is not jitter). `frames[k]` is the
        // frame of sample k.
        let jitter = |frames: &[f64], x: &[f64], y: &[f64]| {
            let dev: Vec<(usize, f64, f64)> = frames
                .iter()
                .enumerate()
                .filter(|(k, _)| x[*k].is_finite() && y[*k].is_finite())
                .map(|(k, f)| {
                    let t = &truth[*f as usize];
                    (*f as usize, x[k] - t.x_px, y[k] - t.y_px)
                })
                .collect();
            let d: Vec<f64> = dev
                .windows(3)
                .filter(|w| w[2].0 == w[0].0 + 2)
                .map(|w| {
                    (w[2].1 - 2.0 * w[1].1 + w[0].1).powi(2)
                        + (w[2].2 - 2.0 * w[1].2 + w[0].2).powi(2)
                })
                .collect();
            (d.iter().sum::<f64>() / d.len() as f64).sqrt()
        };
        let all: Vec<f64> = (0..rx.len()).map(|i| i as f64).collect();
        let (j_raw, j_live) = (jitter(&all, &rx, &ry), jitter(&lf, &lx, &ly));
        println!("{name}: online vs batch RMSE {rmse:.2} px = {:.3} % of the diagonal; jitter raw {j_raw:.2} px, online {j_live:.2} px", 100.0 * rmse / diag);
        assert!(
            100.0 * rmse / diag <= bound_pct,
            "{name}: online vs batch {rmse} px, bound {bound_pct} %"
        );
        // The raw detections of these clips are already steady (about 2 px of
        // second difference); the ×5 reduction on webcam-like noise is
        // `online::tests::smooths_noise_and_follows_the_path`.
        assert!(
            j_raw >= 2.5 * j_live,
            "{name}: jitter raw {j_raw} vs online {j_live}"
        );
    }
}

#[test]
fn a_slow_stage_drops_frames_instead_of_growing_latency() {
    let _one = paced();
    let s = Scratch::new("slow");
    let o = mimic(
        &s.0,
        &words("run builtin:bench --mode threads --set source.seconds=4.0 --set detect.extra_delay_ms=70 --set sink.out=\"out\""),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let detect = text
        .lines()
        .find(|l| l.starts_with("detect "))
        .unwrap_or_else(|| panic!("{text}"));
    let cells: Vec<&str> = detect.split_whitespace().collect();
    let dropped: u64 = cells[4].parse().unwrap();
    assert!(
        dropped >= 30,
        "a 70 ms stage at 30 fps must drop about half: {detect}"
    );
    let lat = col(&s.path("out/trajectory.csv"), "latency_us");
    let third = lat.len() / 3;
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (first, last) = (median(&lat[..third]), median(&lat[2 * third..]));
    println!(
        "latency median first third {first:.0} us, last third {last:.0} us, dropped {dropped}"
    );
    // Latest-only queues: the newest frame is always next, so latency stays
    // about one stage time; a growing queue would add ~35 ms every frame.
    assert!(
        last < 2.0 * first + 20_000.0,
        "latency grows: {first} -> {last}"
    );
}

/// The pid of the child of `parent` running node `id`, if one is running.
fn node_pid(parent: i32, id: &str) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<i32>().ok());
        if ppid != Some(parent) {
            continue;
        }
        let cmdline = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        if args
            .windows(2)
            .any(|w| w[0] == b"--node" && w[1] == id.as_bytes())
        {
            return Some(pid);
        }
    }
    None
}

/// Runs the bench pipeline in processes mode, kills node `id` with SIGKILL
/// once commands flow, and checks what the record says: the run went on,
/// the restarted node is counted, and only the frames of the restart are
/// missing from the trajectory (which a restarted sink continues).
fn kill_and_check(id: &str) {
    let _one = paced();
    let s = Scratch::new(&format!("kill-{id}"));
    let child = common::bench_processes(&s.0, "8.0", &["sink.out=\"out\""]);
    let me = child.pid();
    let rows = || {
        std::fs::read_to_string(s.path("out/trajectory.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    // Wait for commands (an event, not a fixed sleep), then kill our own node.
    let t0 = Instant::now();
    while rows() < 30 {
        assert!(t0.elapsed() < Duration::from_secs(60), "no commands came");
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = node_pid(me, id).unwrap_or_else(|| panic!("no node {id:?} under {me}"));
    // SAFETY: kill(2) on a child of the run this test started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let out = child.wait(common::TIMEOUT);
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{so}\n{se}");
    assert!(so.contains("(1 restarts)"), "no restart reported:\n{so}");
    let t = s.path("out/trajectory.csv");
    let restart = col(&t, "restart");
    let emit = col(&t, "emit_frame");
    assert!(restart.contains(&0.0), "no rows before the kill");
    assert!(
        restart
            .iter()
            .any(|r| *r == if id == "sink" { 1.0 } else { 0.0 }),
        "no rows after the kill"
    );
    // Frames in order, and one gap at most as long as a restart (the
    // supervisor's first back-off plus the node's start: about a second).
    assert!(emit.windows(2).all(|w| w[1] > w[0]), "frames out of order");
    let gaps: Vec<f64> = emit
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|g| *g > 1.0)
        .collect();
    let lost: f64 = gaps.iter().map(|g| g - 1.0).sum();
    println!(
        "{id}: {} rows, frames lost {lost} in gaps {gaps:?}\n{so}",
        emit.len()
    );
    // Measured: 10-11 frames (one gap) for the sink and for detect.
    assert!(
        lost <= 25.0,
        "{id}: {lost} frames lost, more than a restart"
    );
    // 8 s at 30 fps: everything but the restart's frames is there.
    assert!(
        emit.len() as f64 >= 240.0 - 25.0 - 2.0,
        "{} rows",
        emit.len()
    );
}

#[test]
fn a_killed_detect_node_is_restarted_and_commands_continue() {
    kill_and_check("detect");
}

#[test]
fn a_killed_sink_is_restarted_and_continues_the_record() {
    kill_and_check("sink");
}

/// The single-thread floor calls the very stages the engine runs: on a
/// lossless pipeline it must produce the engine's trajectory exactly.
#[test]
fn the_single_thread_floor_computes_what_the_engine_computes() {
    use mimic::engine::runtime::{run_threads, RunOptions};
    use mimic::engine::{sequential::run_sequential, Override};
    let s = Scratch::new("floor");
    let clip = demo(&s, Motion::Wave, 2.0);
    let load = |out: &str| {
        let sets: Vec<Override> = [
            format!("source.path={:?}", clip.display().to_string()),
            format!("sink.out={:?}", s.path(out).display().to_string()),
        ]
        .iter()
        .map(|o| o.parse().unwrap())
        .collect();
        mimic::stages::registry::load_file(Path::new(&lossless()), &sets).unwrap()
    };
    let (floor_nodes, floor_sink) =
        run_sequential(&load("floor"), &RunOptions::new("floor-a")).unwrap();
    let (engine_nodes, _) = run_threads(&load("engine"), &RunOptions::new("floor-b")).unwrap();
    let a = rows(&s.path("floor/trajectory.csv"));
    let b = rows(&s.path("engine/trajectory.csv"));
    assert_eq!(
        a.len(),
        57,
        "every frame after the smoother's lag has a command"
    );
    assert_eq!(a, b, "floor and engine differ");
    // Per-node counts agree too: the floor reports like the engine.
    let counts = |n: &[mimic::engine::runtime::NodeReport]| {
        n.iter()
            .map(|r| (r.id.clone(), r.received, r.sent))
            .collect::<Vec<_>>()
    };
    assert_eq!(counts(&floor_nodes), counts(&engine_nodes));
    assert!(floor_sink.as_ref().is_some_and(|o| o
        .downcast_ref::<mimic::stages::command::node::LiveOutcome>()
        .is_some()));
}

/// A node that keeps dying is restarted with a growing back-off, up to the
/// supervisor's limit (5 restarts), and then the run fails, naming it.
#[test]
fn a_node_that_keeps_dying_is_given_up_after_five_restarts() {
    let s = Scratch::new("giveup");
    let child = common::bench_processes(&s.0, "120.0", &[]);
    let me = child.pid();
    let mut killed = Vec::new();
    let t0 = Instant::now();
    // Kill each incarnation of the node as soon as it is there.
    while killed.len() < 6 && t0.elapsed() < Duration::from_secs(90) {
        if let Some(pid) = node_pid(me, "outliers") {
            if !killed.contains(&pid) {
                // SAFETY: kill(2) on a child of the run this test started.
                unsafe { libc::kill(pid, libc::SIGKILL) };
                killed.push(pid);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(killed.len(), 6, "incarnations killed: {killed:?}");
    let out = child.wait(common::TIMEOUT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("node \"outliers\": failed 6 times") && err.contains("giving up"),
        "{err}"
    );
}

/// `mirror --arm FILE` plans, solves and commands for that arm: the map
/// fills its workspace, the IK solves its links, the pulses use its servo
/// calibration (before, the arm was three settings that could disagree).
#[test]
fn mirror_arm_is_the_arm_of_map_ik_and_serial() {
    use mimic::arm::kinematics::{Joints, TwoLink};
    use mimic::arm::Arm;
    let s = Scratch::new("mirror-arm");
    let clip = demo(&s, Motion::Circle, 2.0);
    let base = Arm::default_arm();
    let odd = Arm {
        name: "odd".into(),
        kin: TwoLink::new(0.16, 0.11, base.kin.shoulder, base.kin.elbow).unwrap(),
        shoulder_servo: mimic::arm::servo::ServoCalibration {
            us_per_deg: 10.0,
            ..base.shoulder_servo
        },
        elbow_servo: mimic::arm::servo::ServoCalibration {
            direction: -1,
            ..base.elbow_servo
        },
        ..base.clone()
    };
    let file = s.path("odd.toml");
    std::fs::write(&file, odd.to_toml()).unwrap();
    let odd = Arm::load(&file).unwrap();
    let o = mimic(
        &s.0,
        &[
            "mirror",
            "--source",
            &clip.display().to_string(),
            "--arm",
            &file.display().to_string(),
            "--out",
            "live",
            "--detector",
            "skin",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let t = s.path("live/trajectory.csv");
    let (sx, sy) = (col(&t, "smooth_x_px"), col(&t, "smooth_y_px"));
    let (ax, ay) = (col(&t, "arm_x_m"), col(&t, "arm_y_m"));
    let (t1, t2) = (col(&t, "theta1_deg"), col(&t, "theta2_deg"));
    let (p1, p2) = (col(&t, "pulse1_us"), col(&t, "pulse2_us"));
    let ws = mimic::stages::workspace::Workspace::new(&odd.kin).unwrap();
    let map = mimic::stages::workspace::frame_map(640, 480, &ws).unwrap();
    let mut checked = 0;
    for i in 0..t1.len() {
        if !(t1[i].is_finite() && sx[i].is_finite()) {
            continue;
        }
        // The map is the odd arm's (points clamped into the frame first).
        let a = map.apply([sx[i].clamp(0.0, 639.0), sy[i].clamp(0.0, 479.0)]);
        let j = Joints::from_deg(t1[i], t2[i]);
        let fk = odd.kin.fk(j);
        let pulses = odd.pulses_us(j).unwrap();
        assert!(
            (a[0] - ax[i]).abs() < 1e-6 && (a[1] - ay[i]).abs() < 1e-6,
            "row {i}: map {a:?} vs arm point ({}, {})",
            ax[i],
            ay[i]
        );
        // The speed limiter may hold the joints back from the target; where
        // it does not, the odd arm's forward kinematics reach the point.
        if (fk[0] - ax[i]).hypot(fk[1] - ay[i]) < 1e-6 {
            checked += 1;
        }
        assert_eq!(
            [pulses[0] as f64, pulses[1] as f64],
            [p1[i], p2[i]],
            "row {i}: the pulses are the odd arm's calibration"
        );
    }
    assert!(
        checked > t1.len() / 2,
        "IK on the odd arm in {checked} of {} rows",
        t1.len()
    );
    // The default arm would give other pulses for the same angles.
    let j = Joints::from_deg(t1[5], t2[5]);
    assert_ne!(base.pulses_us(j).unwrap(), odd.pulses_us(j).unwrap());
}
