//! The sparse engine against dense 3D convolution, the augmentations, the fusion network's
//! ability to learn, checkpoints and resumption.

use std::sync::Arc;

use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::module::conv3d;
use burn::tensor::ops::ConvOptions;
use sim::UNKNOWN_LABEL;
use sim::scenario::spec::PipelinePreset;
use ufo::nn::fusion::{FusionNet, Geometry, NetConfig, Variant};
use ufo::nn::sparse::{ActiveSet, Coord, Rulebook, sparse_conv, sparse_conv_composed};
use ufo::nn::{seeded, with_seeded_rng};
use ufo::train::{TrainConfig, TrainSample, cell_accuracy, load_weights, prepare, save_weights, train};
use ufo::voxel::{Augment, FeatureMap, ScanInput, voxelise};

/// A random active set in an `n^3` grid (one batch) with about `fill` of the voxels.
fn random_set(n: i32, fill: f32, seed: u64) -> ActiveSet {
    let mut s = seed;
    let mut coords = Vec::new();
    for x in 0..n {
        for y in 0..n {
            for z in 0..n {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                if ((s >> 40) as f32 / (1u64 << 24) as f32) < fill {
                    coords.push([0, x, y, z]);
                }
            }
        }
    }
    ActiveSet::new(coords)
}

fn dense(set: &ActiveSet, feats: &[f32], c: usize, n: usize) -> Vec<f32> {
    let mut d = vec![0.0f32; c * n * n * n];
    for (i, co) in set.coords.iter().enumerate() {
        for ch in 0..c {
            d[((ch * n + co[1] as usize) * n + co[2] as usize) * n + co[3] as usize] = feats[i * c + ch];
        }
    }
    d
}

fn at(d: &[f32], c: usize, n: usize, co: Coord, ch: usize) -> f32 {
    let _ = c;
    d[((ch * n + co[1] as usize) * n + co[2] as usize) * n + co[3] as usize]
}

/// Sparse conv and a dense conv3d with the same weights: outputs at the active sites and the
/// gradients of a random linear loss, within 1e-4.
fn compare_with_dense(strided: bool) {
    let device = Device::flex().autodiff();
    device.seed(3);
    let (n, c_in, c_out) = (8usize, 3usize, 4usize);
    let set = random_set(n as i32, 0.3, 11);
    let (out_set, rules, k, kernel, stride, pad) = if strided {
        let (coarse, r) = Rulebook::downsample(&set);
        (coarse, r, 8, 2, 2, 0)
    } else {
        (set.clone(), Rulebook::submanifold(&set), 27, 3, 1, 1)
    };
    let rules = Arc::new(rules);
    // Drawn under the generator's lock: a network built on another test's thread meanwhile
    // would take numbers from its stream (`ufo::nn::seeded`).
    let normal = |n: usize, std: f64| -> Vec<f32> {
        with_seeded_rng(&device, (n as u64) << 8 | (std * 16.0) as u64, || {
            Tensor::<1>::random([n], Distribution::Normal(0.0, std), &device)
                .into_data()
                .try_to_vec::<f32>()
                .expect("f32 data")
        })
    };
    let feats = normal(set.len() * c_in, 1.0);
    let w = normal(k * c_in * c_out, 0.5);
    let no = out_set.len();
    let r = normal(no * c_out, 1.0);

    // Sparse.
    let x = Tensor::<2>::from_data(TensorData::new(feats.clone(), [set.len(), c_in]), &device).require_grad();
    let wt = Tensor::<3>::from_data(TensorData::new(w.clone(), [k, c_in, c_out]), &device).require_grad();
    let y = sparse_conv(x.clone(), wt.clone(), &rules);
    let loss = (y.clone() * Tensor::<2>::from_data(TensorData::new(r.clone(), [no, c_out]), &device)).sum();
    let grads = loss.backward();
    let ys: Vec<f32> = y.into_data().try_to_vec::<f32>().expect("f32 data");
    let gx: Vec<f32> = x
        .grad(&grads)
        .expect("gradient")
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32 data");
    let gw: Vec<f32> = wt
        .grad(&grads)
        .expect("gradient")
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32 data");

    // The composed reference gives the same forward.
    let composed: Vec<f32> = sparse_conv_composed(
        Tensor::<2>::from_data(TensorData::new(feats.clone(), [set.len(), c_in]), &device),
        Tensor::<3>::from_data(TensorData::new(w.clone(), [k, c_in, c_out]), &device),
        &rules,
    )
    .into_data()
    .try_to_vec::<f32>()
    .expect("f32 data");
    for (a, b) in ys.iter().zip(&composed) {
        assert!((a - b).abs() < 1e-4, "custom op {a} vs composed {b}");
    }

    // Dense: weight [c_out, c_in, kx, ky, kz].
    let mut wd = vec![0.0f32; c_out * c_in * kernel * kernel * kernel];
    for kk in 0..k {
        let (dx, dy, dz) = if strided {
            (kk >> 2 & 1, kk >> 1 & 1, kk & 1)
        } else {
            (kk / 9, kk / 3 % 3, kk % 3)
        };
        for ci in 0..c_in {
            for co in 0..c_out {
                wd[(((co * c_in + ci) * kernel + dx) * kernel + dy) * kernel + dz] = w[(kk * c_in + ci) * c_out + co];
            }
        }
    }
    let xd = Tensor::<5>::from_data(
        TensorData::new(dense(&set, &feats, c_in, n), [1, c_in, n, n, n]),
        &device,
    )
    .require_grad();
    let wdt =
        Tensor::<5>::from_data(TensorData::new(wd, [c_out, c_in, kernel, kernel, kernel]), &device).require_grad();
    let yd = conv3d(
        xd.clone(),
        wdt.clone(),
        None,
        ConvOptions::new([stride; 3], [pad; 3], [1; 3], 1),
    );
    let m = yd.dims()[2];
    let rd = dense(&out_set, &r, c_out, m);
    let lossd = (yd.clone() * Tensor::<5>::from_data(TensorData::new(rd, [1, c_out, m, m, m]), &device)).sum();
    let gd = lossd.backward();
    let yv: Vec<f32> = yd.into_data().try_to_vec::<f32>().expect("f32 data");
    let gxd: Vec<f32> = xd
        .grad(&gd)
        .expect("gradient")
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32 data");
    let gwd: Vec<f32> = wdt
        .grad(&gd)
        .expect("gradient")
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32 data");
    for (i, co) in out_set.coords.iter().enumerate() {
        for ch in 0..c_out {
            let (a, b) = (ys[i * c_out + ch], at(&yv, c_out, m, *co, ch));
            assert!((a - b).abs() < 1e-4, "forward at {co:?}: sparse {a} dense {b}");
        }
    }
    for (i, co) in set.coords.iter().enumerate() {
        for ch in 0..c_in {
            let (a, b) = (gx[i * c_in + ch], at(&gxd, c_in, n, *co, ch));
            assert!((a - b).abs() < 1e-4, "input gradient at {co:?}: sparse {a} dense {b}");
        }
    }
    for kk in 0..k {
        let (dx, dy, dz) = if strided {
            (kk >> 2 & 1, kk >> 1 & 1, kk & 1)
        } else {
            (kk / 9, kk / 3 % 3, kk % 3)
        };
        for ci in 0..c_in {
            for co in 0..c_out {
                let a = gw[(kk * c_in + ci) * c_out + co];
                let b = gwd[(((co * c_in + ci) * kernel + dx) * kernel + dy) * kernel + dz];
                assert!(
                    (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                    "weight gradient: sparse {a} dense {b}"
                );
            }
        }
    }
}

#[test]
fn submanifold_conv_equals_dense_conv_forward_and_gradients() {
    compare_with_dense(false);
}

#[test]
fn strided_conv_equals_dense_conv_forward_and_gradients() {
    compare_with_dense(true);
}

#[test]
fn inverse_conv_restores_the_active_set() {
    let set = random_set(10, 0.2, 5);
    let (coarse, down) = Rulebook::downsample(&set);
    assert!(coarse.len() < set.len());
    let up = down.transposed();
    assert_eq!((up.n_in, up.n_out), (coarse.len(), set.len()));
    let mut hit = vec![0u32; set.len()];
    for outs in &up.outputs {
        for &o in outs {
            hit[o as usize] += 1;
        }
    }
    assert!(hit.iter().all(|&h| h == 1), "every fine voxel is produced exactly once");
    // And each is produced from its own parent.
    for (k, (ins, outs)) in up.inputs.iter().zip(&up.outputs).enumerate() {
        for (&i, &o) in ins.iter().zip(outs) {
            let (f, c) = (set.coords[o as usize], coarse.coords[i as usize]);
            assert_eq!([f[1] >> 1, f[2] >> 1, f[3] >> 1], [c[1], c[2], c[3]]);
            assert_eq!(((f[1] & 1) << 2 | (f[2] & 1) << 1 | (f[3] & 1)) as usize, k);
        }
    }
}

/// Class by region of the plane: stripes of 6 m across y, shifted per frame.
fn region_class(x: f32, y: f32, frame: usize) -> u8 {
    let stripe = ((y + 30.0 + frame as f32 * 1.5) / 6.0).floor() as i32;
    let classes = [3u8, 4, 5, 6, 7, 9];
    let c = classes[(stripe.rem_euclid(6)) as usize];
    if x > 30.0 && c == 4 { 8 } else { c }
}

/// A synthetic frame on the CI grid: ground points every 0.3 m at z = -1.6 m, points up to
/// 2 m above ground on "tree" (8) and "bush" (9) cells, image features one-hot by class except
/// that tree and grass share one (only geometry separates them); labels per occupied cell.
fn synthetic_sample(cfg: &NetConfig, frame: usize) -> TrainSample {
    let grid = cfg.voxel.grid;
    let mut scan = ScanInput {
        features: FeatureMap {
            width: 64,
            height: 64,
            channels: cfg.image_channels,
            data: Vec::new(),
        },
        ..Default::default()
    };
    let mut labels = vec![UNKNOWN_LABEL; grid.len()];
    let mut x = 0.15f32;
    while x < 51.2 {
        let mut y = -25.45f32;
        while y < 25.6 {
            let c = region_class(x, y, frame);
            let heights: &[f32] = match c {
                8 => &[-1.6, -0.6, 0.4],
                9 => &[-1.6, -1.0],
                _ => &[-1.6],
            };
            for &z in heights {
                let feature_class = if c == 8 { 4 } else { c };
                scan.pixel.push((scan.features.data.len() / cfg.image_channels) as u32);
                scan.features
                    .data
                    .extend((0..cfg.image_channels).map(|k| if k == feature_class as usize { 1.0 } else { 0.0 }));
                scan.points.push([x, y, z]);
            }
            let (r, col) = (
                ((x - grid.x_min_m) / grid.cell_size_m) as usize,
                ((y - grid.y_min_m) / grid.cell_size_m) as usize,
            );
            labels[r * grid.cols() + col] = c;
            y += 0.3;
        }
        x += 0.3;
    }
    scan.features.height = scan.features.data.len() / cfg.image_channels / 64 + 1;
    scan.features
        .data
        .resize(scan.features.width * scan.features.height * cfg.image_channels, 0.0);
    TrainSample {
        scan,
        uncertainty: vec![0.0; labels.len()],
        labels,
    }
}

/// A fresh network built under the generator's lock (`ufo::nn::seeded`): the tests of this
/// file run on parallel threads, and a network built without it would draw from the stream of
/// one being built for a determinism test.
fn built(net: &NetConfig) -> FusionNet {
    let device = Device::flex();
    seeded(&device, 0, || FusionNet::new(net, &device))
}

fn ci_net(variant: Variant) -> NetConfig {
    NetConfig::preset(PipelinePreset::Ci, 10, variant)
}

#[test]
fn augmentation_keeps_labels_aligned_with_points() {
    let cfg = ci_net(Variant::Ufo);
    let sample = synthetic_sample(&cfg, 0);
    let grid = cfg.voxel.grid;
    for seed in 0..6 {
        let aug = Augment::random(seed);
        let (labels, _) = aug.labels(&grid, &sample.labels, &sample.uncertainty);
        let (mut checked, mut ok) = (0, 0);
        for p in &sample.scan.points {
            // Points well inside a stripe and the grid (more than two cells from a class
            // boundary or the edge, where resampling by nearest cell may pick a neighbour).
            let c = region_class(p[0], p[1], 0);
            let margin = [-0.9f32, 0.9];
            let inside = p[0] > 0.9 && p[0] < 50.3 && p[1].abs() < 24.7;
            if !inside
                || margin
                    .iter()
                    .any(|&d| region_class(p[0], p[1] + d, 0) != c || region_class(p[0] + d, p[1], 0) != c)
            {
                continue;
            }
            let q = aug.apply(*p);
            let Some(v) = cfg.voxel.voxel_of(q) else { continue };
            checked += 1;
            ok += (labels[v[0] as usize * grid.cols() + v[1] as usize] == c) as usize;
        }
        assert!(checked > 1000, "augmentation {seed}: only {checked} points inside");
        assert_eq!(ok, checked, "augmentation {aug:?}: labels under augmented points");
    }
    // And the voxeliser applies the same transform: every voxel lies under an augmented point.
    let aug = Augment::random(3);
    let v = voxelise(&cfg.voxel, &[(&sample.scan, aug)]);
    let cells: std::collections::HashSet<[i32; 2]> = sample
        .scan
        .points
        .iter()
        .filter_map(|p| cfg.voxel.voxel_of(aug.apply(*p)))
        .map(|v| [v[0], v[1]])
        .collect();
    assert!(v.coords.iter().all(|c| cells.contains(&[c[1], c[2]])));
}

#[test]
fn the_network_overfits_four_frames_and_checkpoints_round_trip() {
    let net = ci_net(Variant::Ufo);
    let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
    let cfg = TrainConfig {
        augment: false,
        learning_rate: 5e-3,
        checkpoint_every: 1000,
        ..TrainConfig::tiny(120)
    };
    let (model, report) = train(&net, &cfg, &samples, &[], None, None, &mut |_| {}).expect("training");
    let first = report.losses[..4].iter().sum::<f32>() / 4.0;
    let last = report.losses[report.losses.len() - 4..].iter().sum::<f32>() / 4.0;
    let mut accuracies = Vec::new();
    for i in 0..4 {
        let (v, g, labels, _) = prepare(&net, &samples, &[(i, Augment::default())]);
        accuracies.push(cell_accuracy(&model.predict(&v, &g), &labels[0]));
    }
    eprintln!(
        "loss {first:.3} -> {last:.3}; cell accuracy per frame {accuracies:?}; {:.1} s",
        report.wall_s
    );
    assert!(accuracies.iter().all(|&a| a >= 0.95), "overfit accuracy {accuracies:?}");

    // Checkpoint round trip: identical outputs.
    let dir = std::env::temp_dir().join(format!("ufo-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("test folder");
    let path = dir.join("model.safetensors");
    save_weights(&model, &path).expect("save");
    let loaded = load_weights(built(&net), &path).expect("load");
    let (v, g, _, _) = prepare(&net, &samples, &[(1, Augment::default())]);
    let a: Vec<f32> = model.forward(&v, &g).into_data().try_to_vec::<f32>().expect("f32 data");
    let b: Vec<f32> = loaded
        .forward(&v, &g)
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32 data");
    assert_eq!(a, b, "outputs after a checkpoint round trip");
    // The same weights, the same bytes (header included), however often they are saved.
    let again = dir.join("again.safetensors");
    for _ in 0..4 {
        save_weights(&loaded, &again).expect("save again");
        assert_eq!(
            std::fs::read(&path).expect("first"),
            std::fs::read(&again).expect("again"),
            "same weights, same file"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn training_resumes_after_a_kill() {
    let net = ci_net(Variant::LidarOnly);
    let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
    let cfg = TrainConfig {
        checkpoint_every: 2,
        ..TrainConfig::tiny(6)
    };
    let dir = std::env::temp_dir().join(format!("ufo-resume-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    // "Killed" after 3 steps: the last checkpoint is at step 2.
    let (_, first) = train(&net, &cfg, &samples, &[], Some(&dir), Some(3), &mut |_| {}).expect("first run");
    assert_eq!(first.steps, 3);
    let (_, second) = train(&net, &cfg, &samples, &[], Some(&dir), None, &mut |_| {}).expect("resumed run");
    assert_eq!(second.resumed_from, 2, "resumes from the last checkpoint");
    assert_eq!(second.steps, 6, "and finishes the run");
    assert_eq!(second.losses.len(), 6);
    assert_eq!(
        &second.losses[..2],
        &first.losses[..2],
        "the checkpoint kept the losses before it"
    );
    // Weights, BatchNorm statistics and Adam's moments came back: the resumed run is the
    // uninterrupted one, bit for bit.
    let (_, whole) = train(&net, &cfg, &samples, &[], None, None, &mut |_| {}).expect("uninterrupted run");
    assert_eq!(second.losses, whole.losses, "resumed vs uninterrupted losses");
    // Another configuration on the same folder is an error that says what changed; the
    // checkpoint is left as it was.
    let other = TrainConfig {
        steps: 8,
        ..cfg.clone()
    };
    let before = std::fs::read(dir.join("state.json")).expect("state");
    let err = train(&net, &other, &samples, &[], Some(&dir), None, &mut |_| {}).expect_err("config changed");
    assert!(err.to_string().contains("train.steps: 6 -> 8"), "{err}");
    assert_eq!(
        std::fs::read(dir.join("state.json")).expect("state"),
        before,
        "not overwritten"
    );
    // So are other frames with the same configuration (a run re-made on changed recordings
    // or pseudo-labels): one label of one frame changed is enough.
    let mut changed = samples.clone();
    changed[3].labels[0] = changed[3].labels[0].wrapping_add(1) % 10;
    let err = train(&net, &cfg, &changed, &[], Some(&dir), None, &mut |_| {}).expect_err("data changed");
    assert!(err.to_string().contains("trained on other frames"), "{err}");
    let err = train(&net, &cfg, &samples, &changed[..1], Some(&dir), None, &mut |_| {}).expect_err("validation");
    assert!(err.to_string().contains("trained on other frames"), "{err}");
    assert_eq!(
        std::fs::read(dir.join("state.json")).expect("state"),
        before,
        "not overwritten"
    );
    // A state another version wrote (here a schedule this one does not know, as a schedule
    // renamed between versions leaves it) is said to be one, with what to do, and kept.
    let state = String::from_utf8(before.clone()).expect("json");
    assert!(state.contains("\"schedule\":\"constant\""), "{state}");
    let other_version = state.replace("\"schedule\":\"constant\"", "\"schedule\":\"steady\"");
    std::fs::write(dir.join("state.json"), &other_version).expect("write");
    let err = train(&net, &cfg, &samples, &[], Some(&dir), None, &mut |_| {}).expect_err("another version");
    assert!(matches!(err, ufo::train::TrainError::OtherVersion { .. }), "{err:?}");
    let message = err.to_string();
    assert!(
        message.contains("state.json")
            && message.contains("unknown variant `steady`")
            && message.contains("remove its folder"),
        "{message}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("state.json")).expect("state"),
        other_version,
        "not overwritten"
    );
    // Weights of another variant do not load into this one.
    let weights = dir.join("model.safetensors");
    let ufo = built(&ci_net(Variant::Ufo));
    assert!(load_weights(ufo, &weights).is_err(), "LiDAR-only weights into UFO");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn only_preset_configurations_load() {
    let mut net = ci_net(Variant::Ufo);
    net.check().expect("a preset");
    net.channels = 0;
    assert!(
        net.check().is_err(),
        "an edited config.json is an error, not a panic in the network"
    );
}

#[test]
fn every_variant_runs_forward_with_the_right_shape() {
    for variant in Variant::ALL {
        let net = ci_net(variant);
        let samples = vec![synthetic_sample(&net, 0)];
        let model = built(&net);
        let (v, g, _, _) = prepare(&net, &samples, &[(0, Augment::default())]);
        assert_eq!(model.forward(&v, &g).dims(), [1, 10, 128, 128], "{variant:?}");
        let _ = Geometry::new(&v, &net.voxel);
    }
}

#[test]
fn the_engine_gives_the_reference_logits_after_training() {
    // A trained network (weights and BatchNorm statistics away from their initial values) gives
    // the same logits on the engine as on burn's own ops: checkpoints predict as before.
    for variant in [Variant::Ufo, Variant::LidarOnly] {
        let net = ci_net(variant);
        let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
        let cfg = TrainConfig::tiny(4);
        let (model, _) = train(&net, &cfg, &samples, &[], None, None, &mut |_| {}).expect("train");
        let (v, g, _, _) = prepare(&net, &samples, &[(0, Augment::default()), (3, Augment::default())]);
        let a: Vec<f32> = model.forward(&v, &g).into_data().try_to_vec::<f32>().expect("f32 data");
        let b: Vec<f32> = model
            .forward_reference(&v, &g)
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 data");
        let scale = b.iter().fold(1.0f32, |m, x| m.max(x.abs()));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(
            worst <= 1e-4 * scale,
            "{variant:?}: logits differ by {worst} (scale {scale})"
        );
    }
}

#[test]
fn validation_keeps_the_best_weights_and_stops_on_a_plateau() {
    use ufo::train::{Keep, validate};
    let net = ci_net(Variant::LidarOnly);
    let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
    let held_out: Vec<TrainSample> = (4..6).map(|f| synthetic_sample(&net, f)).collect();
    // A rate high enough to stall: validations every 2 steps, stop after 2 without 1% gain.
    let cfg = TrainConfig {
        validate_every: 2,
        patience: Some(2),
        learning_rate: 2e-2,
        ..TrainConfig::tiny(60)
    };
    let mut curves = Vec::new();
    for keep in [Keep::Loss, Keep::MeanIou] {
        let cfg = TrainConfig { keep, ..cfg.clone() };
        let (model, report) = train(&net, &cfg, &samples, &held_out, None, None, &mut |_| {}).expect("train");
        assert!(!report.validation.is_empty());
        let best = report.best_step.expect("a best step");
        let kept = *report
            .validation
            .iter()
            .find(|v| v.step == best)
            .expect("best validation");
        let miou = |v: &ufo::train::Validation| v.mean_iou.expect("a validation mIoU");
        match keep {
            Keep::Loss => assert!(
                report.validation.iter().all(|v| v.loss >= kept.loss),
                "{keep:?}: the kept loss is the minimum"
            ),
            Keep::MeanIou => assert!(
                report.validation.iter().all(|v| miou(v) <= miou(&kept)),
                "{keep:?}: the kept mIoU is the maximum"
            ),
        }
        // The returned network is the kept one: its validation is the recorded one.
        let (loss, confusion) = validate(&model, &net, &cfg, &held_out);
        assert!(
            (loss - kept.loss).abs() < 1e-4 * kept.loss.max(1.0),
            "{keep:?}: {loss} vs {}",
            kept.loss
        );
        let again = confusion.mean_iou().expect("scored cells") as f32;
        assert!(
            (again - miou(&kept)).abs() < 1e-3,
            "{keep:?}: {again} vs {}",
            miou(&kept)
        );
        // Every labelled held-out cell is scored once.
        let labelled = held_out
            .iter()
            .flat_map(|s| &s.labels)
            .filter(|&&l| l != UNKNOWN_LABEL)
            .count();
        assert_eq!(confusion.total(), labelled as u64);
        if report.stopped_early {
            assert!(report.steps < 60 && report.plateaued);
        }
        curves.push(report.validation.clone());
    }
    // What is kept does not change the run: the same validations, the same stop.
    assert_eq!(curves[0], curves[1]);
}

#[test]
fn the_average_of_the_weights_is_validated_kept_and_resumed() {
    use ufo::train::validate;
    let net = ci_net(Variant::LidarOnly);
    let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
    let held_out: Vec<TrainSample> = (4..6).map(|f| synthetic_sample(&net, f)).collect();
    let cfg = |average: Option<f32>| TrainConfig {
        validate_every: 2,
        checkpoint_every: 2,
        weight_average: average,
        ..TrainConfig::tiny(8)
    };
    let run = |cfg: &TrainConfig| train(&net, cfg, &samples, &held_out, None, None, &mut |_| {}).expect("train");
    let (_, plain) = run(&cfg(None));
    // Decay 0: the average is the step's weights, and the run the plain one.
    let (_, zero) = run(&cfg(Some(0.0)));
    assert_eq!(zero.validation, plain.validation);
    assert_eq!(zero.losses, plain.losses);
    // Decay 0.9: the same steps (the average does not train), other validations; the network
    // returned is the kept average, whose validation is the recorded one.
    let averaged = cfg(Some(0.9));
    let (model, report) = run(&averaged);
    assert_eq!(report.losses, plain.losses, "the steps themselves are unchanged");
    assert_ne!(report.validation, plain.validation, "the average is what is validated");
    let kept = report
        .validation
        .iter()
        .find(|v| Some(v.step) == report.best_step)
        .expect("kept validation");
    let (loss, _) = validate(&model, &net, &averaged, &held_out);
    assert!(
        (loss - kept.loss).abs() < 1e-4 * kept.loss.max(1.0),
        "{loss} vs {}",
        kept.loss
    );
    // Killed after 3 steps (the checkpoint of step 2 holds the average) and resumed: the
    // uninterrupted run, bit for bit.
    let dir = std::env::temp_dir().join(format!("ufo-average-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    train(&net, &averaged, &samples, &held_out, Some(&dir), Some(3), &mut |_| {}).expect("first");
    assert!(dir.join("average.safetensors").exists());
    let (resumed_model, resumed) =
        train(&net, &averaged, &samples, &held_out, Some(&dir), None, &mut |_| {}).expect("resumed");
    assert_eq!(resumed.resumed_from, 2);
    assert_eq!(
        resumed.validation, report.validation,
        "resumed vs uninterrupted validations"
    );
    let (a, b) = (dir.join("a.safetensors"), dir.join("b.safetensors"));
    save_weights(&model, &a).expect("save");
    save_weights(&resumed_model, &b).expect("save");
    assert_eq!(
        std::fs::read(&a).expect("a"),
        std::fs::read(&b).expect("b"),
        "the same weights kept"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn training_and_its_validations_are_the_same_run_after_run() {
    // burn's running statistics keep one value per updating thread and average them: a
    // training step that ran on whichever pool worker picked it up (as it once did, inside
    // `rayon::join`) made the validation losses of identical runs differ.
    let net = ci_net(Variant::Ufo);
    let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
    let held_out: Vec<TrainSample> = (4..6).map(|f| synthetic_sample(&net, f)).collect();
    let cfg = TrainConfig {
        validate_every: 1,
        ..TrainConfig::tiny(12)
    };
    let runs: Vec<Vec<f32>> = (0..3)
        .map(|_| {
            let (_, report) = train(&net, &cfg, &samples, &held_out, None, None, &mut |_| {}).expect("train");
            report.validation.iter().map(|v| v.loss).collect()
        })
        .collect();
    assert_eq!(runs[0].len(), 12);
    assert_eq!(runs[0], runs[1], "validation losses of identical runs");
    assert_eq!(runs[0], runs[2], "validation losses of identical runs");
}

#[test]
fn a_training_is_the_same_on_one_thread_on_two_and_beside_another() {
    // The trainings of a run go side by side, one core each (bench's `pipeline::workers`).
    // That is sound only if a network's run does not depend on the threads it gets, nor on a
    // training beside it: burn's flex backend has one random generator for the process, and
    // its layers draw their weights lazily, at first use (`ufo::nn::seeded` builds under a lock).
    let net = ci_net(Variant::Ufo);
    let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
    let held_out: Vec<TrainSample> = (4..6).map(|f| synthetic_sample(&net, f)).collect();
    let cfg = TrainConfig {
        validate_every: 2,
        ..TrainConfig::tiny(6)
    };
    let other = TrainConfig {
        seed: cfg.seed + 1,
        ..cfg.clone()
    };
    let run = |cfg: &TrainConfig| {
        let (_, r) = train(&net, cfg, &samples, &held_out, None, None, &mut |_| {}).expect("train");
        (r.losses, r.validation.iter().map(|v| v.loss).collect::<Vec<f32>>())
    };
    let pool = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
    };
    let one = pool(1).install(|| run(&cfg));
    let two = pool(2).install(|| run(&cfg));
    let (beside, other_run) = std::thread::scope(|s| {
        let a = s.spawn(|| pool(1).install(|| run(&cfg)));
        let b = s.spawn(|| pool(1).install(|| run(&other)));
        (a.join().expect("training"), b.join().expect("training"))
    });
    assert_eq!(one.1.len(), 3);
    assert_eq!(one, two, "one thread against two");
    assert_eq!(one, beside, "alone against beside another training");
    assert_ne!(one.0, other_run.0, "another seed, another run");
}

#[test]
fn inference_is_as_good_as_training_after_a_short_run() {
    // BatchNorm's exponential running statistics (momentum 0.1, from (0, 1)) trail a network
    // trained at a high rate by tens of steps: on the CI scenario, 30 steps left inference at a
    // loss of 2.04 where training had reached 1.32. Precise statistics at the end close the gap.
    use ufo::train::validation_loss;
    let net = ci_net(Variant::LidarOnly);
    let samples: Vec<TrainSample> = (0..4).map(|f| synthetic_sample(&net, f)).collect();
    let cfg = TrainConfig {
        batch: 4,
        augment: false,
        ..TrainConfig::fast(30)
    };
    let (model, report) = train(&net, &cfg, &samples, &[], None, None, &mut |_| {}).expect("train");
    let training = report.losses[report.losses.len() - 5..].iter().sum::<f32>() / 5.0;
    let inference = validation_loss(&model, &net, &cfg, &samples);
    eprintln!("training-mode loss {training:.3}, inference on the same frames {inference:.3}");
    assert!(
        inference <= 1.1 * training,
        "inference {inference} vs training {training}"
    );
}
