//! `ufo/voxelise/*`, `ufo/sparse_conv/*`, `ufo/unet2d/*`, `ufo/forward/*`, `ufo/train_step/*`
//! and `ufo/seg2d/*`: the sparse engine, the dense 2D U-Net alone, the fusion network's forward
//! pass and one Adam step of batch 8, on real OS1-64 scans of the default world (voxelised at
//! each preset); the image segmentation network's forward and backward of a training batch and
//! its forward of one image, on the engine and on burn's own ops (its reference); inputs from
//! a fixed seed, the pool pinned to 2 threads so figures mean "2 cores".
//!
//! `ufo/conv3x3/*`: one 3x3 convolution of the U-Net on the direct kernel and as Winograd's
//! F(2x2, 3x3), elements = the direct FLOPs.
//!
//! `ufo/unet2d/*` report elements = FLOPs (read "Gelem/s" as GFLOP/s).
//!
//! `ufo/sparse_conv/*` report elements = FLOPs (read "Gelem/s" as GFLOP/s): the custom
//! gather-GEMM-scatter op, the same op composed from burn primitives, and a dense matmul of the
//! same FLOP count for reference.

use std::sync::Arc;

use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use parry3d::math::{Pose, Rot3, Vector};
use sim::UNKNOWN_LABEL;
use sim::scenario::spec::PipelinePreset;
use sim::sensor::lidar::scan::cast_scan;
use sim::{LidarModel, Scenario, World};
use ufo::nn::engine::layers::pad_tensor;
use ufo::nn::fusion::{FusionNet, Geometry, NetConfig, Unet2d, Variant};
use ufo::nn::sparse::{ActiveSet, Rulebook, sparse_conv, sparse_conv_composed};
use ufo::train::{TrainConfig, TrainSample, new_training, train_step};
use ufo::voxel::{Augment, FeatureMap, ScanInput, voxelise};

/// A scan with its returns' (x, y) and exact classes.
type LabelledScan = (ScanInput, Vec<(f32, f32, u8)>);

/// Real scans at `n` points of the first road (every 8th centreline point), with their exact
/// point classes.
fn scans(n: usize) -> Vec<LabelledScan> {
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let model = LidarModel::from_spec(&scenario.spec.sensors.lidar, scenario.spec.drive.frame_rate_hz);
    let line = &world.roads[0].centreline;
    (0..n)
        .map(|k| {
            let (a, b) = (line[(8 * k) % line.len()], line[(8 * k + 1) % line.len()]);
            let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
            let z = world.height_at_clamped(a[0], a[1]) + model.base_from_lidar.translation.z;
            let pose = Pose::from_parts(Vector::new(a[0], a[1], z), Rot3::from_rotation_z(yaw));
            scan_at(&world, &model, pose)
        })
        .collect()
}

fn scan_at(world: &World, model: &LidarModel, pose: Pose) -> LabelledScan {
    let s = cast_scan(world, model, &|_| pose, 0.0, 1);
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
    let mut classes = Vec::new();
    for p in s.returns() {
        let v = p.position();
        input.points.push([v.x, v.y, v.z]);
        input.pixel.push(((input.points.len() * 31) % 4000) as u32);
        classes.push((v.x, v.y, p.class));
    }
    (input, classes)
}

/// Training samples at a preset: the scans, each cell labelled with the exact class of its
/// last return (the shape of pseudo-labels: cells without returns unknown), uncertainty 0.1.
fn samples(scans: &[LabelledScan], cfg: &NetConfig) -> Vec<TrainSample> {
    let grid = cfg.voxel.grid;
    scans
        .iter()
        .map(|(scan, classes)| {
            let mut labels = vec![UNKNOWN_LABEL; grid.len()];
            for &(x, y, class) in classes {
                if let Some((r, c)) = grid.cell_of(x, y) {
                    labels[r * grid.cols() + c] = class;
                }
            }
            TrainSample {
                scan: scan.clone(),
                labels,
                uncertainty: vec![0.1; grid.len()],
            }
        })
        .collect()
}

// The harness's allocator (see `bench::allocator`): what `ufo-bench` itself runs with.
#[global_allocator]
static ALLOCATOR: bench::allocator::MiMalloc = bench::allocator::MiMalloc;

fn network(c: &mut Criterion) {
    bench::allocator::tune();
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let batch = scans(8);
    let input = batch[0].0.clone();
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
    // Batch 8 (the paper's): the same scan repeated would share rulebook rows; 8 real scans.
    for (name, preset) in [("ci", PipelinePreset::Ci), ("lean", PipelinePreset::Lean)] {
        let cfg = NetConfig::preset(preset, 32, Variant::Ufo);
        let model = FusionNet::new(&cfg, &device);
        group.throughput(Throughput::Elements(8));
        group.bench_function(format!("{name}_b8"), |b| {
            b.iter(|| {
                let scans: Vec<_> = batch.iter().map(|(s, _)| (s, Augment::default())).collect();
                let v = voxelise(&cfg.voxel, &scans);
                let g = Geometry::new(&v, &cfg.voxel);
                let pred = model.predict(&v, &g);
                assert_eq!(pred.len(), 8 * cfg.voxel.grid.len());
                pred
            })
        });
    }
    group.finish();

    // The 2D U-Net alone at inference (BatchNorm folded), batch 1, on the preset's BEV size.
    let mut group = c.benchmark_group("ufo/unet2d");
    group.sample_size(10);
    for (name, preset) in [
        ("ci", PipelinePreset::Ci),
        ("lean", PipelinePreset::Lean),
        ("paper", PipelinePreset::Paper),
    ] {
        let cfg = NetConfig::preset(preset, 32, Variant::Ufo);
        let [h, w, _] = cfg.voxel.dims();
        let unet = Unet2d::new(cfg.unet2d, &device);
        let x = pad_tensor(Tensor::<4>::random(
            [1, cfg.unet2d[0], h, w],
            Distribution::Normal(0.0, 1.0),
            &device,
        ));
        group.throughput(Throughput::Elements(Unet2d::flops(cfg.unet2d, h, w)));
        group.bench_function(name, |b| {
            b.iter(|| {
                let y = unet.forward(x.clone());
                assert_eq!(y.dims(), [1, 10, h, w]);
                y.into_data()
            })
        });
    }
    group.finish();

    // One Adam step of batch 8: batch preparation (voxels, rulebooks, labels), forward,
    // Eq. 5, backward, optimiser. The network keeps training across iterations.
    let mut group = c.benchmark_group("ufo/train_step");
    for (name, preset, samples_n) in [
        ("ci_b8", PipelinePreset::Ci, 20),
        ("lean_b8", PipelinePreset::Lean, 10),
        ("paper_b8", PipelinePreset::Paper, 10),
    ] {
        group.sample_size(samples_n);
        let net = NetConfig::preset(preset, 32, Variant::Ufo);
        let train = samples(&batch, &net);
        let cfg = TrainConfig {
            augment: true,
            batch: 8,
            ..TrainConfig::fast(1000)
        };
        let (model, mut optim) = new_training(&net, &cfg);
        let mut model = Some(model);
        let mut step = 0;
        group.throughput(Throughput::Elements(8));
        group.bench_function(name, |b| {
            b.iter(|| {
                let (next, loss, frames) =
                    train_step(model.take().expect("model"), &mut optim, &net, &cfg, &train, step);
                assert!(loss.is_finite() && frames == 8, "loss {loss}, {frames} frames");
                model = Some(next);
                step += 1;
                loss
            })
        });
    }
    group.finish();
}

/// The segmentation network's logits, on burn's own ops with `reference`, else on the engine.
fn seg_logits(model: &ufo::nn::seg2d::SegNet, x: Tensor<4>, reference: bool) -> Tensor<4> {
    if reference {
        model.forward_reference(x).0
    } else {
        model.forward(x).0
    }
}

/// `ufo/seg2d/*`: the segmentation network at the lean input (320 x 200), on the engine and on
/// burn's own ops: the forward and backward of a training batch of 4 (batch statistics, a loss
/// on the logits) and the forward of one image at inference.
fn segmentation(c: &mut Criterion) {
    use ufo::nn::seg2d::{SegNet, SegTrainConfig};
    bench::allocator::tune();
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let cfg = SegTrainConfig::lean();
    let (w, h) = (cfg.width, cfg.height);
    let mut group = c.benchmark_group("ufo/seg2d");
    group.sample_size(10);
    let device = Device::flex().autodiff();
    let model = ufo::nn::seeded(&device, 1, || SegNet::new(&device));
    let (x, r) = ufo::nn::with_seeded_rng(&device, 2, || {
        (
            Tensor::<4>::random([cfg.batch, 3, h, w], Distribution::Uniform(0.0, 1.0), &device),
            Tensor::<4>::random([cfg.batch, 10, h / 4, w / 4], Distribution::Normal(0.0, 1.0), &device),
        )
    });
    for (name, reference) in [("train_b4", false), ("train_b4_burn", true)] {
        group.bench_function(name, |b| {
            b.iter(|| (seg_logits(&model, x.clone(), reference) * r.clone()).sum().backward())
        });
    }
    let flex = Device::flex();
    let model = model.valid();
    let x = ufo::nn::with_seeded_rng(&flex, 3, || {
        Tensor::<4>::random([1, 3, h, w], Distribution::Uniform(0.0, 1.0), &flex)
    });
    for (name, reference) in [("infer", false), ("infer_burn", true)] {
        group.bench_function(name, |b| {
            b.iter(|| seg_logits(&model, x.clone(), reference).into_data())
        });
    }
    group.finish();
}

/// `ufo/conv3x3/*`: one 3x3 stride-1 convolution of the fusion network's 2D U-Net (ci preset,
/// a training batch of 2), its forward (with the output's moments, as in training) and its
/// weight gradient, on the engine's direct kernels (the CPU's fastest: AVX-512 or AVX2) and,
/// where the CPU has AVX2, as Winograd's F(2x2, 3x3); elements = the direct FLOPs, so
/// "Gelem/s" reads as GFLOP/s of the convolution whatever the algorithm.
fn conv3x3(c: &mut Criterion) {
    use ufo::nn::engine::conv::{Epilogue, Isa, Packed, Pass, isa, taps_stride1};
    use ufo::nn::engine::plane::Plane;
    use ufo::nn::engine::winograd;
    bench::allocator::tune();
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let mut group = c.benchmark_group("ufo/conv3x3");
    group.sample_size(20);
    let value = |i: usize| ((i * 7919) % 2001) as f32 / 1000.0 - 1.0;
    for (c_in, c_out, side) in [(16, 16, 128), (40, 16, 128), (24, 24, 64), (32, 32, 32)] {
        let sg = Plane::new(2, c_in, side, side, 1);
        let og = Plane::new(2, c_out, side, side, 1);
        let x: Vec<f32> = (0..sg.len()).map(value).collect();
        let w: Vec<f32> = (0..c_out * c_in * 9).map(|i| value(i + 13) * 0.1).collect();
        let (taps, order) = taps_stride1(3, 1, 1);
        let packed = Packed::forward(&w, c_out, c_in, [3, 3], &order);
        let pass = Pass {
            src: &x,
            src_plane: sg,
            row_step: 1,
            taps: &taps,
            weights: &packed,
        };
        group.throughput(Throughput::Elements(
            (2 * 9 * c_in * c_out * og.pixels_per_channel()) as u64,
        ));
        let mut out = vec![0.0f32; og.len()];
        let name = format!("{c_in}to{c_out}_{side}x{side}_b2");
        let direct = isa();
        group.bench_function(format!("{name}_direct"), |b| {
            b.iter(|| {
                pass.run_on(direct, &mut out, og, &Epilogue::default(), true)
                    .expect("moments")
                    .len()
            })
        });
        let dout: Vec<f32> = (0..og.len()).map(|i| value(i + 7)).collect();
        group.bench_function(format!("{name}_weight_grad_direct"), |b| {
            b.iter(|| pass.weight_grad_on(direct, &dout, og).len())
        });
        if Isa::supported().contains(&Isa::Avx2) {
            let origin = winograd::origin(&pass).expect("a 3x3 stride-1 pass");
            group.bench_function(format!("{name}_winograd"), |b| {
                b.iter(|| {
                    winograd::run(&pass, origin, &mut out, og, &Epilogue::default(), true)
                        .expect("moments")
                        .len()
                })
            });
            group.bench_function(format!("{name}_weight_grad_winograd"), |b| {
                b.iter(|| winograd::weight_grad(&pass, origin, &dout, og).len())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, network, segmentation, conv3x3);
criterion_main!(benches);
