//! `sim/world/*`: world generation. Inputs come from the embedded scenarios (fixed seeds); the
//! thread pool is pinned to 2 threads so figures mean "2 cores".

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sim::{Scenario, World};

fn generate(c: &mut Criterion) {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let mut group = c.benchmark_group("sim/world");
    group.sample_size(10);
    // The default scenario: 200 m x 200 m at 0.1 m cells (4.0 M samples).
    let spec = Scenario::embedded_default().spec.world;
    let samples = World::generate(&spec).grid.len();
    group.throughput(Throughput::Elements(samples as u64));
    group.bench_function("generate", |b| {
        b.iter(|| {
            let world = World::generate(&spec);
            assert_eq!(world.heights.len(), samples);
            assert!(
                !world.objects.is_empty() && !world.roads.is_empty(),
                "a real world has objects and roads"
            );
            world
        })
    });
    group.finish();
}

criterion_group!(benches, generate);
criterion_main!(benches);
