//! A method (a network variant and its loss) trained with several seeds and scored on the
//! evaluation frames: every seed's scores, and their mean and spread per truth.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use sim::Class;
use ufo::nn::fusion::Variant;

use crate::pipeline::predict::{PredictSummary, Score, predict_on};
use crate::pipeline::run::Prepared;
use crate::pipeline::train::{TrainOptions, TrainSummary, load_model, train_on};
use crate::pipeline::workers;

/// Mean and sample standard deviation over seeds (`std` needs two values).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Stat {
    pub mean: Option<f64>,
    pub std: Option<f64>,
    /// Seeds that gave a value.
    pub n: usize,
}

impl Stat {
    pub fn of(values: impl IntoIterator<Item = Option<f64>>) -> Stat {
        let v: Vec<f64> = values.into_iter().flatten().collect();
        let n = v.len();
        if n == 0 {
            return Stat::default();
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let std = (n > 1).then(|| (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt());
        Stat {
            mean: Some(mean),
            std,
            n,
        }
    }
}

/// Whether `a` leads `b`: by more than both spreads.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Lead {
    /// `a - b` exceeds both standard deviations.
    Leads,
    /// `b - a` exceeds both.
    Trails,
    /// The difference is within a spread (or a spread is unknown).
    Within,
}

impl Lead {
    pub fn of(a: &Stat, b: &Stat) -> Lead {
        let (Some(ma), Some(mb), Some(sa), Some(sb)) = (a.mean, b.mean, a.std, b.std) else {
            return Lead::Within;
        };
        let d = ma - mb;
        if d > sa.max(sb) {
            Lead::Leads
        } else if -d > sa.max(sb) {
            Lead::Trails
        } else {
            Lead::Within
        }
    }
}

/// One truth's scores over seeds.
#[derive(Clone, Debug, Serialize)]
pub struct RowStats {
    pub accuracy: Stat,
    pub mean_iou: Stat,
    pub mean_iou_truth_classes: Stat,
    pub mean_iou_all_classes: Stat,
    pub iou: Vec<Stat>,
}

impl RowStats {
    pub fn of<'a>(scores: impl Iterator<Item = &'a Score> + Clone) -> RowStats {
        RowStats {
            accuracy: Stat::of(scores.clone().map(|s| s.accuracy)),
            mean_iou: Stat::of(scores.clone().map(|s| s.mean_iou)),
            mean_iou_truth_classes: Stat::of(scores.clone().map(|s| s.mean_iou_truth_classes)),
            mean_iou_all_classes: Stat::of(scores.clone().map(|s| s.mean_iou_all_classes)),
            iou: (0..Class::COUNT)
                .map(|k| Stat::of(scores.clone().map(|s| s.iou[k])))
                .collect(),
        }
    }
}

/// One seed's training and prediction.
#[derive(Debug, Serialize)]
pub struct SeedRun {
    pub seed: u64,
    pub train: TrainSummary,
    pub predict: PredictSummary,
}

/// A method over its seeds.
#[derive(Debug, Serialize)]
pub struct MethodResult {
    /// `ufo`, `lidar_only`, `ufo_plain`, ...
    pub method: String,
    pub variant: Variant,
    pub uncertainty_weighted: bool,
    pub seeds: Vec<SeedRun>,
    pub pseudo: RowStats,
    pub exact_observed: RowStats,
    /// The exact world truth on the observed cells the frame's own scan has a point in.
    pub exact_scan: Option<RowStats>,
    pub exact_unobserved: RowStats,
    pub exact_aggregated: Option<RowStats>,
    /// mIoU against pseudo truth minus against exact truth, same cells.
    pub protocol_bias: Stat,
    /// Every seed's validation loss flattened.
    pub converged: bool,
}

/// The name of a method.
pub fn method_name(variant: Variant, weighted: bool) -> String {
    format!("{}{}", variant.name(), if weighted { "" } else { "_plain" })
}

/// The training seed of repeat `k`.
pub fn seed(k: usize) -> u64 {
    7 + 1000 * k as u64
}

/// Trains `seeds` networks of each of `methods` (variant, Eq. 5 weighting) and predicts the
/// evaluation frames with each: `models/METHOD/seed-S/`, `predictions/METHOD/seed-S/`. The
/// trainings run side by side ([`workers::run_each`]: on 2 cores, two at a time on one core
/// each); the predictions follow one after the other on the whole machine, so that their
/// latencies are those of a network alone.
pub fn train_and_predict(
    p: &Prepared,
    out: &Path,
    methods: &[(Variant, bool)],
    steps: usize,
    batch: usize,
    class_weights: f32,
    seeds: usize,
) -> Result<Vec<MethodResult>> {
    let jobs: Vec<(Variant, bool, u64)> = methods
        .iter()
        .flat_map(|&(variant, weighted)| (0..seeds).map(move |k| (variant, weighted, seed(k))))
        .collect();
    let model_dir = |variant, weighted, seed: u64| {
        out.join("models")
            .join(method_name(variant, weighted))
            .join(format!("seed-{seed}"))
    };
    let mut trained = workers::run_each(jobs.len(), |j| {
        let (variant, weighted, seed) = jobs[j];
        let opt = TrainOptions {
            variant,
            uncertainty_weighted: weighted,
            steps: Some(steps),
            batch: Some(batch),
            class_weights: Some(class_weights),
            seed,
            crop: p.crop,
        };
        let dir = model_dir(variant, weighted, seed);
        let go = || train_on(&p.train_frames, &p.validation_frames, &p.grid, &p.seg, &dir, &opt);
        match go() {
            // This job made its recordings and pseudo-labels afresh: a checkpoint left by a run
            // of another configuration or on other frames is stale, not an interrupted training
            // of this one (which resumes).
            Err(e) if is_stale_checkpoint(&e) => {
                let checkpoint = dir.join("checkpoint");
                crate::progress::line(&format!(
                    "{}: a checkpoint of another configuration, of other frames or of another version, left by an earlier run: starting over",
                    checkpoint.display()
                ));
                std::fs::remove_dir_all(&checkpoint).with_context(|| format!("removing {}", checkpoint.display()))?;
                go()
            }
            other => other,
        }
    })?
    .into_iter();
    let mut results = Vec::new();
    for &(variant, weighted) in methods {
        let method = method_name(variant, weighted);
        let mut runs = Vec::new();
        for k in 0..seeds {
            let seed = seed(k);
            let train = trained.next().context("a training per method and seed")?;
            let model = load_model(&model_dir(variant, weighted, seed))?;
            let pred_dir = out.join("predictions").join(&method).join(format!("seed-{seed}"));
            // Every seed's maps stay (about 1 MB each): the report scores them all on the
            // reference's cells; the first seed's go to the results MCAP.
            let predict = predict_on(&p.eval_frames, &p.grid, &model, &method, &pred_dir)?;
            runs.push(SeedRun { seed, train, predict });
        }
        results.push(method_result(method, variant, weighted, runs));
    }
    Ok(results)
}

/// A method's scores over its seeds' runs.
fn method_result(method: String, variant: Variant, weighted: bool, runs: Vec<SeedRun>) -> MethodResult {
    let scores = || runs.iter().map(|r| &r.predict.scores);
    let aggregated: Vec<&Score> = scores().filter_map(|s| s.exact_aggregated.as_ref()).collect();
    let scan: Vec<&Score> = scores().filter_map(|s| s.exact_scan.as_ref()).collect();
    MethodResult {
        method,
        variant,
        uncertainty_weighted: weighted,
        pseudo: RowStats::of(scores().map(|s| &s.pseudo)),
        exact_observed: RowStats::of(scores().map(|s| &s.exact_observed)),
        exact_scan: (scan.len() == runs.len()).then(|| RowStats::of(scan.iter().copied())),
        exact_unobserved: RowStats::of(scores().map(|s| &s.exact_unobserved)),
        exact_aggregated: (aggregated.len() == runs.len()).then(|| RowStats::of(aggregated.iter().copied())),
        protocol_bias: Stat::of(scores().map(|s| s.protocol_bias())),
        converged: runs.iter().all(|r| r.train.report.plateaued),
        seeds: runs,
    }
}

/// A training refused because its checkpoint was written with another configuration, on
/// other frames or by another version.
fn is_stale_checkpoint(e: &anyhow::Error) -> bool {
    use ufo::train::TrainError;
    matches!(
        e.downcast_ref::<TrainError>(),
        Some(TrainError::ConfigChanged { .. } | TrainError::DataChanged { .. } | TrainError::OtherVersion { .. })
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_and_leads_by_hand() {
        let s = Stat::of([Some(0.4), Some(0.5), None, Some(0.6)]);
        assert_eq!(s.n, 3);
        assert!((s.mean.expect("mean") - 0.5).abs() < 1e-12);
        assert!((s.std.expect("std") - 0.1).abs() < 1e-12);
        assert_eq!(Stat::of([Some(0.3)]).std, None);
        let a = Stat {
            mean: Some(0.50),
            std: Some(0.02),
            n: 3,
        };
        let b = Stat {
            mean: Some(0.45),
            std: Some(0.03),
            n: 3,
        };
        assert_eq!(Lead::of(&a, &b), Lead::Leads);
        assert_eq!(Lead::of(&b, &a), Lead::Trails);
        let close = Stat {
            mean: Some(0.48),
            std: Some(0.03),
            n: 3,
        };
        assert_eq!(Lead::of(&a, &close), Lead::Within, "0.02 is within 0.03");
        assert_eq!(Lead::of(&a, &Stat::of([Some(0.1)])), Lead::Within, "no spread, no lead");
    }
}
