//! Quick per-phase timings of the fusion network on one real scan (not a criterion bench: a
//! profile to see where a training step goes). `cargo run --release -p bench --example timing -- lean 8`
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use parry3d::math::{Pose, Rot3, Vector};
use sim::scenario::spec::PipelinePreset;
use sim::sensor::lidar::scan::cast_scan;
use sim::{Class, LidarModel, Scenario, World};
use ufo::nn::fusion::{FusionNet, Geometry, NetConfig, Variant};
use ufo::train::{TrainSample, loss_targets, weighted_cross_entropy};
use ufo::voxel::{Augment, FeatureMap, ScanInput, voxelise};

#[global_allocator]
static GLOBAL: bench::allocator::MiMalloc = bench::allocator::MiMalloc;

fn main() {
    bench::allocator::tune();
    let args: Vec<String> = std::env::args().collect();
    let preset = match args.get(1).map(String::as_str) {
        Some("ci") => PipelinePreset::Ci,
        Some("paper") => PipelinePreset::Paper,
        _ => PipelinePreset::Lean,
    };
    let batch: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(8);
    let _ = rayon::ThreadPoolBuilder::new().num_threads(2).build_global();
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let model = LidarModel::from_spec(&scenario.spec.sensors.lidar, scenario.spec.drive.frame_rate_hz);
    let road = &world.roads[0].centreline;
    let scans: Vec<ScanInput> = (0..batch)
        .map(|k| {
            let (a, b) = (road[k * 40], road[k * 40 + 1]);
            let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
            let z = world.height_at_clamped(a[0], a[1]) + model.base_from_lidar.translation.z;
            let pose = Pose::from_parts(Vector::new(a[0], a[1], z), Rot3::from_rotation_z(yaw));
            let s = cast_scan(&world, &model, &|_| pose, 0.0, 1);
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
        })
        .collect();
    let cfg = NetConfig::preset(preset, 32, Variant::Ufo);
    let cells = cfg.voxel.grid.len();
    let samples: Vec<TrainSample> = scans
        .iter()
        .map(|s| TrainSample {
            scan: s.clone(),
            labels: (0..cells).map(|i| (i % Class::COUNT) as u8).collect(),
            uncertainty: vec![0.2; cells],
        })
        .collect();
    // Inference forward, one frame.
    let net = FusionNet::new(&cfg, &Device::flex());
    for _ in 0..3 {
        let t = Instant::now();
        let v = voxelise(&cfg.voxel, &[(&samples[0].scan, Augment::default())]);
        let g = Geometry::new(&v, &cfg.voxel);
        let t1 = Instant::now();
        let (_, times) = net.forward_timed(&v, &g);
        println!(
            "forward b1: prepare {:.1} ms, stages {:?} ms, total {:.1} ms",
            (t1 - t).as_secs_f64() * 1e3,
            times.map(|x| (x * 10.0).round() / 10.0),
            t.elapsed().as_secs_f64() * 1e3
        );
    }
    // Training steps.
    let device = Device::flex().autodiff();
    let mut model = FusionNet::new(&cfg, &device);
    let mut optim = AdamConfig::new().init();
    let [h, w, _] = cfg.voxel.dims();
    let steps: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3);
    let _ = ufo::nn::engine::profile::take();
    for step in 0..steps {
        let t0 = Instant::now();
        let batch_idx: Vec<(usize, Augment)> = (0..batch).map(|i| (i, Augment::random(i as u64 + step))).collect();
        let (v, g, labels, unc) = ufo::train::prepare(&cfg, &samples, &batch_idx);
        let lr: Vec<&[u8]> = labels.iter().map(Vec::as_slice).collect();
        let ur: Vec<&[f32]> = unc.iter().map(Vec::as_slice).collect();
        let (tg, labelled) = loss_targets(&lr, &ur, cells, 0.5, true);
        let targets = Tensor::<4>::from_data(TensorData::new(tg, [batch, Class::COUNT, h, w]), &device);
        let t1 = Instant::now();
        let (logits, times) = model.forward_timed(&v, &g);
        let t2 = Instant::now();
        let loss = weighted_cross_entropy(logits, targets, labelled);
        let value = loss.clone().into_scalar::<f32>();
        let t3 = Instant::now();
        let grads = loss.backward();
        let t4 = Instant::now();
        let grads = GradientsParams::from_grads(grads, &model);
        model = optim.step(1e-3, model, grads);
        let t5 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        println!(
            "train b{batch} step {step}: prepare {:.0} ms, forward {:.0} ms {:?}, loss {:.0} ms, backward {:.0} ms, optim {:.0} ms; total {:.0} ms ({:.3} s/frame), loss {value:.3}",
            ms(t0, t1),
            ms(t1, t2),
            times.map(|x| x.round()),
            ms(t2, t3),
            ms(t3, t4),
            ms(t4, t5),
            ms(t0, t5),
            ms(t0, t5) / 1e3 / batch as f64
        );
        let profile = ufo::nn::engine::profile::take();
        if step + 1 == steps {
            print!("{profile}");
        }
    }
}
