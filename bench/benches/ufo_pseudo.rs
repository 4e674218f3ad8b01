//! `ufo/pseudo/window150`: pseudo-labels of reference frames from a full window (past 50,
//! future 100), lean grid (256 x 256 at 0.2 m), 8,000 labelled points a frame (about what
//! the camera's field of view keeps of an OS1-64 scan). Inputs from a fixed seed; 2 threads.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use parry3d::math::{Pose, Rot3, Vector};
use sim::{BevGrid, UNKNOWN_LABEL};
use ufo::pseudo::aggregate::{LabelledPoints, PseudoConfig, aggregate_all};

fn pseudo(c: &mut Criterion) {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let cfg = PseudoConfig::paper(BevGrid::paper_crop(0.2));
    let frames = 151;
    let mut state = 42u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        sim::rng::unit_f32(state)
    };
    // A vehicle driving along x at 0.5 m a frame; points on the ground ahead of it.
    let poses: Vec<Pose> = (0..frames)
        .map(|k| Pose::from_parts(Vector::new(0.5 * k as f32, 0.0, 1.9), Rot3::IDENTITY))
        .collect();
    let points: Vec<LabelledPoints> = poses
        .iter()
        .map(|pose| {
            let mut lp = LabelledPoints::default();
            for _ in 0..8000 {
                let p = Vector::new(3.0 + 45.0 * next(), -15.0 + 30.0 * next(), -1.9 + 0.2 * next());
                lp.world.push(*pose * p);
                lp.class.push((next() * 10.0) as u8 % 10);
            }
            lp
        })
        .collect();
    // Reference frames whose windows are full (50 past, 100 future), one after the other on
    // one thread; then every reference frame of the sequence, in parallel on 2 threads.
    let mut group = c.benchmark_group("ufo/pseudo");
    group.sample_size(10);
    let references = 8;
    group.throughput(Throughput::Elements(references as u64));
    group.bench_function("window150", |b| {
        b.iter(|| {
            let out: Vec<_> = (50..50 + references)
                .map(|t| ufo::pseudo::aggregate::aggregate(&cfg, &points, &poses, t))
                .collect();
            assert!(
                out.iter()
                    .all(|o| o.labels.iter().filter(|&&l| l != UNKNOWN_LABEL).count() > 1000),
                "labelled cells"
            );
            out
        })
    });
    group.throughput(Throughput::Elements(frames as u64));
    group.bench_function("sequence151_parallel", |b| {
        b.iter(|| {
            let out = aggregate_all(&cfg, &points, &poses);
            assert_eq!(out.len(), frames);
            out
        })
    });
    group.finish();
}

criterion_group!(benches, pseudo);
criterion_main!(benches);
