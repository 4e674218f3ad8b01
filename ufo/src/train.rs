//! Training of the fusion network (section III-C): Eq. 5, the uncertainty-weighted
//! cross-entropy, weight 1 / (1 + u / tau) per cell with unknown cells ignored; Adam; the
//! paper's augmentations; a learning-rate schedule; a validation loss on held-out frames with
//! early stopping and the best weights kept (in [`TrainConfig::fast`], of an exponential moving
//! average of the weights: [`TrainConfig::weight_average`]); safetensors checkpoints written
//! atomically, and resumption from the last one.
//!
//! The data stream is a function of (seed, step): the shuffle of each epoch and the
//! augmentation of each sample are drawn from them, so a resumed run sees the same batches as
//! an uninterrupted one. A checkpoint holds the weights, BatchNorm's statistics, Adam's
//! moments (`optimizer.bpk`, keyed by parameter id: the ids travel in `state.json`), the
//! average of the weights (`average.safetensors`) and the step, so a resumed run continues bit
//! for bit as the uninterrupted one would.

use std::path::{Path, PathBuf};

use burn::module::{ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Bytes;
use burn::tensor::activation::log_softmax;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim::rng::mix_unincremented as mix;
use sim::{Class, UNKNOWN_LABEL};

use crate::metrics::ConfusionMatrix;
use crate::nn::engine::layers::with_momentum_at_least;
use crate::nn::engine::profile;
use crate::nn::fusion::{FusionNet, Geometry, NetConfig, classes_of};
use crate::voxel::{Augment, ScanInput, Voxels, voxelise};

/// One training frame: a scan with its image features, and the BEV pseudo-labels of its
/// reference frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSample {
    pub scan: ScanInput,
    pub labels: Vec<u8>,
    pub uncertainty: Vec<f32>,
}

/// The learning rate over a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The peak rate throughout (the paper gives no schedule).
    Constant,
    /// Linear warm-up from 0 over `warmup_steps`, then a cosine from the peak down to
    /// `final_fraction` of it `hold_steps` before the last step, held there to the end (0:
    /// the cosine ends at the last step; absent in configurations written before it existed).
    WarmupCosine {
        warmup_steps: usize,
        final_fraction: f64,
        #[serde(default)]
        hold_steps: usize,
    },
}

impl Schedule {
    /// The rate of step `step` (0-based) of `total`.
    pub fn rate(&self, peak: f64, step: usize, total: usize) -> f64 {
        match *self {
            Schedule::Constant => peak,
            Schedule::WarmupCosine {
                warmup_steps,
                final_fraction,
                hold_steps,
            } => {
                if step < warmup_steps {
                    return peak * (step + 1) as f64 / warmup_steps as f64;
                }
                let span = total.saturating_sub(warmup_steps + hold_steps).max(1) as f64;
                let p = ((step - warmup_steps) as f64 / span).min(1.0);
                let low = peak * final_fraction;
                low + 0.5 * (peak - low) * (1.0 + (std::f64::consts::PI * p).cos())
            }
        }
    }
}

/// Frames per step of [`TrainConfig::fast`].
pub const FAST_BATCH: usize = 2;

/// The class weights' exponent of the 2-core runs ([`TrainConfig::with_class_weights`]; the
/// paper's loss is 0). With a budget of a few epochs an unweighted network predicts none of
/// the rare classes. On the default scenario (UFO, 300 steps of 2 frames, every 3rd training
/// frame, scored on every evaluation frame), seeds 7 and 1007: 33.3 and 34.0 mIoU against
/// pseudo truth, 25.2 and 24.5 against exact truth on the observed cells at 0.5; 29.5 and
/// 28.9, 21.8 and 21.6 unweighted (bush at 0 IoU); 28.3 and 20.7 at 1 (seed 7: `dynamic`
/// predicted where there is none). Overall accuracy falls by 1.5-2 points at 0.5.
pub const FAST_CLASS_WEIGHTS: f32 = 0.5;

/// Precise-BN batches of [`TrainConfig::fast`]: 32 frames, as the paper configuration's 4
/// batches of 8. Over 4 batches of 2 frames the statistics alone moved a validation by as much
/// as the validations moved from one to the next late in a run: the default run's UFO seed
/// 1007 (kept weights of step 1,060), its statistics from 4 batches at 6 different steps,
/// validation loss 1.216-1.328 and mIoU 33.3-35.7; from 16 batches, 1.233-1.266 and
/// 35.3-35.6. The batches are the last steps' own, so more of them cost nothing.
pub const FAST_PRECISE_BN_BATCHES: usize = 16;

/// The decay of [`TrainConfig::fast`]'s average of the weights (a horizon of about 100 steps).
///
/// Measured on the four-world cell of `sweeps/worlds.toml` (2026-12-24, a 2 vCPU AMD EPYC with
/// AVX-512, `ufo-bench train ... --steps 2144 --stride 3`, the same training steps bit for bit
/// with and without it): from one validation to the next in the second half of the run, the
/// validation mIoU moved by 4.5% (std of the changes, relative to its level) for LiDAR-only seed
/// 1007 and 2.3% for UFO seed 7 on the weights of the step, 2.4% and 0.8% on their average; the
/// loss by 3.7% and 2.3% against 1.6% and 1.1%. That noise is the weights' own from step to
/// step: the same validations on 100 frames instead of 40 moved by 4.0% and 1.8%, and with
/// BatchNorm's statistics from 64 batches instead of 16 by 4.2% and 2.2%. The plateau test
/// ([`plateaued`]) fits a line through 6 or 7 validations, whose rise then has a noise of about
/// 1.2 times a validation's: 2% (its limit) was one std of it, and flat networks failed it.
pub const FAST_WEIGHT_AVERAGE: f32 = 0.99;

/// The decay of [`TrainConfig::fast`]'s average for a budget of `steps`: a horizon
/// (`1 / (1 - decay)`) of 10% of the budget, at most [`FAST_WEIGHT_AVERAGE`]'s 100 steps (every
/// run of 1,000 steps or more). Over the whole of a short run an average of 100 steps would
/// reach back into its first steps: the CI sweep's 100 steps of 8 frames scored 7.0-9.4 mIoU
/// with it against the 10 of its gate.
pub fn fast_weight_average(steps: usize) -> f32 {
    (1.0 - 10.0 / steps.max(1) as f64).clamp(0.0, FAST_WEIGHT_AVERAGE as f64) as f32
}

/// Training settings; the paper's are [`TrainConfig::paper`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Adam's (peak) learning rate. Paper: 3e-4.
    pub learning_rate: f64,
    pub schedule: Schedule,
    /// Frames per step. Paper: 8.
    pub batch: usize,
    /// Optimiser steps: the budget (the paper's 30 epochs are `30 * frames / batch`).
    pub steps: usize,
    /// Eq. 5's smoothness coefficient; the paper does not give its value: 0.5 here.
    pub tau: f32,
    /// Eq. 5 (true) or plain cross-entropy (false).
    pub uncertainty_weighted: bool,
    /// A factor per class on every cell's loss (the paper's: 1 for every class; see
    /// [`TrainConfig::with_class_weights`]). Part of the objective, so the validation loss
    /// uses them too.
    #[serde(default = "unit_class_weights")]
    pub class_weights: [f32; Class::COUNT],
    /// Flip, +-5 m translation, +-pi/4 rotation.
    pub augment: bool,
    /// Initial weights, batch order and augmentations.
    pub seed: u64,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
    /// Steps between validations (0: none).
    pub validate_every: usize,
    /// Early stop after this many validations without a relative improvement of
    /// `min_improvement` of either the best validation loss or the best validation mIoU (none:
    /// run every step). The loss alone stops networks whose mIoU still climbs: on the default
    /// run one LiDAR-only seed stopped at 675 of 912 steps at 32.2 validation mIoU, its
    /// loss flat within its noise (1.16-1.27), where the seeds that went on reached 34.6-35.7.
    pub patience: Option<usize>,
    /// Whose weights the run returns: the validation of the lowest loss or of the highest
    /// mIoU. Absent in configurations written before it existed: the loss.
    #[serde(default)]
    pub keep: Keep,
    pub min_improvement: f64,
    /// No early stop before this step: in the first steps BatchNorm's running statistics
    /// (momentum 0.1) trail weights that move fast, so the validation loss (taken with
    /// them) can rise while the network learns; and under a decaying schedule a loss flat at a
    /// high rate is the noise floor of that rate, not the network's plateau.
    pub min_steps: usize,
    /// Training batches whose statistics replace BatchNorm's running ones (their plain mean)
    /// before every validation and at the end: "precise BN" (Wu and Johnson, 2021). The
    /// exponential average (momentum 0.1) trails weights that move fast by tens of steps,
    /// and inference with it is then far worse than the network is. Before a validation these
    /// are the last steps' own batches (their forward passes give the statistics at no cost:
    /// see [`bn_momentum`]); at the end of a run without validation, extra forward passes.
    pub precise_bn_batches: usize,
    /// The decay of an exponential moving average of the trainable weights (Polyak averaging:
    /// `average = decay * average + (1 - decay) * weights` after every step), which is what
    /// the validations score and what the run keeps; none: the weights of the step (the
    /// paper's). BatchNorm's statistics are those of the step's weights (precise BN). Without
    /// validations the run returns the weights of its last step either way.
    #[serde(default)]
    pub weight_average: Option<f32>,
}

impl TrainConfig {
    /// The paper's: Adam 3e-4 at a constant rate, batch 8, 30 epochs over `frames`,
    /// augmentations on; validated every epoch, no early stop. The paper does not say which
    /// weights it reports: the validation of the highest mIoU here, the score of its tables.
    pub fn paper(frames: usize) -> TrainConfig {
        let epoch = frames.div_ceil(8).max(1);
        TrainConfig {
            learning_rate: 3e-4,
            schedule: Schedule::Constant,
            batch: 8,
            steps: 30 * epoch,
            tau: 0.5,
            uncertainty_weighted: true,
            class_weights: unit_class_weights(),
            augment: true,
            seed: 7,
            checkpoint_every: epoch,
            validate_every: epoch,
            patience: None,
            keep: Keep::MeanIou,
            min_improvement: 0.01,
            min_steps: 0,
            precise_bn_batches: 4,
            weight_average: None,
        }
    }

    /// Sized for 2 cores: batch [`FAST_BATCH`] (2), a higher peak (5e-3: on the default
    /// scenario at batch 8, 145 steps reached a validation loss of 0.94 at 1e-3, 0.77 at 2e-3,
    /// 0.73 at 3e-3 and 0.67 at 5e-3) with 5% warm-up and a cosine to 5% over the first 70% of
    /// the budget, held there for the last 30% (the window of the plateau test, [`plateaued`]),
    /// `steps` steps, 20 validations, early stop after 5 without a 1% improvement of the loss
    /// or of the mIoU once 70% of the budget is spent: where the cosine has come down to its
    /// floor, and where the plateau test of [`plateaued`] looks. The validations score, and the
    /// run keeps, the average of the weights ([`fast_weight_average`]): on the default run's
    /// recordings (2026-12-24, AVX-512 EPYC) UFO 26.3 +- 0.3 and LiDAR-only 23.8 +- 1.0 mIoU on
    /// the headline exact row against 25.9 +- 0.3 and 23.7 +- 1.2 with the step's weights, all
    /// six networks flat either way; what it changes is the noise of the validations.
    ///
    /// Why the hold: a cosine that reaches its floor only at the last step anneals through the
    /// whole window of the plateau test, and annealing alone raises the validation there, so
    /// the test could not tell a network still learning from one merely cooling down; at a
    /// rate held constant, a flat window says the network has stopped learning at that rate.
    /// On the default run's pseudo-labels (2026-12-24, seed 7, `ufo-bench train --steps 1072
    /// --stride 3`, the two networks side by side, then `ufo-bench predict` on every frame of
    /// `eval_00`): LiDAR-only flattened with the hold (best validation mIoU 22.1, the line over
    /// the window +1.9%, under the test's 2%) where the cosine's had not (20.6, +2.7%), and
    /// scored 23.4 / 23.0 against 23.0 / 22.6 (pseudo / exact, observed cells); UFO stopped
    /// early and flattened with both (at 901 and 954 steps), 30.5 / 27.4 against 31.4 / 27.9:
    /// within a seed's spread either way. (From half the budget, at 56% of the peak, one
    /// of the default run's UFO seeds stopped at 495 of 912 steps with a validation loss of
    /// 0.909 against 0.817-0.819 for the two that went on, and counted as flattened.)
    ///
    /// Why batch 2 and not the paper's 8: at the same frames seen (640, default scenario, every
    /// 3rd frame, seed 7, one sitting) the validation loss reached 0.749 at batch 8 (80 steps,
    /// 106 s), 0.655-0.668 at batch 4 (160 steps, 7e-3 and 5e-3, 105-117 s) and 0.606 at batch 2
    /// (320 steps, 110 s): on 2 cores a frame costs about the same in any batch, so smaller
    /// batches buy more updates for the same time. [`TrainConfig::paper`] keeps 8.
    pub fn fast(steps: usize) -> TrainConfig {
        let steps = steps.max(1);
        TrainConfig {
            learning_rate: 5e-3,
            schedule: Schedule::WarmupCosine {
                warmup_steps: (steps / 20).max(1),
                final_fraction: 0.05,
                hold_steps: steps - plateau_window_start(steps),
            },
            batch: FAST_BATCH,
            steps,
            checkpoint_every: (steps / 10).max(1),
            validate_every: (steps / 20).max(1),
            patience: Some(5),
            min_steps: plateau_window_start(steps),
            precise_bn_batches: FAST_PRECISE_BN_BATCHES,
            weight_average: Some(fast_weight_average(steps)),
            ..TrainConfig::paper(8)
        }
    }

    /// Tiny, for tests: batch 2, a high constant rate, no validation.
    pub fn tiny(steps: usize) -> TrainConfig {
        TrainConfig {
            learning_rate: 3e-3,
            batch: 2,
            steps,
            checkpoint_every: 20,
            validate_every: 0,
            patience: None,
            ..TrainConfig::paper(8)
        }
    }

    /// With class weights (median frequency / frequency)^`power` of the labelled cells of
    /// `samples` ([`inverse_frequency_weights`]), scaled so that the mean weight of a labelled
    /// cell is 1 (the loss keeps its scale); `power` 0 gives the paper's unit weights.
    pub fn with_class_weights(self, samples: &[TrainSample], power: f32) -> TrainConfig {
        if power == 0.0 {
            return TrainConfig {
                class_weights: unit_class_weights(),
                ..self
            };
        }
        let counts = label_counts(samples.iter().map(|s| s.labels.as_slice()));
        let mut w = inverse_frequency_weights(&counts, power);
        let total: u64 = counts.iter().sum();
        let mean: f64 = counts.iter().zip(&w).map(|(&c, &w)| c as f64 * w as f64).sum::<f64>() / total.max(1) as f64;
        if mean > 0.0 {
            for x in &mut w {
                *x = (*x as f64 / mean) as f32;
            }
        }
        TrainConfig {
            class_weights: w,
            ..self
        }
    }

    pub fn steps_per_epoch(&self, samples: usize) -> usize {
        samples.div_ceil(self.batch.max(1)).max(1)
    }

    /// Passes over `samples` frames the budget makes.
    pub fn epochs(&self, samples: usize) -> f64 {
        (self.steps * self.batch) as f64 / samples.max(1) as f64
    }
}

fn unit_class_weights() -> [f32; Class::COUNT] {
    [1.0; Class::COUNT]
}

/// Cells per class in label images (`UNKNOWN_LABEL` and other out-of-range values skipped).
pub fn label_counts<'a, const K: usize>(labels: impl IntoIterator<Item = &'a [u8]>) -> [u64; K] {
    let mut counts = [0u64; K];
    for l in labels {
        for &c in l {
            if let Some(n) = counts.get_mut(c as usize) {
                *n += 1;
            }
        }
    }
    counts
}

/// Per-class weights (median frequency / frequency)^`power`, the median over the classes
/// present, clamped to [0.25, 4]; absent classes get 1. Rare classes would otherwise barely
/// move the loss, while mIoU weighs them as much as grass; weighed too much, they are
/// predicted where they are not.
pub fn inverse_frequency_weights<const K: usize>(counts: &[u64; K], power: f32) -> [f32; K] {
    let mut present: Vec<u64> = counts.iter().copied().filter(|&c| c > 0).collect();
    present.sort_unstable();
    let median = present.get(present.len() / 2).copied().unwrap_or(1) as f32;
    counts.map(|c| {
        if c == 0 {
            1.0
        } else {
            (median / c as f32).powf(power).clamp(0.25, 4.0)
        }
    })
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
    #[error(
        "{path}: the checkpoint was trained on other frames (data fingerprint {was:016x}, these \
         frames {now:016x}: the recordings, pseudo-labels or image features changed); remove its \
         folder to start over, or train into another folder"
    )]
    DataChanged { path: PathBuf, was: u64, now: u64 },
    #[error(
        "{path}: not a checkpoint this version reads ({message}): written by another version; \
         remove its folder to start over, or train into another folder"
    )]
    OtherVersion { path: PathBuf, message: String },
}

/// A fingerprint of the training and validation frames (points, pixels, image features,
/// labels, uncertainties, in order): a checkpoint resumes only on the frames it was trained on.
/// Hand-written (a SplitMix64 chain over 64-bit words): stable across Rust releases, which
/// `std`'s hasher does not promise.
pub fn data_fingerprint(samples: &[TrainSample], validation: &[TrainSample]) -> u64 {
    fn words(h: &mut u64, bytes: &[u8]) {
        *h = mix(*h, bytes.len() as u64);
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            *h = mix(*h, u64::from_le_bytes(c.try_into().expect("8 bytes")));
        }
        let mut tail = [0u8; 8];
        tail[..chunks.remainder().len()].copy_from_slice(chunks.remainder());
        *h = mix(*h, u64::from_le_bytes(tail));
    }
    let mut h = 0x5546_4f5f_6461_7461; // "UFO_data"
    for (set, frames) in [samples, validation].into_iter().enumerate() {
        h = mix(h, set as u64 + 1);
        for s in frames {
            words(&mut h, bytemuck::cast_slice(&s.scan.points));
            words(&mut h, bytemuck::cast_slice(&s.scan.pixel));
            let f = &s.scan.features;
            h = mix(mix(mix(h, f.width as u64), f.height as u64), f.channels as u64);
            words(&mut h, bytemuck::cast_slice(&f.data));
            words(&mut h, &s.labels);
            words(&mut h, bytemuck::cast_slice(&s.uncertainty));
        }
    }
    h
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
    pub learning_rate: f64,
    pub frames_per_s: f64,
    /// The last validation loss, if any yet.
    pub validation_loss: Option<f32>,
    /// The last validation mIoU (a fraction), if any yet.
    pub validation_mean_iou: Option<f32>,
}

/// One validation after `step` steps: the mean loss over the held-out frames, and the mIoU
/// of the network's classes against their labels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    pub step: usize,
    pub loss: f32,
    /// mIoU over the classes present in the held-out labels or the predictions
    /// ([`ConfusionMatrix::mean_iou`], the tables' headline), as a fraction; absent in
    /// reports written before it was recorded.
    #[serde(default)]
    pub mean_iou: Option<f32>,
}

/// Which validation's weights a run keeps ([`TrainConfig::keep`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Keep {
    /// The lowest validation loss (Eq. 5).
    #[default]
    Loss,
    /// The highest validation mIoU: the score the tables report. Eq. 5's loss is carried by
    /// the large classes, and mIoU weighs each class the same.
    MeanIou,
}

/// The result of a training run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainReport {
    /// Steps taken (fewer than the budget after an early stop).
    pub steps: usize,
    /// The step this run started from (non-zero after a resume).
    pub resumed_from: usize,
    /// Training loss per step.
    pub losses: Vec<f32>,
    pub validation: Vec<Validation>,
    /// The step whose weights were kept (the best validation by [`TrainConfig::keep`]), if
    /// validated.
    pub best_step: Option<usize>,
    pub stopped_early: bool,
    /// Whether the validation flattened ([`plateaued`]): an early stop, or a least-squares line
    /// through the validations of the last 30% of the run that gains less than 2% over them,
    /// for the loss and for the mIoU.
    pub plateaued: bool,
    pub frames_seen: usize,
    pub wall_s: f64,
    pub frames_per_s: f64,
}

/// The step from which a run of `total` steps is in its last 30%: where the plateau test of
/// [`plateaued`] looks for a gain, and where [`TrainConfig::fast`] allows an early stop.
pub fn plateau_window_start(total: usize) -> usize {
    (total as f64 * 0.7) as usize
}

/// The plateau test of [`TrainReport::plateaued`] on a validation curve of a run of `total`
/// steps: an early stop, or a [`plateau_trend`] under 2% for the loss and for the mIoU where
/// the validations have one (a network whose loss is flat within its noise while its mIoU
/// climbs is still learning).
pub fn plateaued(validation: &[Validation], total: usize, stopped_early: bool) -> bool {
    stopped_early
        || plateau_trend(validation, total)
            .is_some_and(|t| t.loss_gain < PLATEAU_GAIN && t.mean_iou_gain.is_none_or(|g| g < PLATEAU_GAIN))
}

/// Whether a run stops at `step`, `since_best` validations after its last gain: the patience
/// spent, past `min_steps`, and the line through the validations of the last 30% so far flat
/// ([`plateaued`], the rise projected over the whole window). The patience alone stops on a
/// noisy high point that the later validations do not beat by `min_improvement`, while their
/// line still rises.
pub fn stops_early(cfg: &TrainConfig, since_best: usize, step: usize, validation: &[Validation]) -> bool {
    cfg.patience.is_some_and(|p| since_best >= p) && step >= cfg.min_steps && plateaued(validation, cfg.steps, false)
}

/// The gain under which the last 30% of a run counts as flat: 2% of the validation's level.
pub const PLATEAU_GAIN: f32 = 0.02;

/// What the last 30% of a run brought, as fractions of the level at their start (positive:
/// better; the loss's gain is its fall).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trend {
    pub loss_gain: f32,
    /// Absent where a validation has no mIoU (reports written before it was recorded).
    pub mean_iou_gain: Option<f32>,
}

/// The trend of a validation curve over the last 30% of a run of `total` steps: the
/// least-squares line through the validations there (at least 3, and 4 in all), its rise from
/// the window's start to `total` relative to its value at the start. A line, not the best
/// validation against the best before: the best of several noisy validations rises with their
/// noise alone (six draws of a noise of std s have a maximum about 1.3 s above their mean), so
/// a curve flat within a 3% noise failed that test; the line's slope is unbiased.
pub fn plateau_trend(validation: &[Validation], total: usize) -> Option<Trend> {
    let cut = plateau_window_start(total);
    let window: Vec<&Validation> = validation.iter().filter(|v| v.step >= cut).collect();
    if validation.len() < 4 || window.len() < 3 {
        return None;
    }
    // Rise of the fitted line of `score` from `cut` to `total`, over its value at `cut`.
    let gain = |score: &dyn Fn(&Validation) -> f64| -> Option<f32> {
        let n = window.len() as f64;
        let (mx, my) = window
            .iter()
            .fold((0.0, 0.0), |(x, y), v| (x + v.step as f64 / n, y + score(v) / n));
        let (sxy, sxx) = window.iter().fold((0.0, 0.0), |(xy, xx), v| {
            let dx = v.step as f64 - mx;
            (xy + dx * (score(v) - my), xx + dx * dx)
        });
        if sxx <= 0.0 || !my.is_finite() {
            return None;
        }
        let slope = sxy / sxx;
        let start = my + slope * (cut as f64 - mx);
        Some((slope * (total - cut) as f64 / start.abs().max(1e-9)) as f32)
    };
    let loss_gain = gain(&|v| -(v.loss as f64))?;
    let mean_iou_gain = if validation.iter().all(|v| v.mean_iou.is_some()) {
        Some(gain(&|v| v.mean_iou.unwrap_or(0.0) as f64)?)
    } else {
        None
    };
    Some(Trend {
        loss_gain,
        mean_iou_gain,
    })
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    step: usize,
    net: NetConfig,
    train: TrainConfig,
    losses: Vec<f32>,
    validation: Vec<Validation>,
    best_step: Option<usize>,
    since_best: usize,
    /// [`data_fingerprint`] of the frames trained on (absent in checkpoints written before it
    /// existed: those are refused, as their frames are unknown).
    #[serde(default)]
    data: Option<u64>,
    /// The parameters' ids in visit order: Adam's state (`optimizer.bpk`) is keyed by them.
    param_ids: Vec<u64>,
}

/// The ids of the network's float parameters (weights and running statistics), in visit order.
fn param_ids(model: &FusionNet) -> Vec<u64> {
    struct Ids(Vec<u64>);
    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.id.val());
        }
    }
    let mut ids = Ids(Vec::new());
    model.visit(&mut ids);
    ids.0
}

/// An exponential moving average of a network's trainable parameters
/// ([`TrainConfig::weight_average`]), in their visit order; BatchNorm's running statistics are
/// not trainable and stay the network's own. Written by hand: a few lines over burn's module
/// visitor and mapper.
struct WeightAverage {
    decay: f32,
    values: Vec<Vec<f32>>,
}

impl WeightAverage {
    fn new(decay: f32) -> WeightAverage {
        WeightAverage {
            decay,
            values: Vec::new(),
        }
    }

    /// The average of a checkpoint: the trainable parameters of `model`.
    fn of(decay: f32, model: &FusionNet) -> WeightAverage {
        let mut average = WeightAverage::new(decay);
        average.update(model);
        average
    }

    /// Folds in the weights of `model` (the first call takes them as they are).
    fn update(&mut self, model: &FusionNet) {
        struct Fold<'a>(&'a mut WeightAverage, usize);
        impl ModuleVisitor for Fold<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let value = param.val();
                if !value.is_require_grad() {
                    return;
                }
                let x = value.into_data().try_into_vec::<f32>().expect("f32 parameters");
                let (values, decay) = (&mut self.0.values, self.0.decay);
                match values.get_mut(self.1) {
                    Some(v) => {
                        for (a, x) in v.iter_mut().zip(x) {
                            *a = decay * *a + (1.0 - decay) * x;
                        }
                    }
                    None => values.push(x),
                }
                self.1 += 1;
            }
        }
        model.visit(&mut Fold(self, 0));
    }

    /// `model` with the average in place of its trainable parameters (ids, running statistics
    /// and the rest kept).
    fn applied_to(&self, model: &FusionNet) -> FusionNet {
        struct Put<'a>(&'a [Vec<f32>], usize);
        impl ModuleMapper for Put<'_> {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                if !param.val().is_require_grad() {
                    return param;
                }
                let Some(values) = self.0.get(self.1) else {
                    return param;
                };
                self.1 += 1;
                param.map(|t| {
                    let (shape, device) = (t.shape(), t.device());
                    Tensor::<D>::from_data(TensorData::new(values.clone(), shape), &device).set_require_grad(true)
                })
            }
        }
        model.clone().map(&mut Put(&self.values, 0))
    }
}

/// Gives the parameters the ids they had in a checkpointed run of the same network (same
/// visit order), so that Adam's state, keyed by id, finds them again on resume.
fn with_param_ids(model: FusionNet, ids: &[u64]) -> FusionNet {
    struct Ids<'a>(&'a [u64], usize);
    impl ModuleMapper for Ids<'_> {
        fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            param.id = ParamId::from(self.0[self.1]);
            self.1 += 1;
            param
        }
    }
    model.map(&mut Ids(ids, 0))
}

/// Per cell: the Eq. 5 weight times the class weight times the one-hot label, `[B, K, H, W]`,
/// and the labelled cells.
pub fn loss_targets(
    labels: &[&[u8]],
    uncertainty: &[&[f32]],
    cells: usize,
    tau: f32,
    weighted: bool,
    class_weights: &[f32; Class::COUNT],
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
            let w = if weighted { 1.0 / (1.0 + u[j] / tau) } else { 1.0 };
            t[(b * k + c as usize) * cells + j] = w * class_weights[c as usize];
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

/// A store whose header is the same bytes for the same weights: burn's default metadata is a
/// `HashMap` of three entries, serialised in a random order; one entry has one order.
fn deterministic_store() -> SafetensorsStore {
    SafetensorsStore::from_bytes(None)
        .clear_metadata()
        .metadata("producer", "burn")
}

/// Saves weights (safetensors) to `path`, atomically.
pub fn save_weights<M: ModuleSnapshot>(model: &M, path: &Path) -> Result<(), TrainError> {
    let err = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let mut store = deterministic_store();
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

/// A fresh network on the autodiff device, seeded by `cfg.seed`, and its Adam optimiser.
pub fn new_training(net_cfg: &NetConfig, cfg: &TrainConfig) -> (FusionNet, ModuleOptimizer) {
    let device = Device::flex().autodiff();
    let model = crate::nn::seeded(&device, cfg.seed, || FusionNet::new(net_cfg, &device));
    (model, AdamConfig::new().init())
}

/// A batch ready for the network: voxels, rulebooks and Eq. 5's targets.
pub struct Batch {
    voxels: Voxels,
    geometry: Geometry,
    /// `[frames, K, H, W]` (see [`loss_targets`]).
    targets: Vec<f32>,
    /// The frames' labels, `[frames * H * W]` (for the validation's confusion matrix).
    labels: Vec<u8>,
    labelled: usize,
    frames: usize,
}

impl Batch {
    /// The batch `batch` (indices and augmentations) of `samples`.
    pub fn new(net_cfg: &NetConfig, cfg: &TrainConfig, samples: &[TrainSample], batch: &[(usize, Augment)]) -> Batch {
        let _timer = profile::Timer::new(|| "train: prepare batch".into());
        let (voxels, geometry, labels, unc) = prepare(net_cfg, samples, batch);
        let lr: Vec<&[u8]> = labels.iter().map(Vec::as_slice).collect();
        let ur: Vec<&[f32]> = unc.iter().map(Vec::as_slice).collect();
        let (targets, labelled) = loss_targets(
            &lr,
            &ur,
            net_cfg.voxel.grid.len(),
            cfg.tau,
            cfg.uncertainty_weighted,
            &cfg.class_weights,
        );
        Batch {
            voxels,
            geometry,
            targets,
            labels: labels.concat(),
            labelled,
            frames: batch.len(),
        }
    }

    /// The training batch of step `step` (see [`batch_of`]).
    pub fn of_step(net_cfg: &NetConfig, cfg: &TrainConfig, samples: &[TrainSample], step: usize) -> Batch {
        Batch::new(net_cfg, cfg, samples, &batch_of(cfg, samples.len(), step))
    }

    fn targets(&self, net_cfg: &NetConfig, device: &Device) -> Tensor<4> {
        let [h, w, _] = net_cfg.voxel.dims();
        Tensor::<4>::from_data(
            TensorData::new(self.targets.clone(), [self.frames, Class::COUNT, h, w]),
            device,
        )
    }
}

/// One optimiser step at `step` of the run (its batch, augmentations and learning rate are
/// functions of the step): prepares the batch, Eq. 5's loss, backward, Adam. Returns the
/// network, the loss before the step and the frames used.
pub fn train_step(
    model: FusionNet,
    optim: &mut ModuleOptimizer,
    net_cfg: &NetConfig,
    cfg: &TrainConfig,
    samples: &[TrainSample],
    step: usize,
) -> (FusionNet, f32, usize) {
    let batch = Batch::of_step(net_cfg, cfg, samples, step);
    step_on(model, optim, net_cfg, cfg, &batch, step)
}

/// [`train_step`] on its batch, prepared.
fn step_on(
    model: FusionNet,
    optim: &mut ModuleOptimizer,
    net_cfg: &NetConfig,
    cfg: &TrainConfig,
    batch: &Batch,
    step: usize,
) -> (FusionNet, f32, usize) {
    let _timer = profile::Timer::new(|| "train: step".into());
    let device = Device::flex().autodiff();
    let targets = batch.targets(net_cfg, &device);
    let logits = with_momentum_at_least(bn_momentum(cfg, step), || model.forward(&batch.voxels, &batch.geometry));
    let loss = weighted_cross_entropy(logits, targets, batch.labelled);
    let value = loss.clone().into_scalar::<f32>();
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    let rate = cfg.schedule.rate(cfg.learning_rate, step, cfg.steps);
    (optim.step(rate, model, grads), value, batch.frames)
}

/// BatchNorm's momentum at step `step` (at least; burn's own is 0.1): a cumulative average of
/// the first batches' statistics; and in the last `precise_bn_batches` steps before each
/// validation, a cumulative average restarted at the first of them (momentum 1, 1/2, 1/3,
/// ...), so that the validation sees the plain mean of those batches' statistics, "precise
/// BN" from the training forwards themselves (their weights differ by the last few steps).
pub fn bn_momentum(cfg: &TrainConfig, step: usize) -> f64 {
    let early = 1.0 / (step + 1) as f64;
    let every = cfg.validate_every;
    if every == 0 || cfg.precise_bn_batches == 0 {
        return early;
    }
    // The validation that follows this step, and this step's place in the window before it.
    let next = ((step / every + 1) * every).min(cfg.steps.max(1));
    let window = cfg.precise_bn_batches.min(every).max(1);
    let before = next.saturating_sub(step + 1);
    if before >= window {
        return early;
    }
    let first = next.saturating_sub(window);
    early.max(1.0 / (step + 1 - first) as f64)
}

/// Replaces BatchNorm's running statistics by the mean of `cfg.precise_bn_batches` training
/// batches' statistics under the current weights (training-mode forwards, no backward).
pub fn precise_batch_norm(
    model: &FusionNet,
    net_cfg: &NetConfig,
    cfg: &TrainConfig,
    samples: &[TrainSample],
    step: usize,
) {
    let _timer = profile::Timer::new(|| "train: precise BatchNorm".into());
    for k in 0..cfg.precise_bn_batches {
        let batch = batch_of(cfg, samples.len(), step + k);
        let (v, g, _, _) = prepare(net_cfg, samples, &batch);
        with_momentum_at_least(1.0 / (k + 1) as f64, || drop(model.forward(&v, &g)));
    }
    sync_running_statistics(model);
}

/// Folds the last pending running-statistics update into the value a checkpoint records
/// (burn keeps a forward's update aside until the next one, or until `valid()`).
fn sync_running_statistics(model: &FusionNet) {
    drop(model.clone().valid());
}

/// Mean Eq. 5 loss of the network in evaluation mode over `samples` (no augmentation), in
/// batches of `cfg.batch`.
pub fn validation_loss(model: &FusionNet, net_cfg: &NetConfig, cfg: &TrainConfig, samples: &[TrainSample]) -> f32 {
    validate(model, net_cfg, cfg, samples).0
}

/// [`validation_loss`] and the confusion matrix of the network's classes (argmax) against
/// the labels of `samples`, on their labelled cells.
pub fn validate(
    model: &FusionNet,
    net_cfg: &NetConfig,
    cfg: &TrainConfig,
    samples: &[TrainSample],
) -> (f32, ConfusionMatrix) {
    validate_on(model, net_cfg, &validation_batches(net_cfg, cfg, samples))
}

/// The held-out frames in batches of `cfg.batch`, unaugmented: prepared once per run.
fn validation_batches(net_cfg: &NetConfig, cfg: &TrainConfig, samples: &[TrainSample]) -> Vec<Batch> {
    (0..samples.len())
        .collect::<Vec<_>>()
        .chunks(cfg.batch.max(1))
        .map(|chunk| {
            let batch: Vec<(usize, Augment)> = chunk.iter().map(|&i| (i, Augment::default())).collect();
            Batch::new(net_cfg, cfg, samples, &batch)
        })
        .collect()
}

/// [`validate`] on prepared batches.
fn validate_on(model: &FusionNet, net_cfg: &NetConfig, batches: &[Batch]) -> (f32, ConfusionMatrix) {
    let _timer = profile::Timer::new(|| "train: validation".into());
    let device = Device::flex();
    let (mut sum, mut n) = (0.0f64, 0usize);
    let mut confusion = ConfusionMatrix::default();
    for b in batches {
        let logits = model.forward(&b.voxels, &b.geometry);
        confusion.add(&b.labels, &classes_of(logits.clone()));
        let loss = weighted_cross_entropy(logits, b.targets(net_cfg, &device), b.labelled).into_scalar::<f32>();
        sum += loss as f64 * b.labelled as f64;
        n += b.labelled;
    }
    ((sum / n.max(1) as f64) as f32, confusion)
}

fn weights_bytes<M: ModuleSnapshot>(model: &M) -> Result<Vec<u8>, TrainError> {
    let err = |message: String| TrainError::Checkpoint {
        path: PathBuf::from("<memory>"),
        message,
    };
    let mut store = deterministic_store();
    model.save_into(&mut store).map_err(|e| err(format!("{e:?}")))?;
    store.get_bytes().map_err(|e| err(format!("{e:?}")))
}

fn from_bytes<M: ModuleSnapshot>(mut model: M, bytes: Vec<u8>) -> Result<M, TrainError> {
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    model.load_from(&mut store).map_err(|e| TrainError::Checkpoint {
        path: PathBuf::from("<memory>"),
        message: format!("{e:?}"),
    })?;
    Ok(model)
}

/// Trains a network on `samples`, validating on `validation` (held-out frames); with
/// `checkpoints`, writes `model.safetensors`, `best.safetensors` and `state.json` there every
/// `checkpoint_every` steps and at the end, and resumes from them when present (same
/// configurations). `stop_after` ends the run early after that many steps of this run (what
/// a kill does, for tests). Returns the network with the best validation loss (the last one
/// without validation) in evaluation mode.
pub fn train(
    net_cfg: &NetConfig,
    cfg: &TrainConfig,
    samples: &[TrainSample],
    validation: &[TrainSample],
    checkpoints: Option<&Path>,
    stop_after: Option<usize>,
    on_step: &mut (dyn FnMut(StepReport) + Send),
) -> Result<(FusionNet, TrainReport), TrainError> {
    if samples.is_empty() {
        return Err(TrainError::NoSamples);
    }
    let (mut model, mut optim) = new_training(net_cfg, cfg);
    let total = cfg.steps;
    let mut start_step = 0;
    let mut losses = Vec::new();
    let mut validations: Vec<Validation> = Vec::new();
    let (mut best_step, mut since_best): (Option<usize>, usize) = (None, 0);
    let mut best: Option<Vec<u8>> = None;
    // Only validations use the average: without them it is not kept.
    let mut average = cfg
        .weight_average
        .filter(|_| cfg.validate_every > 0 && !validation.is_empty())
        .map(WeightAverage::new);
    let fingerprint = if checkpoints.is_some() {
        data_fingerprint(samples, validation)
    } else {
        0
    };
    if let Some(dir) = checkpoints {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::Checkpoint {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?;
        let state_path = dir.join("state.json");
        if let Ok(text) = std::fs::read_to_string(&state_path) {
            // The state is written atomically: one that does not parse was written by another
            // version (a schedule renamed, a field added without a default), not cut short.
            let state: CheckpointState = serde_json::from_str(&text).map_err(|e| TrainError::OtherVersion {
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
            if state.data != Some(fingerprint) {
                return Err(TrainError::DataChanged {
                    path: state_path,
                    was: state.data.unwrap_or(0),
                    now: fingerprint,
                });
            }
            model = load_weights(model, &dir.join("model.safetensors"))?;
            if state.param_ids.len() != param_ids(&model).len() {
                return Err(TrainError::Checkpoint {
                    path: state_path,
                    message: format!(
                        "param_ids: {} ids for a network of {}",
                        state.param_ids.len(),
                        param_ids(&model).len()
                    ),
                });
            }
            model = with_param_ids(model, &state.param_ids);
            let path = dir.join("optimizer.bpk");
            let bytes = std::fs::read(&path).map_err(|e| TrainError::Checkpoint {
                path: path.clone(),
                message: e.to_string(),
            })?;
            optim = optim
                .from_bytes(Bytes::from_bytes_vec(bytes))
                .map_err(|e| TrainError::Checkpoint {
                    path,
                    message: format!("{e:?}"),
                })?;
            start_step = state.step;
            losses = state.losses;
            validations = state.validation;
            (best_step, since_best) = (state.best_step, state.since_best);
            if best_step.is_some() {
                let path = dir.join("best.safetensors");
                best = Some(std::fs::read(&path).map_err(|e| TrainError::Checkpoint {
                    path,
                    message: e.to_string(),
                })?);
            }
            if let Some(a) = &mut average {
                let averaged = load_weights(model.clone(), &dir.join("average.safetensors"))?;
                *a = WeightAverage::of(a.decay, &averaged);
            }
        }
    }
    let began = std::time::Instant::now();
    let mut step = start_step;
    let mut stopped_early = stops_early(cfg, since_best, start_step, &validations);
    let mut frames_this_run = 0usize;
    let held_out = if cfg.validate_every > 0 {
        validation_batches(net_cfg, cfg, validation)
    } else {
        Vec::new()
    };
    // The whole loop is one job on one pool worker, so every step runs on the same thread:
    // burn's running statistics keep one value per updating thread and average them, and
    // steps on whichever worker picked each up made identical runs' validations differ.
    let start_model = model;
    let model = rayon::scope(|_| -> Result<FusionNet, TrainError> {
        let mut model = start_model;
        let mut prepared: Option<Batch> = None;
        while step < total && !stopped_early {
            if stop_after.is_some_and(|n| step - start_step >= n) {
                break;
            }
            let t0 = std::time::Instant::now();
            // The next step's batch is prepared beside this step (it depends on the step number
            // only), a rayon task run when the step's kernels leave a core idle; the step itself
            // runs on this loop's thread (`rayon::join` runs its first half on the caller).
            let batch = prepared
                .take()
                .unwrap_or_else(|| Batch::of_step(net_cfg, cfg, samples, step));
            let ((next, value, frames), upcoming) = rayon::join(
                || step_on(model, &mut optim, net_cfg, cfg, &batch, step),
                || (step + 1 < total).then(|| Batch::of_step(net_cfg, cfg, samples, step + 1)),
            );
            prepared = upcoming;
            model = next;
            if let Some(a) = &mut average {
                a.update(&model);
            }
            let rate = cfg.schedule.rate(cfg.learning_rate, step, total);
            losses.push(value);
            frames_this_run += frames;
            step += 1;
            if cfg.validate_every > 0 && !validation.is_empty() && (step % cfg.validate_every == 0 || step == total) {
                // The running statistics are the last batches' mean (bn_momentum).
                // The weights validated (and kept): their average where the run keeps one.
                let validated = match &average {
                    Some(a) => a.applied_to(&model),
                    None => model.clone(),
                };
                let (loss, confusion) = validate_on(&validated.clone().valid(), net_cfg, &held_out);
                let mean_iou = confusion.mean_iou().map(|m| m as f32);
                // A gain of either the loss or the mIoU defers the early stop; the kept weights
                // follow `cfg.keep`.
                let best_loss = validations.iter().map(|v| v.loss).reduce(f32::min);
                let best_iou = validations.iter().filter_map(|v| v.mean_iou).reduce(f32::max);
                let kept = validations.iter().find(|v| Some(v.step) == best_step);
                let better = match (kept, cfg.keep) {
                    (None, _) => true,
                    (Some(k), Keep::Loss) => loss < k.loss,
                    (Some(k), Keep::MeanIou) => mean_iou.unwrap_or(0.0) > k.mean_iou.unwrap_or(0.0),
                };
                validations.push(Validation { step, loss, mean_iou });
                let gain = cfg.min_improvement as f32;
                let loss_gained = best_loss.is_none_or(|b| loss < b * (1.0 - gain));
                let iou_gained = match (mean_iou, best_iou) {
                    (Some(m), Some(b)) => m > b * (1.0 + gain),
                    _ => false,
                };
                if loss_gained || iou_gained {
                    since_best = 0;
                } else {
                    since_best += 1;
                }
                if better {
                    best_step = Some(step);
                    best = Some(weights_bytes(&validated)?);
                }
                stopped_early = step < total && stops_early(cfg, since_best, step, &validations);
            }
            on_step(StepReport {
                step,
                total,
                loss: value,
                learning_rate: rate,
                frames_per_s: frames as f64 / t0.elapsed().as_secs_f64().max(1e-9),
                validation_loss: validations.last().map(|v| v.loss),
                validation_mean_iou: validations.last().and_then(|v| v.mean_iou),
            });
            if (step % cfg.checkpoint_every.max(1) == 0 || step == total || stopped_early)
                && let Some(dir) = checkpoints
            {
                sync_running_statistics(&model);
                save_weights(&model, &dir.join("model.safetensors"))?;
                if let Some(a) = &average {
                    save_weights(&a.applied_to(&model), &dir.join("average.safetensors"))?;
                }
                if let Some(b) = &best {
                    let path = dir.join("best.safetensors");
                    sim::fs::write_atomic(&path, b).map_err(|e| TrainError::Checkpoint {
                        path,
                        message: e.to_string(),
                    })?;
                }
                let state = CheckpointState {
                    step,
                    net: net_cfg.clone(),
                    train: cfg.clone(),
                    losses: losses.clone(),
                    validation: validations.clone(),
                    best_step,
                    since_best,
                    data: Some(fingerprint),
                    param_ids: param_ids(&model),
                };
                let path = dir.join("optimizer.bpk");
                let bytes = optim.into_bytes().map_err(|e| TrainError::Checkpoint {
                    path: path.clone(),
                    message: format!("{e:?}"),
                })?;
                sim::fs::write_atomic(&path, &bytes).map_err(|e| TrainError::Checkpoint {
                    path,
                    message: e.to_string(),
                })?;
                let path = dir.join("state.json");
                sim::fs::write_atomic(&path, serde_json::to_string(&state).expect("state json").as_bytes()).map_err(
                    |e| TrainError::Checkpoint {
                        path,
                        message: e.to_string(),
                    },
                )?;
            }
        }
        Ok(model)
    })?;
    if best.is_none() && step > start_step {
        // No validation chose the weights: the last ones, with precise statistics.
        precise_batch_norm(&model, net_cfg, cfg, samples, step);
    }
    let wall_s = began.elapsed().as_secs_f64();
    let model = match best {
        Some(bytes) => from_bytes(model.valid(), bytes)?,
        None => model.valid(),
    };
    let report = TrainReport {
        steps: step,
        resumed_from: start_step,
        plateaued: plateaued(&validations, total, stopped_early),
        losses,
        validation: validations,
        best_step,
        stopped_early,
        frames_seen: step * cfg.batch,
        wall_s,
        frames_per_s: frames_this_run as f64 / wall_s.max(1e-9),
    };
    Ok((model, report))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_weight_average_folds_each_step_in_at_its_decay() {
        use crate::nn::fusion::Variant;
        let net = NetConfig::preset(sim::scenario::spec::PipelinePreset::Ci, 10, Variant::LidarOnly);
        let model_of = |seed| {
            new_training(
                &net,
                &TrainConfig {
                    seed,
                    ..TrainConfig::tiny(1)
                },
            )
            .0
        };
        let (a, b) = (model_of(1), model_of(2));
        // The trainable parameters in visit order (running statistics left out).
        let trainable = |m: &FusionNet| {
            struct Get(Vec<Vec<f32>>);
            impl ModuleVisitor for Get {
                fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                    let v = param.val();
                    if v.is_require_grad() {
                        self.0.push(v.into_data().try_into_vec::<f32>().expect("f32"));
                    }
                }
            }
            let mut get = Get(Vec::new());
            m.visit(&mut get);
            get.0
        };
        let (pa, pb) = (trainable(&a), trainable(&b));
        assert!(!pa.is_empty() && pa != pb, "two initialisations");
        let mut average = WeightAverage::new(0.75);
        average.update(&a);
        assert_eq!(trainable(&average.applied_to(&b)), pa, "the first step taken as it is");
        average.update(&b);
        let expected: Vec<Vec<f32>> = pa
            .iter()
            .zip(&pb)
            .map(|(x, y)| x.iter().zip(y).map(|(x, y)| 0.75 * x + 0.25 * y).collect())
            .collect();
        let applied = average.applied_to(&a);
        assert_eq!(trainable(&applied), expected, "0.75 of the average, 0.25 of the step");
        assert_eq!(
            param_ids(&applied),
            param_ids(&a),
            "ids kept (Adam's state is keyed by them)"
        );
        // A checkpoint's average comes back as it was.
        assert_eq!(WeightAverage::of(0.75, &applied).values, expected);
        // The fast configuration's decay: a horizon of 10% of a short budget, 100 steps at most.
        assert_eq!(fast_weight_average(1072), FAST_WEIGHT_AVERAGE);
        assert_eq!(fast_weight_average(2144), FAST_WEIGHT_AVERAGE);
        assert_eq!(fast_weight_average(100), 0.9);
        assert_eq!((fast_weight_average(10), fast_weight_average(3)), (0.0, 0.0));
    }

    #[test]
    fn batch_norm_averages_the_last_batches_before_each_validation() {
        let cfg = TrainConfig {
            steps: 25,
            validate_every: 10,
            precise_bn_batches: 4,
            ..TrainConfig::paper(8)
        };
        let m: Vec<f64> = (0..25).map(|s| bn_momentum(&cfg, s)).collect();
        // Validations after steps 10, 20 and 25 (0-based steps 9, 19, 24 end them).
        assert_eq!(m[0], 1.0);
        assert_eq!(m[5], 1.0 / 6.0, "the cumulative average of the first batches");
        assert_eq!(&m[6..10], &[1.0, 0.5, 1.0 / 3.0, 0.25]);
        assert_eq!(m[15], 1.0 / 16.0);
        assert_eq!(&m[16..20], &[1.0, 0.5, 1.0 / 3.0, 0.25]);
        assert_eq!(m[20], 1.0 / 21.0, "the last validation comes at the end, 5 steps on");
        assert_eq!(&m[21..25], &[1.0, 0.5, 1.0 / 3.0, 0.25]);
        let none = TrainConfig {
            validate_every: 0,
            ..cfg.clone()
        };
        assert_eq!(bn_momentum(&none, 8), 1.0 / 9.0);
        let often = TrainConfig {
            validate_every: 2,
            ..cfg
        };
        assert_eq!(
            (0..4).map(|s| bn_momentum(&often, s)).collect::<Vec<_>>(),
            [1.0, 0.5, 1.0, 0.5],
            "a window no longer than the interval"
        );
    }

    #[test]
    fn the_schedule_warms_up_then_follows_a_cosine() {
        let s = Schedule::WarmupCosine {
            warmup_steps: 10,
            final_fraction: 0.1,
            hold_steps: 0,
        };
        assert!((s.rate(1.0, 0, 110) - 0.1).abs() < 1e-12);
        assert!((s.rate(1.0, 9, 110) - 1.0).abs() < 1e-12);
        assert!((s.rate(1.0, 10, 110) - 1.0).abs() < 1e-12);
        assert!((s.rate(1.0, 60, 110) - 0.55).abs() < 1e-12, "half way down the cosine");
        assert!((s.rate(1.0, 110, 110) - 0.1).abs() < 1e-12);
        assert_eq!(Schedule::Constant.rate(3e-4, 77, 100), 3e-4);
        let held = Schedule::WarmupCosine {
            warmup_steps: 10,
            final_fraction: 0.1,
            hold_steps: 40,
        };
        assert!((held.rate(1.0, 9, 150) - 1.0).abs() < 1e-12);
        assert!(
            (held.rate(1.0, 60, 150) - 0.55).abs() < 1e-12,
            "half way down the cosine"
        );
        for step in [110, 111, 130, 149, 150] {
            assert!((held.rate(1.0, step, 150) - 0.1).abs() < 1e-12, "held at step {step}");
        }
        assert!(held.rate(1.0, 109, 150) > 0.1, "still on the cosine");
        let fast = TrainConfig::fast(1072);
        assert_eq!(
            fast.schedule,
            Schedule::WarmupCosine {
                warmup_steps: 53,
                final_fraction: 0.05,
                hold_steps: 1072 - plateau_window_start(1072),
            },
            "the fast configuration holds its floor over the plateau test's window"
        );
    }

    #[test]
    fn a_plateau_is_less_than_2_percent_over_the_last_30_percent() {
        let v = |pairs: &[(usize, f32)]| {
            pairs
                .iter()
                .map(|&(step, loss)| Validation {
                    step,
                    loss,
                    mean_iou: None,
                })
                .collect::<Vec<_>>()
        };
        let flat = v(&[(10, 2.0), (40, 1.2), (70, 1.0), (90, 0.995), (100, 0.99)]);
        assert!(plateaued(&flat, 100, false));
        let falling = v(&[(10, 2.0), (40, 1.5), (70, 1.2), (90, 1.0), (100, 0.9)]);
        assert!(!plateaued(&falling, 100, false));
        assert!(!plateaued(&flat[..3], 100, false), "too few validations");
        assert!(plateaued(&falling, 100, true), "an early stop is a plateau");
        // A flat loss with the mIoU still climbing (0.40 -> 0.45 is 12.5%) is not a plateau;
        // 0.40 -> 0.405 (1.25%) is.
        let with_iou = |ious: [f32; 5]| {
            flat.iter()
                .zip(ious)
                .map(|(v, m)| Validation {
                    mean_iou: Some(m),
                    ..*v
                })
                .collect::<Vec<_>>()
        };
        assert!(!plateaued(&with_iou([0.1, 0.3, 0.40, 0.43, 0.45]), 100, false));
        assert!(plateaued(&with_iou([0.1, 0.3, 0.40, 0.40, 0.405]), 100, false));
        // Hand-computed: the line through (70, -1.2), (90, -1.0), (100, -0.9) has slope 0.01
        // and value -1.2 at step 70: it gains 0.3 over 30 steps, 25% of 1.2.
        let t = plateau_trend(&falling, 100).expect("a trend");
        assert!((t.loss_gain - 0.25).abs() < 1e-6, "{t:?}");
        assert_eq!(t.mean_iou_gain, None);
    }

    #[test]
    fn an_early_stop_needs_the_patience_spent_and_a_flat_line() {
        let cfg = TrainConfig {
            patience: Some(2),
            min_steps: 70,
            ..TrainConfig::tiny(100)
        };
        let v = |ious: &[f32]| {
            ious.iter()
                .enumerate()
                .map(|(k, &m)| Validation {
                    step: 10 * (k + 1),
                    loss: 1.0,
                    mean_iou: Some(m),
                })
                .collect::<Vec<_>>()
        };
        // A high point at step 70 (0.40), then 0.36, 0.37, 0.38: the best not beaten for 3
        // validations, but the line through steps 70-100 does not rise (0.40 is its start).
        let dip = v(&[0.1, 0.2, 0.3, 0.32, 0.34, 0.35, 0.40, 0.36, 0.37, 0.38]);
        // A dip after the high point and a recovery to 0.403 (not a 1% gain over 0.40): the
        // line rises 4% over the window.
        let rising = v(&[0.1, 0.2, 0.3, 0.32, 0.34, 0.35, 0.40, 0.33, 0.37, 0.403]);
        let flat = v(&[0.1, 0.2, 0.3, 0.32, 0.34, 0.35, 0.36, 0.36, 0.361, 0.36]);
        assert!(stops_early(&cfg, 3, 100, &dip));
        assert!(stops_early(&cfg, 3, 100, &flat));
        assert!(!stops_early(&cfg, 3, 100, &rising), "the line still rises");
        assert!(!stops_early(&cfg, 1, 100, &flat), "the patience is not spent");
        assert!(!stops_early(&cfg, 3, 60, &flat[..6]), "before min_steps");
        let patient = TrainConfig {
            patience: None,
            ..cfg.clone()
        };
        assert!(!stops_early(&patient, 9, 100, &flat), "no patience, no early stop");
    }

    #[test]
    fn a_curve_flat_within_its_noise_is_flat_and_a_noisy_rise_is_not() {
        let v = |ious: &[f32]| {
            ious.iter()
                .enumerate()
                .map(|(k, &m)| Validation {
                    step: 50 * (k + 1),
                    loss: 1.0,
                    mean_iou: Some(m),
                })
                .collect::<Vec<_>>()
        };
        // 20 validations of a 1,000-step run, the last 30% (steps 700-1000) at 34 +- 1.
        let mut flat = vec![
            0.20, 0.25, 0.28, 0.30, 0.31, 0.32, 0.33, 0.33, 0.34, 0.335, 0.34, 0.338, 0.34,
        ];
        flat.extend([0.335, 0.345, 0.350, 0.338, 0.344, 0.336, 0.342]);
        // The best validation 0.350 is 2.9% above the best before step 700 (0.340): the test of
        // the best against the best said "still improving".
        assert!(plateaued(&v(&flat), 1000, false));
        let gain = plateau_trend(&v(&flat), 1000)
            .and_then(|t| t.mean_iou_gain)
            .expect("gain");
        assert!(gain.abs() < 0.02, "{gain}");
        // The same noise on a rise of 0.34 -> 0.37 (8.8%) over the window.
        let rising: Vec<f32> = flat
            .iter()
            .enumerate()
            .map(|(k, &m)| if k >= 13 { m + 0.005 * (k - 13) as f32 } else { m })
            .collect();
        assert!(!plateaued(&v(&rising), 1000, false));
        assert!(
            plateau_trend(&v(&flat[..14]), 1000).is_none(),
            "one validation in the window"
        );
    }

    /// Hand-computed: counts 100, 400, 25, 0 (rest 0) have median 100 among the present
    /// classes; power 1/2 gives 1, 1/2, 2 (clamped to [0.25, 4]); the absent class gets 1.
    /// Scaled to a mean of 1 over the labelled cells: (100 + 200 + 50) / 525 = 2/3, so
    /// 1.5, 0.75, 3.
    #[test]
    fn class_weights_follow_the_inverse_frequency_and_keep_the_loss_scale() {
        let mut counts = [0u64; Class::COUNT];
        counts[..3].copy_from_slice(&[100, 400, 25]);
        let w = inverse_frequency_weights(&counts, 0.5);
        assert_eq!(&w[..4], &[1.0, 0.5, 2.0, 1.0]);
        assert_eq!(inverse_frequency_weights(&counts, 3.0)[2], 4.0, "clamped");
        let mut labels = vec![0u8; 100];
        labels.extend([1u8; 400]);
        labels.extend([2u8; 25]);
        labels.extend([UNKNOWN_LABEL; 50]);
        assert_eq!(
            &label_counts::<{ Class::COUNT }>([labels.as_slice()])[..3],
            &[100, 400, 25]
        );
        let sample = TrainSample {
            scan: ScanInput::default(),
            uncertainty: vec![0.0; labels.len()],
            labels,
        };
        let cfg = TrainConfig::paper(8).with_class_weights(std::slice::from_ref(&sample), 0.5);
        for (got, want) in cfg.class_weights[..3].iter().zip([1.5f32, 0.75, 3.0]) {
            assert!((got - want).abs() < 1e-6, "{:?}", cfg.class_weights);
        }
        let unit = TrainConfig::paper(8).with_class_weights(&[sample], 0.0);
        assert_eq!(unit.class_weights, [1.0; Class::COUNT], "power 0 is the paper's loss");
        let (t, n) = loss_targets(&[&[2, UNKNOWN_LABEL]], &[&[0.5, 0.0]], 2, 0.5, true, &cfg.class_weights);
        assert_eq!(n, 1);
        assert!(
            (t[2 * 2] - 0.5 * 3.0).abs() < 1e-6,
            "Eq. 5's 1 / (1 + u / tau) times the class's weight"
        );
    }

    #[test]
    fn the_paper_budget_is_30_epochs_of_batch_8() {
        let c = TrainConfig::paper(100);
        assert_eq!((c.batch, c.steps, c.learning_rate), (8, 30 * 13, 3e-4));
        assert!((c.epochs(100) - 31.2).abs() < 1e-9);
    }
}
