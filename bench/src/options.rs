//! The options of a run, with their defaults in one place: the command line (clap) and sweep
//! files (serde) share [`RunOptions`] and its `Default`.

use clap::ValueEnum;
use serde::{Deserialize, Serialize};
use sim::scenario::PipelinePreset;
use sim::scenario::spec::HeightCrop;
use ufo::nn::fusion::Variant;
use ufo::nn::seg2d::SegTrainConfig;

/// Where the pseudo-labels and the image features come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmenterKind {
    /// The segmentation network, trained here on the `train_*` recordings.
    Network,
    /// The exact label image with a confusion model (`--noise`).
    Oracle,
    /// The exact label image.
    Exact,
}

impl std::fmt::Display for SegmenterKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl SegmenterKind {
    pub fn name(self) -> &'static str {
        match self {
            SegmenterKind::Network => "network",
            SegmenterKind::Oracle => "oracle",
            SegmenterKind::Exact => "exact",
        }
    }
}

/// What the segmentation network gives the fusion network's image stream.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageFeatures {
    /// Its penultimate feature map (32 channels at a quarter of its input size).
    #[default]
    Penultimate,
    /// The penultimate map and the softmax class probabilities of its head (32 + 11
    /// channels): the default of `run`, `ablate` and `sweep`; on the default scenario the
    /// fusion network then keeps the `static` class the image tells (README, "Results").
    WithProbabilities,
}

impl ImageFeatures {
    /// Whether the class probabilities follow the features.
    pub fn with_probabilities(self) -> bool {
        self == ImageFeatures::WithProbabilities
    }
}

/// Which recordings a command reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// The held-out `eval_*` recordings.
    Eval,
    /// The `train_*` recordings (to see the generalisation gap).
    Train,
    /// The `val_*` recordings: a world of their own for the validation loss
    /// (`[split] validation_sequences`).
    #[value(name = "val")]
    #[serde(rename = "val")]
    Validation,
}

impl Split {
    /// The file-name prefix of the split's recordings.
    pub fn prefix(self) -> &'static str {
        match self {
            Split::Eval => "eval",
            Split::Train => "train",
            Split::Validation => "val",
        }
    }
}

/// A network variant on the command line (`ufo` knows nothing of clap).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum VariantArg {
    Ufo,
    LidarOnly,
    EarlyFusion,
    NoAttention,
    NoMultiscale,
}

impl From<VariantArg> for Variant {
    fn from(v: VariantArg) -> Variant {
        match v {
            VariantArg::Ufo => Variant::Ufo,
            VariantArg::LidarOnly => Variant::LidarOnly,
            VariantArg::EarlyFusion => Variant::EarlyFusion,
            VariantArg::NoAttention => Variant::NoAttention,
            VariantArg::NoMultiscale => Variant::NoMultiscale,
        }
    }
}

/// A pipeline preset on the command line (`sim` knows nothing of clap).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    Paper,
    Lean,
    Ci,
}

impl From<PresetArg> for PipelinePreset {
    fn from(p: PresetArg) -> PipelinePreset {
        match p {
            PresetArg::Paper => PipelinePreset::Paper,
            PresetArg::Lean => PipelinePreset::Lean,
            PresetArg::Ci => PipelinePreset::Ci,
        }
    }
}

/// A height crop on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum CropArg {
    Fixed,
    Terrain,
}

impl From<CropArg> for HeightCrop {
    fn from(c: CropArg) -> HeightCrop {
        match c {
            CropArg::Fixed => HeightCrop::Fixed,
            CropArg::Terrain => HeightCrop::Terrain,
        }
    }
}

/// Parses an integer >= 1 (strides, steps).
pub fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(v) if v >= 1 => Ok(v),
        Ok(v) => Err(format!("{v} is below 1")),
        Err(e) => Err(e.to_string()),
    }
}

/// Parses a length above 0 (metres).
pub fn positive_m(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v > 0.0 && v.is_finite() => Ok(v),
        Ok(v) => Err(format!("{v} is not a length above 0")),
        Err(e) => Err(e.to_string()),
    }
}

/// Parses a share in [0, 1].
pub fn unit_interval(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(v) => Err(format!("{v} is outside [0, 1]")),
        Err(e) => Err(e.to_string()),
    }
}

/// How much a run measures: `quick` fits the default scenario into about 15 minutes on 2
/// cores (every 3rd frame, 3 seeds, 8 epochs of 1,200 to 2,400 frames in steps of 2 frames);
/// `full` is the longer protocol for users with hours (or a GPU): every frame, 5 seeds, the
/// paper's budget of 30 epochs in its batches of 8, and at least the `lean` preset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    Quick,
    Full,
}

/// Options of `run`, `ablate` and sweep cells (a sweep file's `[run]` table and its `run.*`
/// axes set the same fields).
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunOptions {
    /// Segmenter of the pseudo-labels and source of image features.
    #[arg(long, value_enum, default_value_t = RunOptions::default().segmenter)]
    pub segmenter: SegmenterKind,
    /// Noise of the oracle segmenter, in [0, 1].
    #[arg(long, value_parser = unit_interval, default_value_t = RunOptions::default().noise)]
    pub noise: f32,
    /// Training steps of the segmentation network.
    #[arg(long, value_parser = at_least_one, default_value_t = RunOptions::default().seg_steps)]
    pub seg_steps: usize,
    /// What the segmentation network gives the fusion network (`--segmenter network`; the
    /// oracles give one-hot labels).
    #[arg(long, value_enum, default_value_t = RunOptions::default().image_features)]
    pub image_features: ImageFeatures,
    /// The protocol (defaults of steps, seeds and strides).
    #[arg(long, value_enum, default_value_t = RunOptions::default().protocol)]
    pub protocol: Protocol,
    /// Optimiser steps of each fusion network (of `--batch` frames each); default: sized to
    /// the training frames (8 epochs of 1,200 to 2,400 frames; `full`: the paper's 30 epochs).
    /// Training stops earlier when the validation loss has flattened.
    #[arg(long, value_parser = at_least_one)]
    pub steps: Option<usize>,
    /// Frames per optimiser step of the fusion networks. Default 2 (on 2 cores a frame costs
    /// about the same in any batch, and smaller batches reach a lower validation loss in the
    /// same time); `full`: the paper's 8.
    #[arg(long, value_parser = at_least_one)]
    pub batch: Option<usize>,
    /// Class weights of the fusion networks' loss: each cell's Eq. 5 term times (median
    /// frequency / frequency of its class)^POWER over the training pseudo-labels, scaled to a
    /// mean of 1. 0 is the paper's loss, 1 balances the classes fully. Default 0.5 (`full`: 0,
    /// the paper's).
    #[arg(long, value_name = "POWER", value_parser = unit_interval)]
    pub class_weights: Option<f32>,
    /// Seeds per method: scores are means and spreads over them. Default 3 (`full`: 5).
    #[arg(long, value_parser = at_least_one)]
    pub seeds: Option<usize>,
    /// Train on every n-th frame of the training sequences (default 3; `full`: 1).
    #[arg(long, value_parser = at_least_one)]
    pub train_stride: Option<usize>,
    /// Predict every n-th frame of the evaluation sequences (default 3; `full`: 1).
    #[arg(long, value_parser = at_least_one)]
    pub eval_stride: Option<usize>,
}

impl Default for RunOptions {
    fn default() -> RunOptions {
        RunOptions {
            segmenter: SegmenterKind::Network,
            noise: 0.2,
            seg_steps: SegTrainConfig::lean().steps,
            image_features: ImageFeatures::WithProbabilities,
            protocol: Protocol::Quick,
            steps: None,
            batch: None,
            class_weights: None,
            seeds: None,
            train_stride: None,
            eval_stride: None,
        }
    }
}

impl RunOptions {
    /// Seeds per method.
    pub fn seeds(&self) -> usize {
        self.seeds.unwrap_or(match self.protocol {
            Protocol::Quick => 3,
            Protocol::Full => 5,
        })
    }

    pub fn train_stride(&self) -> usize {
        self.train_stride.unwrap_or(match self.protocol {
            Protocol::Quick => 3,
            Protocol::Full => 1,
        })
    }

    pub fn eval_stride(&self) -> usize {
        self.eval_stride.unwrap_or(match self.protocol {
            Protocol::Quick => 3,
            Protocol::Full => 1,
        })
    }

    /// Frames per optimiser step.
    pub fn batch(&self) -> usize {
        self.batch.unwrap_or(match self.protocol {
            Protocol::Quick => ufo::train::FAST_BATCH,
            Protocol::Full => ufo::train::TrainConfig::paper(1).batch,
        })
    }

    /// The exponent of the fusion networks' class weights
    /// ([`ufo::train::TrainConfig::with_class_weights`]).
    pub fn class_weights(&self) -> f32 {
        self.class_weights.unwrap_or(match self.protocol {
            Protocol::Quick => ufo::train::FAST_CLASS_WEIGHTS,
            Protocol::Full => 0.0,
        })
    }

    /// Optimiser steps (of [`RunOptions::batch`] frames) for `frames` training frames: the
    /// quick protocol sees 8 epochs of them, at least 1,200 and at most 2,400 frames.
    pub fn steps_for(&self, frames: usize) -> usize {
        let batch = self.batch();
        self.steps.unwrap_or(match self.protocol {
            Protocol::Quick => (8 * frames).clamp(1200, 2400).div_ceil(batch),
            Protocol::Full => 30 * frames.div_ceil(batch).max(1),
        })
    }

    /// Checks what serde cannot (a sweep file's values): counts >= 1, noise in [0, 1].
    pub fn check(&self) -> Result<(), String> {
        let mut errors = Vec::new();
        for (field, v) in [
            ("seg_steps", Some(self.seg_steps)),
            ("steps", self.steps),
            ("batch", self.batch),
            ("seeds", self.seeds),
            ("train_stride", self.train_stride),
            ("eval_stride", self.eval_stride),
        ] {
            if let Some(v) = v
                && v < 1
            {
                errors.push(format!("run.{field} = {v}: must be >= 1"));
            }
        }
        if !(0.0..=1.0).contains(&self.noise) {
            errors.push(format!("run.noise = {}: must be in [0, 1]", self.noise));
        }
        if let Some(p) = self.class_weights
            && !(0.0..=1.0).contains(&p)
        {
            errors.push(format!("run.class_weights = {p}: must be in [0, 1]"));
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors.join("; "))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsers_reject_what_a_run_cannot_use() {
        assert_eq!(at_least_one("3"), Ok(3));
        assert!(at_least_one("0").is_err());
        assert!(at_least_one("-1").is_err());
        assert_eq!(unit_interval("0.25"), Ok(0.25));
        assert!(unit_interval("1.5").is_err());
        assert!(unit_interval("nan").is_err());
    }

    #[test]
    fn serde_and_clap_share_the_defaults() {
        let from_toml: RunOptions = toml::from_str("").expect("empty table");
        assert_eq!(from_toml, RunOptions::default());
        let partial: RunOptions = toml::from_str("segmenter = \"oracle\"\nsteps = 20").expect("partial table");
        assert_eq!(partial.segmenter, SegmenterKind::Oracle);
        assert_eq!(partial.steps, Some(20));
        assert_eq!(partial.train_stride(), RunOptions::default().train_stride());
        assert!(
            toml::from_str::<RunOptions>("step = 2").is_err(),
            "unknown fields are errors"
        );
        let bad = RunOptions {
            train_stride: Some(0),
            noise: 2.0,
            ..RunOptions::default()
        };
        let message = bad.check().expect_err("invalid");
        // The protocols' defaults.
        let full = RunOptions {
            protocol: Protocol::Full,
            ..RunOptions::default()
        };
        assert_eq!((full.seeds(), full.train_stride(), full.steps_for(80)), (5, 1, 300));
        let quick = RunOptions::default();
        assert_eq!(
            (
                quick.seeds(),
                quick.steps_for(80),
                quick.steps_for(228),
                quick.steps_for(8000),
                quick.batch()
            ),
            (3, 600, 912, 1200, 2)
        );
        // The paper's batch with the quick protocol: the same frames in a quarter the steps.
        let quick8 = RunOptions {
            batch: Some(8),
            ..RunOptions::default()
        };
        assert_eq!((quick8.steps_for(80), quick8.steps_for(228)), (150, 228));
        assert_eq!(full.batch(), 8);
        assert_eq!(
            (quick.class_weights(), full.class_weights()),
            (ufo::train::FAST_CLASS_WEIGHTS, 0.0)
        );
        assert!(
            message.contains("run.train_stride = 0") && message.contains("run.noise = 2"),
            "{message}"
        );
    }
}
