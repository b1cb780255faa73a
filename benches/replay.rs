//! Replay throughput: a 1280×720 30 fps clip through all seven stages,
//! decoding included. The target is ≥ 10× real time on 2 cores.
//! `cargo bench --bench replay` prints the time per clip; the real-time
//! factor is the clip's duration divided by it (also printed below).

use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use mimic::app::replay::{replay, ReplayJob};
use mimic::synth::{write_demo, Motion, SynthConfig};

fn replay_720p(c: &mut Criterion) {
    mimic::stages::source::file::quiet_opencv_logs();
    let dir = std::env::temp_dir().join(format!("mimic-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let video = dir.join("wave720.mp4");
    let cfg = SynthConfig {
        motion: Motion::Wave,
        seconds: 4.0,
        width: 1280,
        height: 720,
        ..SynthConfig::default()
    };
    let truth = write_demo(&cfg, &video).unwrap();
    let duration = truth.len() as f64 / cfg.fps;
    let job = ReplayJob {
        video: video.clone(),
        out: dir.join("out"),
        ..ReplayJob::default()
    };
    // The whole job as `mimic replay` runs it: decode, detect, stages 3–7, files.
    let run = || replay(&job, None).unwrap();
    // One timed pass for a plain real-time factor next to criterion's statistics.
    let t = Instant::now();
    run();
    let once = t.elapsed().as_secs_f64();
    println!(
        "replay 1280x720 30 fps, {} frames: {:.3} s = {:.0} frames/s = {:.1}x real time",
        truth.len(),
        once,
        truth.len() as f64 / once,
        duration / once
    );
    let mut g = c.benchmark_group("replay");
    g.sample_size(10);
    g.bench_function("1280x720_30fps_4s_clip", |b| b.iter(run));
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, replay_720p);
criterion_main!(benches);
