//! Predicting a split's frames from one scan and one image each, and scoring against the pseudo
//! truth (the paper's protocol) and the exact truth.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;
use sim::{BevGrid, Class, UNKNOWN_LABEL};
use ufo::ConfusionMatrix;
use ufo::nn::fusion::{FusionNet, Geometry};
use ufo::voxel::{Augment, voxelise};

use crate::pipeline::split::SplitFrame;
use crate::progress::bar;
use crate::report::{Latency, latency, png};

/// Scores of one method against one truth, and the confusion matrix they come from (so
/// that anyone can re-score).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Score {
    pub accuracy: Option<f64>,
    /// Mean IoU over the classes present in truth or prediction (absent ones are n/a).
    pub mean_iou: Option<f64>,
    /// Mean IoU over all 10 classes, absent ones at 0 (semantic-kitti-api's convention).
    pub mean_iou_all_classes: Option<f64>,
    /// Mean precision: what BEVNet's code calls "acc".
    pub mean_precision: Option<f64>,
    /// Per class (Table I order); `None` where the class is absent from truth and prediction.
    pub iou: Vec<Option<f64>>,
    pub cells: u64,
    /// `confusion[truth][prediction]` cell counts.
    pub confusion: ConfusionMatrix,
}

impl Score {
    pub fn of(m: &ConfusionMatrix) -> Score {
        Score {
            accuracy: m.overall_accuracy(),
            mean_iou: m.mean_iou(),
            mean_iou_all_classes: m.mean_iou_all_classes(),
            mean_precision: m.mean_precision(),
            iou: Class::ALL.iter().map(|&c| m.iou(c)).collect(),
            cells: m.total(),
            confusion: m.clone(),
        }
    }
}

/// The confusion matrices of one method against every truth, like for like.
///
/// - `pseudo`: the pseudo truth on the observed cells (pseudo-label and world truth known):
///   the paper's protocol;
/// - `exact_observed`: the exact world truth on the same cells (the headline exact row);
/// - `exact_unobserved`: the exact world truth on the cells no pseudo-label covers (scene
///   completion: nothing supervised them);
/// - `exact_aggregated`: the exact aggregated truth (the paper's aggregation with exact point
///   labels) on its own labelled cells, when recorded.
#[derive(Clone, Debug, Default)]
pub struct Matrices {
    pub pseudo: ConfusionMatrix,
    pub exact_observed: ConfusionMatrix,
    pub exact_unobserved: ConfusionMatrix,
    pub exact_aggregated: ConfusionMatrix,
}

impl Matrices {
    /// Adds one frame: the prediction against its pseudo-labels, the exact world truth and
    /// the exact aggregated truth.
    pub fn add(&mut self, pred: &[u8], pseudo: &[u8], world: Option<&[u8]>, aggregated: Option<&[u8]>) {
        match world {
            Some(world) => {
                let observed: Vec<u8> = pseudo
                    .iter()
                    .zip(world)
                    .map(|(&p, &w)| if w == UNKNOWN_LABEL { UNKNOWN_LABEL } else { p })
                    .collect();
                let world_observed: Vec<u8> = pseudo
                    .iter()
                    .zip(world)
                    .map(|(&p, &w)| if p == UNKNOWN_LABEL { UNKNOWN_LABEL } else { w })
                    .collect();
                let world_unobserved: Vec<u8> = pseudo
                    .iter()
                    .zip(world)
                    .map(|(&p, &w)| if p == UNKNOWN_LABEL { w } else { UNKNOWN_LABEL })
                    .collect();
                self.pseudo.add(&observed, pred);
                self.exact_observed.add(&world_observed, pred);
                self.exact_unobserved.add(&world_unobserved, pred);
            }
            None => self.pseudo.add(pseudo, pred),
        }
        if let Some(a) = aggregated {
            self.exact_aggregated.add(a, pred);
        }
    }
}

/// A method's scores against every truth (see [`Matrices`]).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Scores {
    pub pseudo: Score,
    pub exact_observed: Score,
    pub exact_unobserved: Score,
    pub exact_aggregated: Option<Score>,
}

impl Scores {
    pub fn of(m: &Matrices) -> Scores {
        Scores {
            pseudo: Score::of(&m.pseudo),
            exact_observed: Score::of(&m.exact_observed),
            exact_unobserved: Score::of(&m.exact_unobserved),
            exact_aggregated: (m.exact_aggregated.total() > 0).then(|| Score::of(&m.exact_aggregated)),
        }
    }

    /// The protocol bias: mIoU against pseudo truth minus mIoU against exact truth, same cells.
    pub fn protocol_bias(&self) -> Option<f64> {
        Some(self.pseudo.mean_iou? - self.exact_observed.mean_iou?)
    }
}

/// What `predict` reports (also `predict.json`).
#[derive(Debug, Serialize)]
pub struct PredictSummary {
    pub method: String,
    pub frames: usize,
    pub scores: Scores,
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
    let mut matrices = Matrices::default();
    let mut classes: std::collections::BTreeMap<&str, (Vec<u32>, Vec<Vec<u8>>)> = Default::default();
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
        matrices.add(
            &pred,
            &f.sample.labels,
            f.exact.as_deref(),
            f.exact_aggregated.as_deref(),
        );
        if let Some(exact) = &f.exact
            && f.index % 25 == 0
        {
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
        let seq = classes.entry(f.sequence.as_str()).or_default();
        seq.0.push(f.index as u32);
        seq.1.push(pred);
        b.inc(1);
    }
    b.finish_and_clear();
    // Every prediction, to re-score: PREDICTIONS/SEQUENCE.safetensors.
    for (seq, (index, maps)) in &classes {
        ufo::pseudo::labels::save_classes(&out.join(format!("{seq}.safetensors")), grid, index, maps)?;
    }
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
        scores: Scores::of(&matrices),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_score_the_same_cells_and_unobserved_cells_apart() {
        let u = UNKNOWN_LABEL;
        // Four cells: observed (pseudo and world known), unobserved (pseudo unknown),
        // outside the world (world unknown), observed.
        let pseudo = [3, u, 4, 4];
        let world = [3, 5, u, 3];
        let pred = [3, 5, 4, 4];
        let mut m = Matrices::default();
        m.add(&pred, &pseudo, Some(&world), None);
        assert_eq!(m.pseudo.total(), 2, "pseudo rows on observed cells only");
        assert_eq!(m.exact_observed.total(), 2, "the same cells");
        assert_eq!(m.exact_unobserved.total(), 1);
        assert_eq!(m.pseudo.counts[4][4], 1);
        assert_eq!(m.exact_observed.counts[3][4], 1, "pseudo said 4 where the world is 3");
        assert_eq!(m.exact_unobserved.counts[5][5], 1);
        let s = Scores::of(&m);
        // Pseudo: 2 of 2 right; exact: 1 of 2.
        assert_eq!(s.pseudo.accuracy, Some(1.0));
        assert_eq!(s.exact_observed.accuracy, Some(0.5));
        assert!(s.protocol_bias().expect("bias") > 0.0);
    }
}
