//! `sim/lidar/*`: one OS1-64 scan (131,072 rays) in the forest scenario, from a pose on the
//! trail (`os1_64`: the sensor model's returns, with intensity, dropout and range noise;
//! `os1_64_hits`: the geometric hits alone, the work `bench/peers/lidar_embree.py` times Embree
//! on), beside parry's own heightfield cast on the same rays. The pool is pinned to 2 threads
//! so figures mean "2 cores".

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use parry3d::math::Pose;
use parry3d::query::Ray;
use rayon::prelude::*;
use sim::sensor::lidar::scan::{cast_hits, cast_scan};
use sim::{LidarModel, Scenario, World};

fn forest() -> (World, LidarModel, Pose) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/forest.toml");
    let scenario = Scenario::load(&path).expect("forest scenario");
    let world = World::generate(&scenario.spec.world);
    let model = LidarModel::from_spec(&scenario.spec.sensors.lidar, scenario.spec.drive.frame_rate_hz);
    // The pose of `ufo-bench scan scenarios/forest.toml` (the first road sample, nudged off
    // the grid lines, where parry's heightfield cast misses rays: see `raycast/terrain.rs`), so
    // that its `--rays` and `--hits` are this bench's rays for `bench/peers/lidar_embree.py`.
    let pose = world
        .pose_on_road(0, model.base_from_lidar.translation.z)
        .expect("the forest has a road");
    (world, model, pose)
}

fn lidar(c: &mut Criterion) {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let (world, model, pose) = forest();
    let rays: Vec<Ray> = (0..model.columns)
        .flat_map(|col| (0..model.beams).map(move |ring| (ring, col)))
        .map(|(ring, col)| Ray::new(pose.translation, pose.rotation * model.ray_dir(ring, col)))
        .collect();
    let mut group = c.benchmark_group("sim/lidar");
    group.sample_size(10);
    group.throughput(Throughput::Elements(rays.len() as u64));
    group.bench_function("os1_64", |b| {
        b.iter(|| {
            let scan = cast_scan(&world, &model, &|_| pose, 0.0, 1);
            let returns = scan.returns().count();
            assert!(returns > rays.len() / 3, "a real scan returns: {returns}");
            scan
        })
    });
    // The geometry alone, as `ufo-bench scan --hits` writes it and as Embree casts it in
    // `bench/peers/lidar_embree.py`: the same work as the peer's (no intensity, dropout or range
    // noise), so the like-for-like figure beside it.
    group.bench_function("os1_64_hits", |b| {
        b.iter(|| {
            let hits = cast_hits(&world, &model, &pose, 0.0);
            let n = hits.iter().filter(|h| h.is_some()).count();
            assert!(n > rays.len() / 3, "a real scan hits: {n}");
            hits
        })
    });
    let terrain_hits = |f: &(dyn Fn(&Ray) -> Option<f32> + Sync)| rays.par_iter().filter(|r| f(r).is_some()).count();
    group.bench_function("os1_64_terrain_fast", |b| {
        b.iter(|| {
            let hits = terrain_hits(&|r| world.cast_ray_terrain(r, model.max_range_m));
            assert!(hits > rays.len() / 3, "{hits}");
            hits
        })
    });
    group.bench_function("os1_64_terrain_parry", |b| {
        b.iter(|| {
            let hits = terrain_hits(&|r| world.cast_ray_terrain_parry(r, model.max_range_m));
            assert!(hits > rays.len() / 3, "{hits}");
            hits
        })
    });
    group.finish();
}

criterion_group!(benches, lidar);
criterion_main!(benches);
