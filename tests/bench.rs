//! `mimic bench` through the binary: what it refuses, and that what it
//! reports is consistent (frame accounting, warm-up, quantile order, the
//! JSON scripts read, the figure). Timings themselves are never asserted
//! here: they belong to the benchmark's own report.

mod common;

use std::process::Output;

use common::{mimic, stderr, stdout, Scratch};
use serde_json::Value;

fn assert_refused(o: &Output, needle: &str) {
    common::assert_clear_failure(o, needle);
}

/// Runs `mimic bench` with the skin detector (the same on every machine)
/// unless `args` name detectors.
fn bench(s: &Scratch, args: &[&str]) -> Output {
    let mut all = vec!["bench"];
    all.extend_from_slice(args);
    if !args.contains(&"--detector") {
        all.extend_from_slice(&["--detector", "skin"]);
    }
    mimic(&s.0, &all)
}

#[test]
fn refuses_rates_that_are_not_positive() {
    let s = Scratch::new("bench-fps");
    for bad in ["0", "-30", "abc", "30,0", "inf"] {
        let o = bench(&s, &["--fps", bad, "--probe", "0"]);
        assert_refused(&o, "is not a frame rate");
    }
}

#[test]
fn refuses_sizes_the_source_cannot_make() {
    let s = Scratch::new("bench-size");
    let o = bench(&s, &["--size", "640x", "--probe", "0"]);
    assert_refused(&o, "expected WIDTHxHEIGHT");
    let o = bench(&s, &["--size", "8x8", "--probe", "0"]);
    assert_refused(&o, "the synthetic source cannot make it");
    let o = bench(&s, &["--size", "641x480", "--probe", "0"]);
    assert_refused(&o, "must both be even");
}

#[test]
fn refuses_cores_that_do_not_exist_or_are_not_allowed() {
    let s = Scratch::new("bench-cores");
    let o = bench(&s, &["--cores", "1000", "--probe", "0"]);
    assert_refused(&o, "core 1000 does not exist");
    let o = bench(&s, &["--cores", "0-4611686018427387904", "--probe", "0"]);
    assert_refused(&o, "beyond the 1024 cores");
    let o = bench(&s, &["--cores", "0,,1", "--probe", "0"]);
    assert_refused(&o, "bad core list");

    // A core that exists but that this process may not use: restrict the
    // child to one core, then ask for another.
    let allowed = mimic::engine::affinity::allowed_cores().unwrap().0;
    if allowed.len() < 2 {
        println!("skipped the not-allowed case: this machine lets us use one core only");
        return;
    }
    let (keep, other) = (allowed[0], allowed[1]);
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_mimic"));
    cmd.args(["bench", "--probe", "0", "--cores", &other.to_string()])
        .current_dir(&s.0);
    use std::os::unix::process::CommandExt;
    // SAFETY: only a sched_setaffinity system call between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(keep, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
            Ok(())
        });
    }
    let o = cmd.output().unwrap();
    assert_refused(&o, &format!("core {other} is not allowed"));
}

#[test]
fn refuses_a_pipeline_without_a_latency_sink() {
    let s = Scratch::new("bench-sink");
    let o = bench(&s, &["--pipeline", "builtin:replay", "--probe", "0"]);
    assert_refused(&o, "no latency-recording sink");
    assert!(
        stderr(&o).contains("stage = \"commands\""),
        "{}",
        stderr(&o)
    );
    let o = bench(&s, &["--set", "sink.latency=false", "--probe", "0"]);
    assert_refused(&o, "--set sink.latency=true");
}

#[test]
fn refuses_crossbeam_between_processes_and_missing_sources() {
    let s = Scratch::new("bench-misc");
    let o = bench(
        &s,
        &[
            "--mode",
            "processes",
            "--transport",
            "crossbeam",
            "--probe",
            "0",
        ],
    );
    assert_refused(&o, "use it with --mode threads");
    let o = bench(&s, &["--source", "nope.mp4", "--probe", "0"]);
    assert_refused(&o, "--source nope.mp4: no such file");
    let o = bench(&s, &["--source", "/dev/video99", "--probe", "0"]);
    assert_refused(&o, "--source /dev/video99: no such camera");
    let o = bench(&s, &["--seconds", "0", "--probe", "0"]);
    assert_refused(&o, "--seconds must be a positive number");
    let o = bench(&s, &["--repeat", "0", "--probe", "0"]);
    assert_refused(&o, "--repeat must be between 1 and 100");
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// The laws every run in a report obeys.
fn check_run(r: &Value, stages: &[&str]) {
    let e = &r["e2e_us"];
    let q: Vec<u64> = ["p50", "p90", "p99", "p999", "max"]
        .iter()
        .map(|k| u(&e[k]))
        .collect();
    assert!(q[0] > 0, "no latency measured: {r}");
    assert!(
        q.windows(2).all(|w| w[0] <= w[1]),
        "quantiles out of order: {q:?}"
    );
    let (fin, fout, dropped, held) = (
        u(&r["frames_in"]),
        u(&r["frames_out"]),
        u(&r["dropped"]),
        u(&r["held"]),
    );
    assert_eq!(fin, fout + dropped + held, "frame accounting: {r}");
    assert!(u(&r["dropped_measured"]) <= dropped);
    // The warm-up's frames are not in the latency statistics: without drops
    // every later frame has exactly one command (the smoother's lag is held
    // at the start, inside the warm-up).
    let measured = fin - u(&r["warmup_frames"]);
    if dropped == 0 {
        assert_eq!(u(&e["count"]), measured, "{r}");
    } else {
        assert!(u(&e["count"]) <= measured, "{r}");
    }
    let names: Vec<&str> = r["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, stages);
    for st in r["stages"].as_array().unwrap() {
        let (p50, p99, max) = (u(&st["p50_us"]), u(&st["p99_us"]), u(&st["max_us"]));
        assert!(p50 <= p99 && p99 <= max, "stage quantiles: {st}");
    }
}

const BENCH_STAGES: [&str; 7] = [
    "source", "detect", "outliers", "smooth", "map", "ik", "sink",
];

#[test]
fn threads_run_with_baselines_reports_consistent_json_and_a_figure() {
    let s = Scratch::new("bench-threads");
    let o = bench(
        &s,
        &[
            "--mode",
            "threads",
            "--fps",
            "30,60",
            "--seconds",
            "1.5",
            "--warmup",
            "0.5",
            "--probe",
            "0.1",
            "--size",
            "320x240",
            "--baseline",
            "--json",
            "out/bench.json",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("== 30 fps, skin detector, threads"), "{text}");
    assert!(text.contains("floor (one thread, no hops)"), "{text}");
    assert!(text.contains("warm-up 15 frames excluded"), "{text}");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(s.path("out/bench.json")).unwrap()).unwrap();
    assert_eq!((u(&v["width"]), u(&v["height"])), (320, 240));
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for (r, fps) in runs.iter().zip([30.0, 60.0]) {
        assert_eq!(r["fps"].as_f64(), Some(fps));
        assert_eq!(r["mode"], "threads");
        assert_eq!(u(&r["warmup_frames"]), (0.5 * fps) as u64);
        // 2 s of frames at this rate.
        assert_eq!(u(&r["frames_in"]), (2.0 * fps) as u64);
        check_run(r, &BENCH_STAGES);
        let b = r["baselines"].as_array().unwrap();
        assert_eq!(b[0]["mode"], "floor");
        assert_eq!(b[1]["transport"], "crossbeam-copy");
        for base in b {
            check_run(base, &BENCH_STAGES);
        }
        assert_eq!(b[0]["p50_ratio_to_floor"].as_f64(), Some(1.0));
        let ratio = r["p50_ratio_to_floor"].as_f64().unwrap();
        let expect = u(&r["e2e_us"]["p50"]) as f64 / u(&b[0]["e2e_us"]["p50"]) as f64;
        assert!((ratio - expect).abs() < 1e-9);
    }
    let png = image::open(s.path("out/bench.png")).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), (1600, 700));
    // The same figure as SVG, and the series drawn, beside it.
    let svg = std::fs::read_to_string(s.path("out/bench.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("budget"), "bench.svg");
    let csv = std::fs::read_to_string(s.path("out/bench.csv")).unwrap();
    assert!(csv.starts_with("panel,run,x,ms\n"), "{csv:.100}");
    for panel in [
        "e2e_by_quantile",
        "p99_per_second",
        "stage_p50",
        "stage_p99",
    ] {
        assert!(csv.contains(panel), "bench.csv has no {panel}");
    }
}

#[test]
fn processes_run_pins_each_stage_to_its_core() {
    let s = Scratch::new("bench-procs");
    let allowed = mimic::engine::affinity::allowed_cores().unwrap().0;
    let cores: Vec<usize> = allowed.iter().copied().take(2).collect();
    let list = cores
        .iter()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(",");
    let o = bench(
        &s,
        &[
            "--fps",
            "60",
            "--seconds",
            "1",
            "--warmup",
            "0.25",
            "--probe",
            "0",
            "--size",
            "320x240",
            "--cores",
            &list,
            "--json",
            "b.json",
            "--plot",
            "latency.png",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(s.path("latency.png").is_file());
    assert!(std::fs::metadata(s.path("latency.png")).unwrap().len() > 10_000);
    assert!(s.path("latency.svg").is_file() && s.path("latency.csv").is_file());
    assert!(!s.path("b.png").exists(), "--plot names the figure");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(s.path("b.json")).unwrap()).unwrap();
    let r = &v["runs"][0];
    assert_eq!(r["mode"], "processes");
    assert_eq!(r["transport"], "iceoryx2");
    check_run(r, &BENCH_STAGES);
    let got: Vec<u64> = r["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|st| u(&st["core"]))
        .collect();
    let want: Vec<u64> = (0..7)
        .map(|i| {
            mimic::engine::affinity::CoreList(cores.clone())
                .core_for(i)
                .unwrap() as u64
        })
        .collect();
    assert_eq!(got, want);
}

#[test]
fn a_video_file_is_replayed_at_the_requested_rate() {
    let s = Scratch::new("bench-file");
    let clip = s.path("clip.mp4");
    let cfg =
        mimic::stages::source::paced::SyntheticSource::config("circle", 2.0, 30.0, 320, 240, 1)
            .unwrap();
    mimic::synth::write_demo(&cfg, &clip).unwrap();
    let o = bench(
        &s,
        &["--source", "clip.mp4", "--size", "640x480", "--probe", "0"],
    );
    assert_refused(&o, "a file source cannot resize");
    let o = bench(
        &s,
        &[
            "--source",
            "clip.mp4",
            "--mode",
            "threads",
            "--fps",
            "60",
            "--seconds",
            "0.6",
            "--warmup",
            "0.2",
            "--probe",
            "0",
            "--repeat",
            "2",
            "--json",
            "b.json",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(s.path("b.json")).unwrap()).unwrap();
    assert_eq!(
        v["runs"].as_array().unwrap().len(),
        1,
        "one object per rate"
    );
    let r = &v["runs"][0];
    // Two repeats; the object itself is one of them (the median by p99).
    let reps = r["repeats"].as_array().unwrap();
    assert_eq!(reps.len(), 2);
    assert_eq!(u(&r["spread"]["runs"]), 2);
    assert!(reps.iter().any(|x| x["e2e_us"] == r["e2e_us"]));
    for x in reps {
        check_run(x, &BENCH_STAGES);
    }
    assert_eq!(r["fps"].as_f64(), Some(60.0));
    // 0.8 s of frames at 60 fps: the clip's first 1.6 s.
    let n = u(&r["frames_in"]);
    assert!((47..=49).contains(&n), "{n} frames");
    assert_eq!(u(&r["warmup_frames"]), 12);
    // (How fast they came out is timing: the benchmark's report, not a test.)
    check_run(r, &BENCH_STAGES);
}

#[test]
fn both_detectors_are_measured_one_run_each() {
    if !common::models_installed("bench --detector landmarks") {
        return;
    }
    let s = Scratch::new("bench-detectors");
    let o = bench(
        &s,
        &[
            "--mode",
            "threads",
            "--seconds",
            "1",
            "--warmup",
            "0.5",
            "--probe",
            "0",
            "--detector",
            "landmarks,skin",
            "--json",
            "out/b.json",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(s.path("out/b.json")).unwrap()).unwrap();
    let detectors: Vec<&str> = v["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["detector"].as_str().unwrap())
        .collect();
    assert_eq!(detectors, ["landmarks", "skin"]);
    assert!(stdout(&o).contains("== 30 fps, landmarks detector"));
}
