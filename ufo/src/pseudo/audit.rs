//! The audit only a simulator can give: pseudo-labels against the exact aggregated truth (the
//! same aggregation fed with exact point labels) and against the exact world truth; and how
//! well the uncertainty predicts errors (AUROC, error rate per uncertainty bin).

use serde::Serialize;
use sim::{Class, UNKNOWN_LABEL};

use crate::metrics::{ConfusionMatrix, auroc};
use crate::pseudo::aggregate::PseudoLabels;

/// Uncertainty bins of the reliability table.
pub const BINS: usize = 10;

/// Accumulates the audit over frames.
#[derive(Clone, Debug, Default)]
pub struct Audit {
    pub vs_exact_aggregated: ConfusionMatrix,
    pub vs_world: ConfusionMatrix,
    scores: Vec<f32>,
    wrong: Vec<bool>,
    bin_cells: [u64; BINS],
    bin_wrong: [u64; BINS],
}

/// Summary numbers of an audit.
#[derive(Clone, Debug, Serialize)]
pub struct AuditReport {
    pub cells_vs_world: u64,
    pub accuracy_vs_exact_aggregated: Option<f64>,
    pub mean_iou_vs_exact_aggregated: Option<f64>,
    pub accuracy_vs_world: Option<f64>,
    pub mean_iou_vs_world: Option<f64>,
    /// The same over the classes the world truth has cells of
    /// ([`ConfusionMatrix::mean_iou_truth_classes`]): a few cells of a class the truth lacks
    /// do not add a 0 to the mean.
    pub mean_iou_vs_world_truth_classes: Option<f64>,
    /// IoU per class against the world truth (`None`: absent from both).
    pub iou_vs_world: Vec<(String, Option<f64>)>,
    /// AUROC of the uncertainty for "the pseudo-label disagrees with the world truth".
    pub uncertainty_auroc: Option<f64>,
    /// (upper edge of the bin, cells, error rate) per uncertainty bin.
    pub reliability: Vec<(f32, u64, Option<f64>)>,
    /// Confusion matrix against the world truth, `[truth][prediction]`.
    pub confusion_vs_world: Vec<Vec<u64>>,
}

impl Audit {
    /// Adds one reference frame.
    pub fn add(&mut self, pseudo: &PseudoLabels, exact_aggregated: &PseudoLabels, world: &[u8]) {
        self.add_without_world(pseudo, exact_aggregated);
        self.vs_world.add(world, &pseudo.labels);
        for ((&p, &u), &w) in pseudo.labels.iter().zip(&pseudo.uncertainty).zip(world) {
            if p == UNKNOWN_LABEL || w == UNKNOWN_LABEL {
                continue;
            }
            let wrong = p != w;
            self.scores.push(u);
            self.wrong.push(wrong);
            let bin = ((u * BINS as f32) as usize).min(BINS - 1);
            self.bin_cells[bin] += 1;
            self.bin_wrong[bin] += wrong as u64;
        }
    }

    /// Adds a frame without a world truth (recorded data, RELLIS-3D): only the comparison with
    /// the exact aggregated truth, the aggregation of the point annotations.
    pub fn add_without_world(&mut self, pseudo: &PseudoLabels, exact_aggregated: &PseudoLabels) {
        self.vs_exact_aggregated.add(&exact_aggregated.labels, &pseudo.labels);
    }

    /// The numbers.
    pub fn report(&self) -> AuditReport {
        AuditReport {
            cells_vs_world: self.vs_world.total(),
            accuracy_vs_exact_aggregated: self.vs_exact_aggregated.overall_accuracy(),
            mean_iou_vs_exact_aggregated: self.vs_exact_aggregated.mean_iou(),
            accuracy_vs_world: self.vs_world.overall_accuracy(),
            mean_iou_vs_world: self.vs_world.mean_iou(),
            mean_iou_vs_world_truth_classes: self.vs_world.mean_iou_truth_classes(),
            iou_vs_world: Class::ALL
                .iter()
                .map(|&c| (c.name().to_string(), self.vs_world.iou(c)))
                .collect(),
            uncertainty_auroc: auroc(&self.scores, &self.wrong),
            reliability: (0..BINS)
                .map(|b| {
                    (
                        (b + 1) as f32 / BINS as f32,
                        self.bin_cells[b],
                        (self.bin_cells[b] > 0).then(|| self.bin_wrong[b] as f64 / self.bin_cells[b] as f64),
                    )
                })
                .collect(),
            confusion_vs_world: self.vs_world.counts.iter().map(|r| r.to_vec()).collect(),
        }
    }
}
