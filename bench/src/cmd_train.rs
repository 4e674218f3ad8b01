//! `ufo-bench train` and `ufo-bench predict`: the fusion network on recordings and their
//! pseudo-labels; scoring against the pseudo truth (the paper's protocol) and the exact truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::prelude::Device;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use sim::scenario::spec::PipelinePreset;
use sim::{BevGrid, Class};
use ufo::ConfusionMatrix;
use ufo::nn::fusion::{FusionNet, Geometry, NetConfig, Variant};
use ufo::train::{TrainConfig, TrainReport, TrainSample, train};
use ufo::voxel::{Augment, ScanInput, voxelise};

use crate::cmd_pseudo::{ImageSegmenter, recordings};
use crate::png;

/// One frame of a split: the network's input, its pseudo-labels, the exact world truth.
pub struct SplitFrame {
    pub sequence: String,
    pub index: usize,
    pub sample: TrainSample,
    pub exact: Option<Vec<u8>>,
    /// Time of the segmenter's image features for this frame, milliseconds.
    pub features_ms: f64,
}

fn bar(len: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template(&format!("{what:>12} [{{bar:30}}] {{pos}}/{{len}} {{msg}} ETA {{eta}}"))
            .expect("template"),
    );
    b
}

/// The pipeline preset whose grid this is.
pub fn preset_of(grid: &BevGrid) -> Result<PipelinePreset> {
    [PipelinePreset::Paper, PipelinePreset::Lean, PipelinePreset::Ci]
        .into_iter()
        .find(|p| BevGrid::for_preset(*p) == *grid)
        .with_context(|| {
            format!("pseudo-label grid {grid:?} is not the grid of a preset (paper 0.1 m, lean 0.2 m, ci 0.4 m)")
        })
}

/// Frames of the recordings whose name starts with `prefix`, every `stride`-th, with the
/// pseudo-labels of `labels/SEQUENCE/labels.safetensors`.
pub fn load_split(
    input: &Path,
    labels: &Path,
    seg: &ImageSegmenter,
    prefix: &str,
    stride: usize,
) -> Result<(BevGrid, Vec<SplitFrame>)> {
    let files: Vec<PathBuf> = recordings(input)?
        .into_iter()
        .filter(|p| p.file_stem().is_some_and(|s| s.to_string_lossy().starts_with(prefix)))
        .collect();
    anyhow::ensure!(!files.is_empty(), "{}: no {prefix}_* recordings", input.display());
    let mut grid = None;
    let mut out = Vec::new();
    for file in files {
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let label_path = labels.join(&name).join("labels.safetensors");
        let (g, pseudo) = ufo::pseudo::labels::load(&label_path)
            .with_context(|| "run `ufo-bench pseudo-label` on these recordings first")?;
        anyhow::ensure!(
            grid.is_none_or(|x| x == g),
            "{}: grid differs from the other sequences'",
            label_path.display()
        );
        grid = Some(g);
        let frames = sim::record::mcap::read(&file)?;
        anyhow::ensure!(
            frames.len() == pseudo.len(),
            "{}: {} frames of labels for {} recorded frames",
            label_path.display(),
            pseudo.len(),
            frames.len()
        );
        let b = bar(frames.len().div_ceil(stride.max(1)), "features");
        b.set_message(name.clone());
        for (k, f) in frames.iter().enumerate().step_by(stride.max(1)) {
            let t = Instant::now();
            let features = seg.features(f);
            let features_ms = t.elapsed().as_secs_f64() * 1e3;
            let scan = ScanInput::from_frame(f, features);
            let p = &pseudo[k];
            out.push(SplitFrame {
                sequence: name.clone(),
                index: k,
                sample: TrainSample {
                    scan,
                    labels: p.labels.clone(),
                    uncertainty: p.uncertainty.clone(),
                },
                exact: f.bev_truth.as_ref().map(|t| t.labels.clone()),
                features_ms,
            });
            b.inc(1);
        }
        b.finish_and_clear();
    }
    Ok((grid.expect("at least one sequence"), out))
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

/// Scores of one method against one truth.
#[derive(Clone, Debug, Serialize)]
pub struct Score {
    pub accuracy: Option<f64>,
    pub mean_iou: Option<f64>,
    /// Mean precision: what BEVNet's code calls "acc".
    pub mean_precision: Option<f64>,
    /// Per class (Table I order); `None` where the class is absent from truth and prediction.
    pub iou: Vec<Option<f64>>,
    pub cells: u64,
}

impl Score {
    pub fn of(m: &ConfusionMatrix) -> Score {
        Score {
            accuracy: m.overall_accuracy(),
            mean_iou: m.mean_iou(),
            mean_precision: m.mean_precision(),
            iou: Class::ALL.iter().map(|&c| m.iou(c)).collect(),
            cells: m.total(),
        }
    }
}

/// Median and 99th percentile of a stage, milliseconds.
#[derive(Clone, Debug, Serialize)]
pub struct Latency {
    pub stage: String,
    pub median_ms: f64,
    pub p99_ms: f64,
}

pub fn latency(stage: &str, mut ms: Vec<f64>) -> Latency {
    ms.sort_by(f64::total_cmp);
    let q = |p: f64| {
        if ms.is_empty() {
            f64::NAN
        } else {
            ms[((ms.len() - 1) as f64 * p).round() as usize]
        }
    };
    Latency {
        stage: stage.into(),
        median_ms: q(0.5),
        p99_ms: q(0.99),
    }
}

/// What `predict` reports (also `predict.json`).
#[derive(Debug, Serialize)]
pub struct PredictSummary {
    pub method: String,
    pub frames: usize,
    pub against_pseudo: Score,
    pub against_exact: Score,
    pub latency: Vec<Latency>,
}

/// Predicts every frame from its one scan and one image, scores, writes PNGs every 25 frames.
pub fn predict_on(
    frames: &[SplitFrame],
    grid: &BevGrid,
    model: &FusionNet,
    method: &str,
    out: &Path,
) -> Result<PredictSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let cfg = &model.config;
    let (mut vs_pseudo, mut vs_exact) = (ConfusionMatrix::default(), ConfusionMatrix::default());
    let (mut t_vox, mut t_geo, mut t_net) = (Vec::new(), Vec::new(), Vec::new());
    let mut t_stage: [Vec<f64>; 4] = Default::default();
    let b = bar(frames.len(), "predict");
    b.set_message(method.to_string());
    for f in frames {
        let t0 = Instant::now();
        let v = voxelise(&cfg.voxel, &[(&f.sample.scan, Augment::default())]);
        let t1 = Instant::now();
        let g = Geometry::new(&v, &cfg.voxel);
        let t2 = Instant::now();
        let (pred, stage) = model.predict_timed(&v, &g);
        let t3 = Instant::now();
        for (k, ms) in stage.iter().enumerate() {
            t_stage[k].push(*ms);
        }
        t_vox.push((t1 - t0).as_secs_f64() * 1e3);
        t_geo.push((t2 - t1).as_secs_f64() * 1e3);
        t_net.push((t3 - t2).as_secs_f64() * 1e3);
        vs_pseudo.add(&f.sample.labels, &pred);
        if let Some(exact) = &f.exact {
            vs_exact.add(exact, &pred);
            if f.index % 25 == 0 {
                let side = png::side_by_side(&[
                    png::bev_classes(grid, &pred),
                    png::bev_classes(grid, &f.sample.labels),
                    png::bev_classes(grid, exact),
                    png::bev_errors(grid, &pred, exact),
                ]);
                let title = format!(
                    "{method}: prediction | pseudo truth | exact truth | error vs exact (green ok, red wrong); forward up"
                );
                png::save_atomic(
                    &png::with_legend(&side, &png::class_legend(), &title),
                    &out.join(format!("{}_{:06}.png", f.sequence, f.index)),
                )?;
            }
        }
        b.inc(1);
    }
    b.finish_and_clear();
    let t_feat: Vec<f64> = frames.iter().map(|f| f.features_ms).collect();
    let total: Vec<f64> = t_vox
        .iter()
        .zip(&t_geo)
        .zip(&t_net)
        .zip(&t_feat)
        .map(|(((a, b), c), d)| a + b + c + d)
        .collect();
    let summary = PredictSummary {
        method: method.into(),
        frames: frames.len(),
        against_pseudo: Score::of(&vs_pseudo),
        against_exact: Score::of(&vs_exact),
        latency: [
            latency("image features", t_feat),
            latency("voxelise", t_vox),
            latency("rulebooks", t_geo),
        ]
        .into_iter()
        .chain(
            FusionNet::STAGES
                .iter()
                .zip(t_stage)
                .map(|(name, ms)| latency(&format!("  {name}"), ms)),
        )
        .chain([latency("network forward", t_net), latency("whole", total)])
        .collect(),
    };
    png::write_atomic(&out.join("predict.json"), &serde_json::to_string_pretty(&summary)?)?;
    Ok(summary)
}

/// Loads a trained model folder (`config.json`, `model.safetensors`).
pub fn load_model(dir: &Path) -> Result<FusionNet> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading {} (run `ufo-bench train` first)", path.display()))?;
    let net: NetConfig = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(ufo::train::load_weights(
        FusionNet::new(&net, &Device::flex()),
        &dir.join("model.safetensors"),
    )?)
}

/// A share as a percentage with one decimal, or n/a.
pub fn pct(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{:.1}", 100.0 * v))
}

/// The paper's Table I layout, one row per method and truth.
pub fn table(rows: &[&PredictSummary]) -> String {
    let mut s = String::from("| method | truth | Acc | mIoU | mean prec. |");
    for c in Class::ALL {
        s.push_str(&format!(" {} |", c.name()));
    }
    s.push_str("\n|---|---|---|---|---|");
    s.push_str(&"---|".repeat(Class::ALL.len()));
    s.push('\n');
    for r in rows {
        for (truth, score) in [("pseudo", &r.against_pseudo), ("exact", &r.against_exact)] {
            s.push_str(&format!(
                "| {} | {truth} | {} | {} | {} |",
                r.method,
                pct(score.accuracy),
                pct(score.mean_iou),
                pct(score.mean_precision)
            ));
            for v in &score.iou {
                s.push_str(&format!(" {} |", pct(*v)));
            }
            s.push('\n');
        }
    }
    s
}
