//! `ufo-bench pseudo-label`: segmentation and aggregation on recordings, the labels and
//! uncertainties, and the audit against exact truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use indicatif::{ProgressBar, ProgressStyle};
use parry3d::math::Pose;
use serde::Serialize;
use sim::{BevGrid, Class, UNKNOWN_LABEL};
use ufo::Segmenter;
use ufo::nn::seg2d::{
    ColourClassifier, SegNet, SegSample, SegTrainConfig, one_hot_features, resize_label, resize_rgb, segment,
    segment_with_features, train,
};
use ufo::pseudo::aggregate::{LabelledPoints, PseudoConfig, aggregate_all, label_points, label_points_exact};
use ufo::pseudo::audit::{Audit, AuditReport};
use ufo::voxel::FeatureMap;

use crate::png;

#[derive(Debug, Serialize)]
pub struct SequenceAudit {
    pub sequence: String,
    pub frames: usize,
    pub reference_frames_per_s: f64,
    pub audit: AuditReport,
}

/// The recordings under a folder (`sequences/*.mcap` of `simulate`) or one file.
pub fn recordings(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let dir = if path.join("sequences").is_dir() {
        path.join("sequences")
    } else {
        path.to_path_buf()
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    anyhow::ensure!(
        !files.is_empty(),
        "{}: no .mcap recordings (run `ufo-bench simulate` first)",
        dir.display()
    );
    Ok(files)
}

/// How images are segmented.
pub enum ImageSegmenter {
    /// No training: exact or noisy-oracle.
    Oracle(Segmenter),
    /// The segmentation network, trained on the `train_*` recordings.
    Network(Box<SegNet>, SegTrainConfig),
}

/// What `segmenter.json` records, so that `train` and `predict` rebuild the same segmenter.
#[derive(Debug, Serialize, serde::Deserialize)]
struct SegmenterFile {
    /// `exact`, `oracle` or `network` (weights in `segnet.safetensors`).
    kind: String,
    noise: f32,
    seed: u64,
    width: usize,
    height: usize,
}

impl ImageSegmenter {
    pub fn segment(&self, f: &sim::Frame) -> Vec<u8> {
        match self {
            ImageSegmenter::Oracle(s) => s.segment(&f.image.label, f.image.width, f.image.height, f.index as u64),
            ImageSegmenter::Network(model, cfg) => segment(
                model,
                cfg,
                &f.image.rgb,
                f.image.width as usize,
                f.image.height as usize,
            ),
        }
    }

    /// The image features the fusion network samples: the network's penultimate feature map,
    /// or one-hot labels of an oracle segmentation at 80 x 50.
    pub fn features(&self, f: &sim::Frame) -> FeatureMap {
        let (w, h) = (f.image.width as usize, f.image.height as usize);
        match self {
            ImageSegmenter::Oracle(_) => one_hot_features(&self.segment(f), w, h, 80, 50),
            ImageSegmenter::Network(model, cfg) => segment_with_features(model, cfg, &f.image.rgb, w, h).1,
        }
    }

    /// Channels of [`ImageSegmenter::features`].
    pub fn feature_channels(&self) -> usize {
        match self {
            ImageSegmenter::Oracle(_) => Class::COUNT,
            ImageSegmenter::Network(..) => ufo::nn::seg2d::FEATURE_CHANNELS,
        }
    }

    /// Writes `segmenter.json` (and `segnet.safetensors` for the network) into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let file = match self {
            ImageSegmenter::Oracle(ufo::Segmenter::Exact) => SegmenterFile {
                kind: "exact".into(),
                noise: 0.0,
                seed: 0,
                width: 0,
                height: 0,
            },
            ImageSegmenter::Oracle(ufo::Segmenter::NoisyOracle { noise, seed }) => SegmenterFile {
                kind: "oracle".into(),
                noise: *noise,
                seed: *seed,
                width: 0,
                height: 0,
            },
            ImageSegmenter::Network(model, cfg) => {
                ufo::train::save_weights(model.as_ref(), &dir.join("segnet.safetensors"))?;
                SegmenterFile {
                    kind: "network".into(),
                    noise: 0.0,
                    seed: cfg.seed,
                    width: cfg.width,
                    height: cfg.height,
                }
            }
        };
        png::write_atomic(&dir.join("segmenter.json"), &serde_json::to_string_pretty(&file)?)
    }

    /// Reads what [`ImageSegmenter::save`] wrote.
    pub fn load(dir: &Path) -> Result<ImageSegmenter> {
        let path = dir.join("segmenter.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {} (run `ufo-bench pseudo-label` first)", path.display()))?;
        let file: SegmenterFile = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        Ok(match file.kind.as_str() {
            "exact" => ImageSegmenter::Oracle(ufo::Segmenter::Exact),
            "oracle" => ImageSegmenter::Oracle(ufo::Segmenter::NoisyOracle {
                noise: file.noise,
                seed: file.seed,
            }),
            "network" => {
                let cfg = SegTrainConfig {
                    width: file.width,
                    height: file.height,
                    seed: file.seed,
                    ..SegTrainConfig::lean()
                };
                let model = ufo::train::load_weights(
                    SegNet::new(&burn::prelude::Device::flex()),
                    &dir.join("segnet.safetensors"),
                )?;
                ImageSegmenter::Network(Box::new(model), cfg)
            }
            other => anyhow::bail!(
                "{}: field `kind` = {other:?}: expected \"exact\", \"oracle\" or \"network\"",
                path.display()
            ),
        })
    }
}

/// What training the network gave (also in `segmentation.json`).
#[derive(Debug, Serialize)]
pub struct SegmentationReport {
    pub training_images: usize,
    pub training_secs: f64,
    pub first_loss: f32,
    pub last_loss: f32,
    /// On the evaluation recordings (never trained on): network and per-pixel colour classifier.
    pub held_out_mean_iou: Option<f64>,
    pub held_out_accuracy: Option<f64>,
    pub colour_classifier_mean_iou: Option<f64>,
    pub colour_classifier_accuracy: Option<f64>,
}

/// Trains the segmentation network on the `train_*` recordings and scores it on the others.
pub fn train_network(input: &Path, out: &Path, cfg: SegTrainConfig) -> Result<(ImageSegmenter, SegmentationReport)> {
    let files = recordings(input)?;
    let is_train = |p: &PathBuf| p.file_stem().is_some_and(|s| s.to_string_lossy().starts_with("train"));
    let mut samples = Vec::new();
    for file in files.iter().filter(|p| is_train(p)) {
        for f in sim::record::mcap::read(file)?.iter().step_by(2) {
            let (w, h) = (f.image.width as usize, f.image.height as usize);
            samples.push(SegSample {
                rgb: resize_rgb(&f.image.rgb, w, h, cfg.width, cfg.height),
                label: resize_label(&f.image.label, w, h, cfg.width, cfg.height),
            });
        }
    }
    anyhow::ensure!(
        !samples.is_empty(),
        "{}: no train_* recordings to train the segmentation network on",
        input.display()
    );
    eprintln!(
        "training the segmentation network on {} images ({} steps of {})...",
        samples.len(),
        cfg.steps,
        cfg.batch
    );
    let start = Instant::now();
    let (model, losses) = train(&samples, &cfg);
    let training_secs = start.elapsed().as_secs_f64();
    let colour = ColourClassifier::fit(&samples);
    let (mut net, mut base) = (ufo::ConfusionMatrix::default(), ufo::ConfusionMatrix::default());
    for file in files.iter().filter(|p| !is_train(p)) {
        for f in sim::record::mcap::read(file)?.iter().step_by(5) {
            net.add(
                &f.image.label,
                &segment(
                    &model,
                    &cfg,
                    &f.image.rgb,
                    f.image.width as usize,
                    f.image.height as usize,
                ),
            );
            base.add(&f.image.label, &colour.segment(&f.image.rgb));
        }
    }
    let report = SegmentationReport {
        training_images: samples.len(),
        training_secs,
        first_loss: losses.first().copied().unwrap_or(f32::NAN),
        last_loss: losses.last().copied().unwrap_or(f32::NAN),
        held_out_mean_iou: net.mean_iou(),
        held_out_accuracy: net.overall_accuracy(),
        colour_classifier_mean_iou: base.mean_iou(),
        colour_classifier_accuracy: base.overall_accuracy(),
    };
    std::fs::create_dir_all(out)?;
    png::write_atomic(&out.join("segmentation.json"), &serde_json::to_string_pretty(&report)?)?;
    Ok((ImageSegmenter::Network(Box::new(model), cfg), report))
}

pub fn run(input: &Path, out: &Path, segmenter: &ImageSegmenter, grid: Option<BevGrid>) -> Result<Vec<SequenceAudit>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    segmenter.save(out)?;
    let mut results = Vec::new();
    for file in recordings(input)? {
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        eprintln!("reading {}...", file.display());
        let frames = sim::record::mcap::read(&file)?;
        anyhow::ensure!(!frames.is_empty(), "{}: no frames", file.display());
        let grid = grid
            .or_else(|| frames[0].bev_truth.as_ref().map(|t| t.grid))
            .unwrap_or(BevGrid::paper_crop(0.2));
        let cfg = PseudoConfig::paper(grid);
        let bar = ProgressBar::new(frames.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{msg:>10} segment+project [{bar:30}] {pos}/{len} {per_sec} ETA {eta}")
                .expect("template"),
        );
        bar.set_message(name.clone());
        let mut points: Vec<LabelledPoints> = Vec::with_capacity(frames.len());
        let mut exact_points: Vec<LabelledPoints> = Vec::with_capacity(frames.len());
        for f in &frames {
            let seg = segmenter.segment(f);
            points.push(label_points(f, &cfg, &seg));
            exact_points.push(label_points_exact(f, &cfg));
            bar.inc(1);
        }
        bar.finish_and_clear();
        let poses: Vec<Pose> = frames.iter().map(|f| f.world_from_lidar).collect();
        let start = Instant::now();
        let pseudo = aggregate_all(&cfg, &points, &poses);
        let rate = frames.len() as f64 / start.elapsed().as_secs_f64().max(1e-9);
        let exact = aggregate_all(&cfg, &exact_points, &poses);
        let mut audit = Audit::default();
        let seq_dir = out.join(&name);
        std::fs::create_dir_all(&seq_dir)?;
        ufo::pseudo::labels::save(&seq_dir.join("labels.safetensors"), &grid, &pseudo)?;
        for (k, f) in frames.iter().enumerate() {
            let Some(truth) = &f.bev_truth else { continue };
            anyhow::ensure!(
                truth.grid == grid,
                "{}: frame {k}: the recorded truth grid differs from the pseudo-label grid",
                file.display()
            );
            audit.add(&pseudo[k], &exact[k], &truth.labels);
            if k % 25 == 0 {
                // Pseudo-label, uncertainty, exact truth, error map, side by side.
                let p = &pseudo[k];
                let u = png::bev_map(&grid, |i| {
                    if p.labels[i] == UNKNOWN_LABEL {
                        [255, 255, 255]
                    } else {
                        png::turbo(p.uncertainty[i])
                    }
                });
                let side = png::side_by_side(&[
                    png::bev_classes(&grid, &p.labels),
                    u,
                    png::bev_classes(&grid, &truth.labels),
                    png::bev_errors(&grid, &p.labels, &truth.labels),
                ]);
                let title = "pseudo-label | uncertainty (blue 0 .. red 1) | exact world truth | error (green ok, red wrong); forward up";
                png::save_atomic(
                    &png::with_legend(&side, &png::class_legend(), title),
                    &seq_dir.join(format!("frame_{k:06}.png")),
                )?;
            }
        }
        let report = audit.report();
        png::save_atomic(&reliability_plot(&report), &seq_dir.join("reliability.png"))?;
        results.push(SequenceAudit {
            sequence: name,
            frames: frames.len(),
            reference_frames_per_s: rate,
            audit: report,
        });
    }
    png::write_atomic(&out.join("audit.json"), &serde_json::to_string_pretty(&results)?)?;
    Ok(results)
}

/// Error rate per uncertainty bin as bars, with the cell count written over each.
fn reliability_plot(report: &AuditReport) -> RgbImage {
    let (w, h, margin) = (520u32, 300u32, 40u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let bins = report.reliability.len() as u32;
    let bar_w = (w - 2 * margin) / bins;
    for (b, (_, cells, rate)) in report.reliability.iter().enumerate() {
        let Some(rate) = rate else { continue };
        let height = (rate * (h - 2 * margin) as f64) as u32;
        for x in 0..bar_w - 4 {
            for y in 0..height {
                img.put_pixel(margin + b as u32 * bar_w + x, h - margin - y, Rgb([200, 60, 60]));
            }
        }
        png::draw_text(
            &mut img,
            margin + b as u32 * bar_w,
            h - margin - height - 10,
            &format!("{}", cells),
            1,
            [0, 0, 0],
        );
    }
    for x in margin..w - margin {
        img.put_pixel(x, h - margin, Rgb([0, 0, 0]));
    }
    png::draw_text(
        &mut img,
        margin,
        8,
        "pseudo-label error rate per uncertainty bin (0 .. 1)",
        1,
        [0, 0, 0],
    );
    png::draw_text(&mut img, margin, h - margin + 10, "u = 0", 1, [0, 0, 0]);
    png::draw_text(&mut img, w - margin - 40, h - margin + 10, "u = 1", 1, [0, 0, 0]);
    if let Some(a) = report.uncertainty_auroc {
        png::draw_text(
            &mut img,
            margin,
            22,
            &format!("AUROC of u for errors: {a:.3}"),
            1,
            [0, 0, 0],
        );
    }
    img
}

pub fn print(results: &[SequenceAudit], out: &Path) {
    let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{:.1}", 100.0 * v));
    println!(
        "{:<10} {:>6} {:>10} {:>10} {:>10} {:>10} {:>7} {:>8}",
        "sequence", "frames", "acc/agg %", "mIoU/agg", "acc/world", "mIoU/world", "AUROC", "ref fr/s"
    );
    for r in results {
        let a = &r.audit;
        println!(
            "{:<10} {:>6} {:>10} {:>10} {:>10} {:>10} {:>7} {:>8.0}",
            r.sequence,
            r.frames,
            pct(a.accuracy_vs_exact_aggregated),
            pct(a.mean_iou_vs_exact_aggregated),
            pct(a.accuracy_vs_world),
            pct(a.mean_iou_vs_world),
            a.uncertainty_auroc.map_or("n/a".into(), |v| format!("{v:.3}")),
            r.reference_frames_per_s
        );
    }
    println!("wrote {}/audit.json and per-sequence PNGs", out.display());
}
