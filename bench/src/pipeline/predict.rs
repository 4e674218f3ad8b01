//! Predicting a split's frames from one scan and one image each, and scoring against the pseudo
//! truth (the paper's protocol) and the exact truth.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;
use sim::{BevGrid, Class};
use ufo::ConfusionMatrix;
use ufo::nn::fusion::{FusionNet, Geometry};
use ufo::voxel::{Augment, voxelise};

use crate::pipeline::split::SplitFrame;
use crate::progress::bar;
use crate::report::{Latency, latency, png};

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
