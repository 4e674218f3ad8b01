//! `ufo/voxelise/*`, `ufo/sparse_conv/*` and `ufo/forward/*`: the sparse engine and the fusion network's forward
//! pass on one real OS1-64 scan of the default world (voxelised at each preset), inputs from a
//! fixed seed, the pool pinned to 2 threads so figures mean "2 cores".
//!
//! `ufo/sparse_conv/*` report elements = FLOPs (read "Gelem/s" as GFLOP/s): the custom
//! gather-GEMM-scatter op, the same op composed from burn primitives, and a dense matmul of the
//! same FLOP count for reference.

use std::sync::Arc;

use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use parry3d::math::{Pose, Rot3, Vector};
use sim::scenario::spec::PipelinePreset;
use sim::sensor::lidar::scan::cast_scan;
use sim::{LidarModel, Scenario, World};
use ufo::nn::fusion::{FusionNet, Geometry, NetConfig, Variant};
use ufo::nn::sparse::{ActiveSet, Rulebook, sparse_conv, sparse_conv_composed};
use ufo::voxel::{Augment, FeatureMap, ScanInput, voxelise};

fn scan() -> ScanInput {
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let model = LidarModel::from_spec(&scenario.spec.sensors.lidar, scenario.spec.drive.frame_rate_hz);
    let a = world.roads[0].centreline[0];
    let b = world.roads[0].centreline[1];
    let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
    let z = world.height_at_clamped(a[0], a[1]) + model.base_from_lidar.translation.z;
    let pose = Pose::from_parts(Vector::new(a[0], a[1], z), Rot3::from_rotation_z(yaw));
    let s = cast_scan(&world, &model, &|_| pose, 0.0, 1);
    // Image features: 32 channels at 80 x 50 from a fixed seed; every point in front maps to
    // a pixel (what the camera's field of view gives is a subset; this is the upper bound).
    let features = FeatureMap {
        width: 80,
        height: 50,
        channels: 32,
        data: (0..80 * 50 * 32).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect(),
    };
    let mut input = ScanInput {
        features,
        ..Default::default()
    };
    for p in s.returns() {
        let v = p.position();
        input.points.push([v.x, v.y, v.z]);
        input.pixel.push(((input.points.len() * 31) % 4000) as u32);
    }
    input
}

fn network(c: &mut Criterion) {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let input = scan();
    let device = Device::flex();
    device.seed(1);

    let mut group = c.benchmark_group("ufo/voxelise");
    group.sample_size(20);
    group.throughput(Throughput::Elements(input.points.len() as u64));
    for (name, preset) in [
        ("ci", PipelinePreset::Ci),
        ("lean", PipelinePreset::Lean),
        ("paper", PipelinePreset::Paper),
    ] {
        let cfg = NetConfig::preset(preset, 32, Variant::Ufo);
        group.bench_function(format!("{name}_with_rulebooks"), |b| {
            b.iter(|| {
                let v = voxelise(&cfg.voxel, &[(&input, Augment::default())]);
                assert!(v.coords.len() > 1000, "voxels");
                Geometry::new(&v, &cfg.voxel)
            })
        });
    }
    group.finish();

    let lean = NetConfig::preset(PipelinePreset::Lean, 32, Variant::Ufo);
    let v = voxelise(&lean.voxel, &[(&input, Augment::default())]);
    let set = ActiveSet::new(v.coords.clone());
    let rules = Arc::new(Rulebook::submanifold(&set));
    let mut group = c.benchmark_group("ufo/sparse_conv");
    group.sample_size(10);
    for ch in [32usize, 64] {
        let x = Tensor::<2>::random([set.len(), ch], Distribution::Normal(0.0, 1.0), &device);
        let w = Tensor::<3>::random([27, ch, ch], Distribution::Normal(0.0, 0.1), &device);
        let flops = 2 * rules.pairs() * ch * ch;
        group.throughput(Throughput::Elements(flops as u64));
        group.bench_function(format!("subm3_lean_{}voxels_c{ch}", set.len()), |b| {
            b.iter(|| {
                let y = sparse_conv(x.clone(), w.clone(), &rules);
                assert_eq!(y.dims(), [set.len(), ch]);
                y.into_data()
            })
        });
        group.bench_function(format!("subm3_lean_composed_c{ch}"), |b| {
            b.iter(|| sparse_conv_composed(x.clone(), w.clone(), &rules).into_data())
        });
        // A dense [m, ch] x [ch, ch] matmul with the same FLOPs.
        let m = rules.pairs();
        let a = Tensor::<2>::random([m, ch], Distribution::Normal(0.0, 1.0), &device);
        let bm = Tensor::<2>::random([ch, ch], Distribution::Normal(0.0, 1.0), &device);
        group.bench_function(format!("dense_matmul_same_flops_c{ch}"), |b| {
            b.iter(|| a.clone().matmul(bm.clone()).into_data())
        });
    }
    group.finish();

    let mut group = c.benchmark_group("ufo/forward");
    group.sample_size(10);
    for (name, preset) in [
        ("ci", PipelinePreset::Ci),
        ("lean", PipelinePreset::Lean),
        ("paper", PipelinePreset::Paper),
    ] {
        for variant in [Variant::Ufo, Variant::LidarOnly] {
            let cfg = NetConfig::preset(preset, 32, variant);
            let model = FusionNet::new(&cfg, &device);
            let id = if variant == Variant::Ufo {
                name.to_string()
            } else {
                format!("{name}_lidar_only")
            };
            group.throughput(Throughput::Elements(1));
            group.bench_function(id, |b| {
                b.iter(|| {
                    let v = voxelise(&cfg.voxel, &[(&input, Augment::default())]);
                    let g = Geometry::new(&v, &cfg.voxel);
                    let pred = model.predict(&v, &g);
                    assert_eq!(pred.len(), cfg.voxel.grid.len());
                    pred
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, network);
criterion_main!(benches);
