//! Training of the fusion network (section III-C): Eq. 5, the uncertainty-weighted
//! cross-entropy, weight 1 / (1 + u / tau) per cell with unknown cells ignored; Adam; the
//! paper's augmentations; safetensors checkpoints written atomically, and resumption from the
//! last one.
//!
//! The data stream is a function of (seed, step): the shuffle of each epoch and the
//! augmentation of each sample are drawn from them, so a resumed run sees the same batches as
//! an uninterrupted one. Adam's moments are not checkpointed (burn 0.22's optimiser records
//! need its recorder; weights, BatchNorm statistics and the step are), so they restart from
//! zero on resume.

use std::path::{Path, PathBuf};

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::activation::log_softmax;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim::rng::mix_unincremented as mix;
use sim::{Class, UNKNOWN_LABEL};

use crate::nn::fusion::{FusionNet, Geometry, NetConfig};
use crate::voxel::{Augment, ScanInput, Voxels, voxelise};

/// One training frame: a scan with its image features, and the BEV pseudo-labels of its
/// reference frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSample {
    pub scan: ScanInput,
    pub labels: Vec<u8>,
    pub uncertainty: Vec<f32>,
}

/// Training settings; the paper's are [`TrainConfig::paper`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Adam learning rate. Paper: 3e-4.
    pub learning_rate: f64,
    /// Frames per step. Paper: 8.
    pub batch: usize,
    /// Passes over the training frames. Paper: 30.
    pub epochs: usize,
    /// Eq. 5's smoothness coefficient; the paper does not give its value: 0.5 here.
    pub tau: f32,
    /// Eq. 5 (true) or plain cross-entropy (false).
    pub uncertainty_weighted: bool,
    /// Flip, +-5 m translation, +-pi/4 rotation.
    pub augment: bool,
    pub seed: u64,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
}

impl TrainConfig {
    /// The paper's: Adam 3e-4, batch 8, 30 epochs, augmentations on.
    pub fn paper() -> TrainConfig {
        TrainConfig {
            learning_rate: 3e-4,
            batch: 8,
            epochs: 30,
            tau: 0.5,
            uncertainty_weighted: true,
            augment: true,
            seed: 7,
            checkpoint_every: 200,
        }
    }

    /// Scaled for 2 cores: batch 2, 3 epochs, a larger step (2e-3) to learn in few steps.
    pub fn lean() -> TrainConfig {
        TrainConfig {
            learning_rate: 2e-3,
            batch: 2,
            epochs: 3,
            checkpoint_every: 50,
            ..TrainConfig::paper()
        }
    }

    /// Tiny, for tests.
    pub fn ci() -> TrainConfig {
        TrainConfig {
            learning_rate: 3e-3,
            batch: 2,
            epochs: 2,
            checkpoint_every: 20,
            ..TrainConfig::paper()
        }
    }

    pub fn steps_per_epoch(&self, samples: usize) -> usize {
        samples.div_ceil(self.batch.max(1))
    }
}

/// Errors of training and checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("no training frames")]
    NoSamples,
    #[error("{path}: {message}")]
    Checkpoint { path: PathBuf, message: String },
    #[error(
        "{path}: the checkpoint was written with another configuration ({differences}); \
         remove its folder to start over, or train into another folder"
    )]
    ConfigChanged { path: PathBuf, differences: String },
}

/// The fields in which two serialisable values differ, as dotted paths (`train.epochs: 3 -> 1`).
fn differences<T: Serialize>(was: &T, now: &T) -> Vec<String> {
    fn walk(prefix: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                for (k, va) in x {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    match y.get(k) {
                        Some(vb) => walk(&p, va, vb, out),
                        None => out.push(format!("{p}: {va} -> (none)")),
                    }
                }
            }
            (serde_json::Value::Array(x), serde_json::Value::Array(y)) if x.len() == y.len() => {
                for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                    walk(&format!("{prefix}[{i}]"), va, vb, out);
                }
            }
            _ if a != b => out.push(format!("{prefix}: {a} -> {b}")),
            _ => {}
        }
    }
    let (a, b) = (serde_json::to_value(was), serde_json::to_value(now));
    let mut out = Vec::new();
    if let (Ok(a), Ok(b)) = (a, b) {
        walk("", &a, &b, &mut out);
    }
    out
}

/// What one step reports to the caller's progress display.
#[derive(Clone, Copy, Debug)]
pub struct StepReport {
    pub step: usize,
    pub total: usize,
    pub loss: f32,
    pub frames_per_s: f64,
}

/// The result of a training run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainReport {
    pub steps: usize,
    /// The step this run started from (non-zero after a resume).
    pub resumed_from: usize,
    pub losses: Vec<f32>,
    pub wall_s: f64,
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    step: usize,
    net: NetConfig,
    train: TrainConfig,
    losses: Vec<f32>,
}

/// Per cell: the Eq. 5 weight times the one-hot label, `[B, K, H, W]`, and the labelled cells.
pub fn loss_targets(
    labels: &[&[u8]],
    uncertainty: &[&[f32]],
    cells: usize,
    tau: f32,
    weighted: bool,
) -> (Vec<f32>, usize) {
    let k = Class::COUNT;
    let mut t = vec![0.0f32; labels.len() * k * cells];
    let mut count = 0;
    for (b, (l, u)) in labels.iter().zip(uncertainty).enumerate() {
        for j in 0..cells {
            let c = l[j];
            if c == UNKNOWN_LABEL || c as usize >= k {
                continue;
            }
            count += 1;
            t[(b * k + c as usize) * cells + j] = if weighted { 1.0 / (1.0 + u[j] / tau) } else { 1.0 };
        }
    }
    (t, count)
}

/// Eq. 5 averaged over labelled cells.
pub fn weighted_cross_entropy(logits: Tensor<4>, targets: Tensor<4>, labelled: usize) -> Tensor<1> {
    (log_softmax(logits, 1) * targets).sum().neg() / labelled.max(1) as f32
}

/// The batch of a step: sample indices and their augmentations.
pub fn batch_of(cfg: &TrainConfig, samples: usize, step: usize) -> Vec<(usize, Augment)> {
    let per_epoch = cfg.steps_per_epoch(samples);
    let (epoch, within) = (step / per_epoch, step % per_epoch);
    let mut order: Vec<usize> = (0..samples).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(cfg.seed, epoch as u64)));
    let b = cfg.batch.max(1);
    order[within * b..((within + 1) * b).min(samples)]
        .iter()
        .map(|&i| {
            (
                i,
                if cfg.augment {
                    Augment::random(mix(mix(cfg.seed, step as u64), i as u64 + 1))
                } else {
                    Augment::default()
                },
            )
        })
        .collect()
}

/// Voxels, geometry and (augmented) label targets of a batch.
pub fn prepare(
    net: &NetConfig,
    samples: &[TrainSample],
    batch: &[(usize, Augment)],
) -> (Voxels, Geometry, Vec<Vec<u8>>, Vec<Vec<f32>>) {
    let scans: Vec<(&ScanInput, Augment)> = batch.iter().map(|&(i, a)| (&samples[i].scan, a)).collect();
    let v = voxelise(&net.voxel, &scans);
    let g = Geometry::new(&v, &net.voxel);
    let (mut labels, mut unc) = (Vec::new(), Vec::new());
    for &(i, a) in batch {
        let (l, u) = if a == Augment::default() {
            (samples[i].labels.clone(), samples[i].uncertainty.clone())
        } else {
            a.labels(&net.voxel.grid, &samples[i].labels, &samples[i].uncertainty)
        };
        labels.push(l);
        unc.push(u);
    }
    (v, g, labels, unc)
}

/// Saves weights (safetensors) to `path`, atomically.
pub fn save_weights<M: ModuleSnapshot>(model: &M, path: &Path) -> Result<(), TrainError> {
    let err = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let mut store = SafetensorsStore::from_bytes(None);
    model.save_into(&mut store).map_err(|e| err(format!("{e:?}")))?;
    let bytes = store.get_bytes().map_err(|e| err(format!("{e:?}")))?;
    sim::fs::write_atomic(path, &bytes).map_err(|e| err(e.to_string()))
}

/// Loads weights saved by [`save_weights`] into a module of the same configuration.
pub fn load_weights<M: ModuleSnapshot>(mut model: M, path: &Path) -> Result<M, TrainError> {
    let err = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = model.load_from(&mut store).map_err(|e| err(format!("{e:?}")))?;
    if !result.missing.is_empty() || !result.unused.is_empty() || !result.errors.is_empty() {
        let missing: Vec<&str> = result.missing.iter().map(|m| m.0.as_str()).collect();
        return Err(err(format!(
            "does not fit the network: tensors missing {missing:?}, not in the network {:?}, errors {:?}",
            result.unused, result.errors
        )));
    }
    Ok(model)
}

/// Trains a network; with `checkpoints`, writes `model.safetensors` + `state.json` there every
/// `checkpoint_every` steps and at the end, and resumes from them when present (same
/// configurations). `stop_after` ends the run early after that many steps of this run (what
/// a kill does, for tests). Returns the network in evaluation mode.
pub fn train(
    net_cfg: &NetConfig,
    cfg: &TrainConfig,
    samples: &[TrainSample],
    checkpoints: Option<&Path>,
    stop_after: Option<usize>,
    on_step: &mut dyn FnMut(StepReport),
) -> Result<(FusionNet, TrainReport), TrainError> {
    if samples.is_empty() {
        return Err(TrainError::NoSamples);
    }
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let mut model = FusionNet::new(net_cfg, &device);
    let mut optim = AdamConfig::new().init();
    let total = cfg.epochs * cfg.steps_per_epoch(samples.len());
    let mut start_step = 0;
    let mut losses = Vec::new();
    if let Some(dir) = checkpoints {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::Checkpoint {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?;
        let state_path = dir.join("state.json");
        if let Ok(text) = std::fs::read_to_string(&state_path) {
            let state: CheckpointState = serde_json::from_str(&text).map_err(|e| TrainError::Checkpoint {
                path: state_path.clone(),
                message: e.to_string(),
            })?;
            let was = serde_json::json!({ "net": state.net, "train": state.train });
            let now = serde_json::json!({ "net": net_cfg, "train": cfg });
            let changed = differences(&was, &now);
            if !changed.is_empty() {
                return Err(TrainError::ConfigChanged {
                    path: state_path,
                    differences: changed.join(", "),
                });
            }
            model = load_weights(model, &dir.join("model.safetensors"))?;
            start_step = state.step;
            losses = state.losses;
        }
    }
    let began = std::time::Instant::now();
    let cells = net_cfg.voxel.grid.len();
    let [h, w, _] = net_cfg.voxel.dims();
    let save = |model: &FusionNet, step: usize, losses: &[f32]| -> Result<(), TrainError> {
        let Some(dir) = checkpoints else { return Ok(()) };
        save_weights(model, &dir.join("model.safetensors"))?;
        let state = CheckpointState {
            step,
            net: net_cfg.clone(),
            train: cfg.clone(),
            losses: losses.to_vec(),
        };
        let path = dir.join("state.json");
        sim::fs::write_atomic(&path, serde_json::to_string(&state).expect("state json").as_bytes()).map_err(|e| {
            TrainError::Checkpoint {
                path,
                message: e.to_string(),
            }
        })
    };
    let mut step = start_step;
    while step < total {
        if stop_after.is_some_and(|n| step - start_step >= n) {
            break;
        }
        let t0 = std::time::Instant::now();
        let batch = batch_of(cfg, samples.len(), step);
        let (v, g, labels, unc) = prepare(net_cfg, samples, &batch);
        let lr: Vec<&[u8]> = labels.iter().map(Vec::as_slice).collect();
        let ur: Vec<&[f32]> = unc.iter().map(Vec::as_slice).collect();
        let (t, labelled) = loss_targets(&lr, &ur, cells, cfg.tau, cfg.uncertainty_weighted);
        let targets = Tensor::<4>::from_data(TensorData::new(t, [batch.len(), Class::COUNT, h, w]), &device);
        let loss = weighted_cross_entropy(model.forward(&v, &g), targets, labelled);
        let value = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(cfg.learning_rate, model, grads);
        losses.push(value);
        step += 1;
        on_step(StepReport {
            step,
            total,
            loss: value,
            frames_per_s: batch.len() as f64 / t0.elapsed().as_secs_f64().max(1e-9),
        });
        if step % cfg.checkpoint_every.max(1) == 0 || step == total {
            save(&model, step, &losses)?;
        }
    }
    let report = TrainReport {
        steps: step,
        resumed_from: start_step,
        losses,
        wall_s: began.elapsed().as_secs_f64(),
    };
    Ok((model.valid(), report))
}

/// Cell accuracy of predictions against labels (labelled cells only).
pub fn cell_accuracy(pred: &[u8], labels: &[u8]) -> f64 {
    let (mut ok, mut n) = (0usize, 0usize);
    for (&p, &l) in pred.iter().zip(labels) {
        if l != UNKNOWN_LABEL {
            n += 1;
            ok += (p == l) as usize;
        }
    }
    ok as f64 / n.max(1) as f64
}
