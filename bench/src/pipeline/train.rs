//! Training the fusion network on a split's frames (Eq. 5), with checkpoints; loading a trained
//! model folder.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::Device;
use serde::Serialize;
use sim::BevGrid;
use sim::scenario::PipelinePreset;
use ufo::nn::fusion::{FusionNet, NetConfig, Variant};
use ufo::train::{TrainConfig, TrainReport, TrainSample, train};

use crate::pipeline::segmenter::ImageSegmenter;
use crate::pipeline::split::SplitFrame;
use crate::progress::bar;
use crate::report::png;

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
    pub epochs: Option<usize>,
}

/// Trains on the `train_*` recordings and writes `model.safetensors`, `config.json`,
/// `train.json` and `checkpoint/` (resumable) into `out`.
pub fn train_on(
    frames: &[SplitFrame],
    grid: &BevGrid,
    seg: &ImageSegmenter,
    out: &Path,
    opt: &TrainOptions,
) -> Result<TrainSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let preset = preset_of(grid)?;
    let net = NetConfig::preset(preset, seg.feature_channels(), opt.variant);
    let mut cfg = match preset {
        PipelinePreset::Paper => TrainConfig::paper(),
        PipelinePreset::Lean => TrainConfig::lean(),
        PipelinePreset::Ci => TrainConfig::ci(),
    };
    cfg.uncertainty_weighted = opt.uncertainty_weighted;
    if let Some(e) = opt.epochs {
        cfg.epochs = e;
    }
    let samples: Vec<TrainSample> = frames.iter().map(|f| f.sample.clone()).collect();
    let total = cfg.epochs * cfg.steps_per_epoch(samples.len());
    let label = format!(
        "{}{}",
        opt.variant.name(),
        if opt.uncertainty_weighted { "" } else { " (plain)" }
    );
    let b = bar(total, "train");
    b.set_prefix(label.clone());
    eprintln!(
        "training {label} ({} preset) on {} frames: {total} steps of {}",
        net.preset,
        samples.len(),
        cfg.batch
    );
    let (model, report) = train(&net, &cfg, &samples, Some(&out.join("checkpoint")), None, &mut |s| {
        b.set_position(s.step as u64);
        b.set_message(format!("loss {:.3}, {:.1} frames/s", s.loss, s.frames_per_s));
    })?;
    b.finish_and_clear();
    ufo::train::save_weights(&model, &out.join("model.safetensors"))?;
    png::write_atomic(&out.join("config.json"), &serde_json::to_string_pretty(&net)?)?;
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
        FusionNet::new(&net, &Device::flex()),
        &dir.join("model.safetensors"),
    )?)
}
