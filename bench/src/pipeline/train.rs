//! Training the fusion network on a split's frames (Eq. 5), with checkpoints; loading a trained
//! model folder.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::Device;
use serde::Serialize;
use sim::BevGrid;
use sim::scenario::PipelinePreset;
use sim::scenario::spec::HeightCrop;
use ufo::nn::fusion::{FusionNet, NetConfig, Variant};
use ufo::train::{TrainConfig, TrainReport, TrainSample, train};

use crate::options::RunOptions;
use crate::pipeline::segmenter::ImageSegmenter;
use crate::pipeline::split::SplitFrame;
use crate::progress::{bar, line};
use crate::report::{plot, png};

/// The pipeline preset whose grid this is.
pub fn preset_of(grid: &BevGrid) -> Result<PipelinePreset> {
    [PipelinePreset::Paper, PipelinePreset::Lean, PipelinePreset::Ci]
        .into_iter()
        .find(|p| BevGrid::for_preset(*p) == *grid)
        .with_context(|| {
            format!("pseudo-label grid {grid:?} is not the grid of a preset (paper 0.1 m, lean 0.2 m, ci 0.4 m)")
        })
}

/// What `train` reports (also `train.json`).
#[derive(Debug, Serialize)]
pub struct TrainSummary {
    pub variant: Variant,
    pub uncertainty_weighted: bool,
    pub frames: usize,
    pub net: NetConfig,
    pub train: TrainConfig,
    pub report: TrainReport,
}

/// Options of a training run.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub variant: Variant,
    pub uncertainty_weighted: bool,
    /// Optimiser steps (default: those of `run --protocol quick` for the batch; the paper
    /// preset with neither steps nor batch given: the paper's configuration, 30 epochs of 8).
    pub steps: Option<usize>,
    /// Frames per step (default: [`ufo::train::FAST_BATCH`]; the paper preset without
    /// `steps`: the paper's 8).
    pub batch: Option<usize>,
    /// The exponent of the class weights ([`TrainConfig::with_class_weights`]; 0: the paper's
    /// unweighted classes). Default: [`ufo::train::FAST_CLASS_WEIGHTS`]; the paper preset
    /// with neither steps nor batch: 0.
    pub class_weights: Option<f32>,
    pub seed: u64,
    /// The pseudo-labels' height crop (the network voxelises with the same).
    pub crop: HeightCrop,
}

/// The training configuration of a preset for `frames` training frames.
pub fn train_config(preset: PipelinePreset, frames: usize, opt: &TrainOptions) -> TrainConfig {
    let mut cfg = match (preset, opt.steps, opt.batch) {
        (PipelinePreset::Paper, None, None) => TrainConfig::paper(frames),
        (_, steps, batch) => {
            let sized = RunOptions {
                batch,
                ..RunOptions::default()
            };
            TrainConfig {
                batch: sized.batch(),
                ..TrainConfig::fast(steps.unwrap_or_else(|| sized.steps_for(frames)))
            }
        }
    };
    cfg.uncertainty_weighted = opt.uncertainty_weighted;
    cfg.seed = opt.seed;

    cfg
}

/// The class weights' exponent of a training: the option, else the quick protocol's, else for
/// the paper's configuration (the paper preset with neither steps nor batch) none.
pub fn class_weight_power(preset: PipelinePreset, opt: &TrainOptions) -> f32 {
    opt.class_weights.unwrap_or(match (preset, opt.steps, opt.batch) {
        (PipelinePreset::Paper, None, None) => 0.0,
        _ => ufo::train::FAST_CLASS_WEIGHTS,
    })
}

/// Trains on `frames`, validating on `validation` (the validation world's frames, or held-out
/// frames of the training sequences: [`load_training`](crate::pipeline::split::load_training)),
/// and writes `model.safetensors`, `config.json`, `train.json`, `loss.png` and `checkpoint/`
/// (resumable) into `out`.
pub fn train_on(
    frames: &[SplitFrame],
    validation: &[SplitFrame],
    grid: &BevGrid,
    seg: &ImageSegmenter,
    out: &Path,
    opt: &TrainOptions,
) -> Result<TrainSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let preset = preset_of(grid)?;
    let net = NetConfig::preset(preset, seg.feature_channels(), opt.variant).with_crop(opt.crop);
    let samples: Vec<TrainSample> = frames.iter().map(|f| f.sample.clone()).collect();
    let cfg = train_config(preset, frames.len(), opt);
    let cfg = cfg.with_class_weights(&samples, class_weight_power(preset, opt));
    let held_out: Vec<TrainSample> = validation.iter().map(|f| f.sample.clone()).collect();
    let label = format!(
        "{}{} seed {}",
        opt.variant.name(),
        if opt.uncertainty_weighted { "" } else { " (plain)" },
        opt.seed
    );
    let b = bar(cfg.steps, "train");
    b.set_prefix(label.clone());
    line(&format!(
        "training {label} ({} preset) on {} frames ({} for validation, {}): up to {} steps of {} ({:.1} epochs)",
        net.preset,
        samples.len(),
        held_out.len(),
        crate::pipeline::split::validation_source(validation),
        cfg.steps,
        cfg.batch,
        cfg.epochs(samples.len())
    ));
    let (model, report) = train(
        &net,
        &cfg,
        &samples,
        &held_out,
        Some(&out.join("checkpoint")),
        None,
        &mut |s| {
            b.set_position(s.step as u64);
            let val = s.validation_loss.map_or(String::new(), |v| {
                let miou = s
                    .validation_mean_iou
                    .map_or(String::new(), |m| format!(" (mIoU {:.1})", 100.0 * m));
                format!(", validation {v:.3}{miou}")
            });
            b.set_message(format!(
                "loss {:.3}{val}, lr {:.1e}, {:.1} frames/s",
                s.loss, s.learning_rate, s.frames_per_s
            ));
        },
    )?;
    b.finish_and_clear();
    let profile = ufo::nn::engine::profile::take();
    if !profile.is_empty() {
        line(&format!("engine profile (UFO_ENGINE_PROFILE) of {label}:\n{profile}"));
    }
    ufo::train::save_weights(&model, &out.join("model.safetensors"))?;
    png::write_atomic(&out.join("config.json"), &serde_json::to_string_pretty(&net)?)?;
    png::save_atomic(&loss_plot(&label, &report), &out.join("loss.png"))?;
    let summary = TrainSummary {
        variant: opt.variant,
        uncertainty_weighted: opt.uncertainty_weighted,
        frames: samples.len(),
        net,
        train: cfg,
        report,
    };
    png::write_atomic(&out.join("train.json"), &serde_json::to_string_pretty(&summary)?)?;
    Ok(summary)
}

/// The training loss (mean of every 10 steps), the validation loss and the validation mIoU
/// (a fraction, on the same axis) against the step.
pub fn loss_plot(label: &str, r: &TrainReport) -> image::RgbImage {
    let smoothed: Vec<(f64, f64)> = r
        .losses
        .chunks(10)
        .enumerate()
        .map(|(k, c)| {
            (
                (k * 10 + c.len()) as f64,
                c.iter().map(|&v| v as f64).sum::<f64>() / c.len() as f64,
            )
        })
        .collect();
    let val: Vec<(f64, f64)> = r.validation.iter().map(|v| (v.step as f64, v.loss as f64)).collect();
    let miou: Vec<(f64, f64)> = r
        .validation
        .iter()
        .filter_map(|v| Some((v.step as f64, v.mean_iou? as f64)))
        .collect();
    let title = format!(
        "{label}: loss (Eq. 5), validation mIoU{}",
        if r.plateaued {
            ", validation flattened"
        } else {
            ", validation still improving"
        }
    );
    plot::curves(
        &title,
        "steps",
        &[
            plot::Series {
                name: "training (mean of 10 steps)".into(),
                colour: [31, 119, 180],
                points: smoothed,
            },
            plot::Series {
                name: "validation loss".into(),
                colour: [214, 39, 40],
                points: val,
            },
            plot::Series {
                name: "validation mIoU (fraction)".into(),
                colour: [44, 160, 44],
                points: miou,
            },
        ],
    )
}

/// Checks that a model reads what the labels and the segmenter give: the same BEV grid and the
/// same image-feature channels.
pub fn check_model_fits(
    net: &NetConfig,
    grid: &BevGrid,
    seg: &ImageSegmenter,
    model: &Path,
    labels: &Path,
) -> Result<()> {
    anyhow::ensure!(
        net.voxel.grid == *grid,
        "{}: the model's `{}` grid {:?} differs from the pseudo-labels' grid {:?} in {}",
        model.display(),
        net.preset,
        net.voxel.grid,
        grid,
        labels.display()
    );
    anyhow::ensure!(
        net.image_channels == seg.feature_channels(),
        "{}: the model takes {} image-feature channels, the segmenter of {} gives {}",
        model.display(),
        net.image_channels,
        labels.display(),
        seg.feature_channels()
    );
    Ok(())
}

/// Loads a trained model folder (`config.json`, `model.safetensors`).
pub fn load_model(dir: &Path) -> Result<FusionNet> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading {} (run `ufo-bench train` first)", path.display()))?;
    let net: NetConfig = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    net.check().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(ufo::train::load_weights(
        // Built under the generator's lock: a sweep's cells may train beside this.
        ufo::nn::seeded(&Device::flex(), 0, || FusionNet::new(&net, &Device::flex())),
        &dir.join("model.safetensors"),
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(steps: Option<usize>, batch: Option<usize>) -> TrainOptions {
        TrainOptions {
            variant: Variant::Ufo,
            uncertainty_weighted: true,
            steps,
            batch,
            class_weights: None,
            seed: 7,
            crop: HeightCrop::Terrain,
        }
    }

    #[test]
    fn the_budget_is_in_frames_and_the_batch_sets_the_steps() {
        // The default: batch 2, 8 epochs of 228 frames.
        let cfg = train_config(PipelinePreset::Ci, 228, &options(None, None));
        assert_eq!((cfg.batch, cfg.steps, cfg.validate_every), (2, 912, 45));
        // The paper's batch: the same frames in a quarter of the steps.
        let cfg = train_config(PipelinePreset::Ci, 228, &options(None, Some(8)));
        assert_eq!((cfg.batch, cfg.steps), (8, 228));
        // Steps given: taken as they are, in the batch given or the default one.
        assert_eq!(
            train_config(PipelinePreset::Lean, 228, &options(Some(50), None)).steps,
            50
        );
        // The paper preset with neither: the paper's configuration, 30 epochs of 8.
        let cfg = train_config(PipelinePreset::Paper, 80, &options(None, None));
        assert_eq!(
            cfg,
            TrainConfig {
                seed: 7,
                ..TrainConfig::paper(80)
            }
        );
        assert_eq!((cfg.batch, cfg.steps), (8, 300));
        // Class weights: the quick protocol's unless given, none for the paper's configuration.
        let power = |preset, steps, weights| {
            class_weight_power(
                preset,
                &TrainOptions {
                    class_weights: weights,
                    ..options(steps, None)
                },
            )
        };
        assert_eq!(power(PipelinePreset::Ci, None, None), ufo::train::FAST_CLASS_WEIGHTS);
        assert_eq!(
            power(PipelinePreset::Paper, Some(50), None),
            ufo::train::FAST_CLASS_WEIGHTS
        );
        assert_eq!(power(PipelinePreset::Paper, None, None), 0.0);
        assert_eq!(power(PipelinePreset::Ci, None, Some(0.25)), 0.25);
    }
}
