//! Each stage on its own: detection per resolution, outlier filter (batch
//! and the online sliding window, per point), spline (batch, a live-size
//! window, and the online fixed-lag smoother per point), workspace
//! scaling, inverse kinematics. Protocol encode/decode: `benches/protocol.rs`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use mimic::arm::Arm;
use mimic::stages::detect::{DetectConfig, HandDetector};
use mimic::stages::outlier::{LinkDistanceFilter, OnlineLinkFilter, Statistic};
use mimic::stages::smooth::fixed_lag::{FixedLagSmoother, SmootherConfig};
use mimic::stages::smooth::spline::{Lambda, PathSpline};
use mimic::stages::workspace::{scale_path, Workspace};
use mimic::synth::{SynthConfig, SynthRenderer};
use opencv::core::Mat;

fn path(n: usize) -> (Vec<f64>, Vec<[f64; 2]>) {
    let t: Vec<f64> = (0..n).map(|i| i as f64 / 30.0).collect();
    let p = t
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let noise = ((i * 7919) % 13) as f64 - 6.0;
            [
                320.0 + 150.0 * (6.0 * t).sin() + noise,
                240.0 + 40.0 * (3.0 * t).cos() - noise,
            ]
        })
        .collect();
    (t, p)
}

fn detection(c: &mut Criterion) {
    mimic::stages::source::file::quiet_opencv_logs();
    let mut g = c.benchmark_group("detect");
    for (w, h) in [(640, 480), (1280, 720), (1920, 1080)] {
        let r = SynthRenderer::new(SynthConfig {
            width: w,
            height: h,
            ..SynthConfig::default()
        })
        .unwrap();
        let frames: Vec<Mat> = (0..8)
            .map(|k| {
                let mut m = Mat::default();
                r.render(k, &mut m).unwrap();
                m
            })
            .collect();
        let mut det = HandDetector::new(DetectConfig::default()).unwrap();
        let mut k = 0u64;
        g.bench_function(BenchmarkId::from_parameter(format!("{w}x{h}")), |b| {
            b.iter(|| {
                k += 1;
                det.detect(&frames[(k % 8) as usize], k).unwrap()
            })
        });
    }
    g.finish();
}

fn algorithms(c: &mut Criterion) {
    let (t, p) = path(600);
    let frames: Vec<u64> = (0..600).collect();
    c.bench_function("outlier/batch_600", |b| {
        let f = LinkDistanceFilter::default();
        b.iter(|| f.reject(&frames, &p).unwrap())
    });
    c.bench_function("outlier/online_per_point", |b| {
        let mut f = OnlineLinkFilter::new(3.0, Statistic::MeanStd, 30).unwrap();
        let mut i = 0usize;
        b.iter(|| {
            i += 1;
            f.push(i as u64, p[i % p.len()])
        })
    });
    c.bench_function("spline/online_per_point", |b| {
        let mut s = FixedLagSmoother::new(SmootherConfig::default()).unwrap();
        let mut i = 0usize;
        b.iter(|| {
            i += 1;
            s.push(i as u64, i as f64 / 30.0, Some(p[i % p.len()]))
                .unwrap()
        })
    });
    let x: Vec<f64> = p.iter().map(|q| q[0]).collect();
    let y: Vec<f64> = p.iter().map(|q| q[1]).collect();
    c.bench_function("spline/batch_gcv_600", |b| {
        b.iter(|| PathSpline::fit(&t, &x, &y, Lambda::Gcv).unwrap())
    });
    c.bench_function("spline/window_30_fixed", |b| {
        b.iter(|| PathSpline::fit(&t[..30], &x[..30], &y[..30], Lambda::Fixed(1e-3)).unwrap())
    });
    let arm = Arm::default_arm();
    let ws = Workspace::new(&arm.kin).unwrap();
    c.bench_function("workspace/new", |b| {
        b.iter(|| Workspace::new(&arm.kin).unwrap())
    });
    c.bench_function("workspace/scale_path_600", |b| {
        b.iter(|| scale_path(&p, &ws, &arm.kin).unwrap())
    });
    let s = scale_path(&p, &ws, &arm.kin).unwrap();
    let targets: Vec<[f64; 2]> = p.iter().map(|&q| s.map.apply(q)).collect();
    c.bench_function("ik/per_point", |b| {
        let mut i = 0;
        let mut prev = None;
        b.iter(|| {
            i = (i + 1) % targets.len();
            let j = arm.kin.ik(targets[i], prev).unwrap();
            prev = Some(j);
            j
        })
    });
}

criterion_group!(benches, detection, algorithms);
criterion_main!(benches);
