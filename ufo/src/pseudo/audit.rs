//! The audit only a simulator can give: pseudo-labels against the exact aggregated truth (the
//! same aggregation fed with exact point labels) and against the exact world truth; the exact
//! aggregated truth itself against the world truth, on the same cells (what the aggregation
//! costs with a perfect segmenter: the ceiling of any pseudo-label against the world); and how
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
    /// The exact aggregated truth against the world truth, on the cells the pseudo-label knows.
    pub exact_aggregated_vs_world: ConfusionMatrix,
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
    /// The exact aggregated truth (the aggregation of exact point labels) against the world
    /// truth on the same cells as `*_vs_world`: the aggregation's own error, which no segmenter
    /// can remove (the world truth is the top surface of each cell; the aggregation votes over
    /// every return in it, ground under a crown included).
    pub accuracy_exact_aggregated_vs_world: Option<f64>,
    pub mean_iou_exact_aggregated_vs_world: Option<f64>,
    pub iou_exact_aggregated_vs_world: Vec<(String, Option<f64>)>,
    /// `[truth][exact aggregated]`.
    pub confusion_exact_aggregated_vs_world: Vec<Vec<u64>>,
}

impl Audit {
    /// Adds one reference frame.
    pub fn add(&mut self, pseudo: &PseudoLabels, exact_aggregated: &PseudoLabels, world: &[u8]) {
        self.add_without_world(pseudo, exact_aggregated);
        self.vs_world.add(world, &pseudo.labels);
        let known: Vec<u8> = exact_aggregated
            .labels
            .iter()
            .zip(&pseudo.labels)
            .map(|(&e, &p)| if p == UNKNOWN_LABEL { UNKNOWN_LABEL } else { e })
            .collect();
        self.exact_aggregated_vs_world.add(world, &known);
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
            iou_vs_world: per_class(&self.vs_world),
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
            accuracy_exact_aggregated_vs_world: self.exact_aggregated_vs_world.overall_accuracy(),
            mean_iou_exact_aggregated_vs_world: self.exact_aggregated_vs_world.mean_iou(),
            iou_exact_aggregated_vs_world: per_class(&self.exact_aggregated_vs_world),
            confusion_exact_aggregated_vs_world: self
                .exact_aggregated_vs_world
                .counts
                .iter()
                .map(|r| r.to_vec())
                .collect(),
        }
    }
}

fn per_class(m: &ConfusionMatrix) -> Vec<(String, Option<f64>)> {
    Class::ALL.iter().map(|&c| (c.name().to_string(), m.iou(c))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(labels: Vec<u8>) -> PseudoLabels {
        let n = labels.len();
        PseudoLabels {
            labels,
            uncertainty: vec![0.0; n],
            points: vec![1; n],
        }
    }

    /// The exact aggregated truth is scored against the world on the pseudo-label's cells only:
    /// world [0, 0, 1, 1], exact aggregated [0, 1, 1, 1], pseudo-label unknown on cell 1 ->
    /// cells 0, 2, 3 all agree; with cell 1 known -> class 0: TP 1, FN 1 -> IoU 1/2, class 1:
    /// TP 2, FP 1 -> IoU 2/3, accuracy 3/4.
    #[test]
    fn exact_aggregated_vs_world_on_the_pseudo_labels_cells() {
        let (u, world) = (UNKNOWN_LABEL, [0u8, 0, 1, 1]);
        let exact = labels(vec![0, 1, 1, 1]);
        let mut a = Audit::default();
        a.add(&labels(vec![0, u, 1, 0]), &exact, &world);
        let r = a.report();
        assert_eq!(r.accuracy_exact_aggregated_vs_world, Some(1.0));
        assert_eq!(r.mean_iou_exact_aggregated_vs_world, Some(1.0));
        assert_eq!(r.accuracy_vs_world, Some(2.0 / 3.0));
        let mut a = Audit::default();
        a.add(&labels(vec![0, 0, 1, 0]), &exact, &world);
        let r = a.report();
        assert_eq!(r.accuracy_exact_aggregated_vs_world, Some(0.75));
        let m = r.mean_iou_exact_aggregated_vs_world.expect("two classes");
        assert!((m - (0.5 + 2.0 / 3.0) / 2.0).abs() < 1e-12, "{m}");
        assert_eq!(r.confusion_exact_aggregated_vs_world[0][1], 1);
        assert_eq!(r.iou_exact_aggregated_vs_world[0].1, Some(0.5));
    }
}
