//! Scores: confusion matrix, IoU per class, mIoU, overall accuracy (Eq. of section IV-A-3, as
//! semantic-kitti-api's `np_ioueval.py`), and BEVNet's mean precision.

use sim::{Class, UNKNOWN_LABEL};

/// K x K counts: `counts[truth][prediction]`.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ConfusionMatrix {
    pub counts: [[u64; Class::COUNT]; Class::COUNT],
}

impl Default for ConfusionMatrix {
    fn default() -> Self {
        ConfusionMatrix {
            counts: [[0; Class::COUNT]; Class::COUNT],
        }
    }
}

impl ConfusionMatrix {
    /// Adds cell pairs; cells whose truth or prediction is unknown are skipped.
    pub fn add(&mut self, truth: &[u8], prediction: &[u8]) {
        assert_eq!(
            truth.len(),
            prediction.len(),
            "truth and prediction cover the same cells"
        );
        for (&t, &p) in truth.iter().zip(prediction) {
            if t == UNKNOWN_LABEL || p == UNKNOWN_LABEL || t as usize >= Class::COUNT || p as usize >= Class::COUNT {
                continue;
            }
            self.counts[t as usize][p as usize] += 1;
        }
    }

    /// Merges another matrix.
    pub fn merge(&mut self, other: &ConfusionMatrix) {
        for t in 0..Class::COUNT {
            for p in 0..Class::COUNT {
                self.counts[t][p] += other.counts[t][p];
            }
        }
    }

    fn tp_fp_fn(&self, k: usize) -> (u64, u64, u64) {
        let tp = self.counts[k][k];
        let fp = (0..Class::COUNT).map(|t| self.counts[t][k]).sum::<u64>() - tp;
        let fn_ = self.counts[k].iter().sum::<u64>() - tp;
        (tp, fp, fn_)
    }

    /// IoU_k = TP / (TP + FP + FN); `None` for a class absent from both truth and prediction.
    pub fn iou(&self, class: Class) -> Option<f64> {
        let (tp, fp, fn_) = self.tp_fp_fn(class.index() as usize);
        let denom = tp + fp + fn_;
        (denom > 0).then(|| tp as f64 / denom as f64)
    }

    /// Mean IoU over the classes that have one (absent classes are not scored as 0 or 1).
    pub fn mean_iou(&self) -> Option<f64> {
        mean(Class::ALL.iter().filter_map(|&c| self.iou(c)))
    }

    /// Mean IoU over the classes the truth has cells of: the same classes for every method
    /// scored against that truth on those cells, whatever each predicts. A class only
    /// predicted still costs its false positives (they are false negatives of the classes the
    /// truth has there), but does not change which classes the mean runs over: with
    /// [`ConfusionMatrix::mean_iou`] 7 cells of a class the truth lacks, of 1.28 million, add
    /// a 0 to the mean (a pseudo-label audit went from 38.8 to 34.9 on them).
    pub fn mean_iou_truth_classes(&self) -> Option<f64> {
        mean(
            (0..Class::COUNT)
                .filter(|&k| self.counts[k].iter().sum::<u64>() > 0)
                .filter_map(|k| self.iou(Class::ALL[k])),
        )
    }

    /// Mean IoU over all K classes, an absent class counting 0: semantic-kitti-api's
    /// convention (`np_ioueval.py` divides by `union + 1e-15`). `None` when nothing was scored.
    pub fn mean_iou_all_classes(&self) -> Option<f64> {
        (self.total() > 0)
            .then(|| Class::ALL.iter().map(|&c| self.iou(c).unwrap_or(0.0)).sum::<f64>() / Class::COUNT as f64)
    }

    /// Overall accuracy: sum TP / sum (TP + FP) = correct cells / scored cells.
    pub fn overall_accuracy(&self) -> Option<f64> {
        let total: u64 = self.counts.iter().flatten().sum();
        let tp: u64 = (0..Class::COUNT).map(|k| self.counts[k][k]).sum();
        (total > 0).then(|| tp as f64 / total as f64)
    }

    /// Mean precision over predicted classes: what BEVNet's code reports as "acc".
    pub fn mean_precision(&self) -> Option<f64> {
        mean((0..Class::COUNT).filter_map(|k| {
            let (tp, fp, _) = self.tp_fp_fn(k);
            (tp + fp > 0).then(|| tp as f64 / (tp + fp) as f64)
        }))
    }

    /// Cells scored.
    pub fn total(&self) -> u64 {
        self.counts.iter().flatten().sum()
    }
}

/// The mean of `values`, `None` when there are none (the per-class means above).
fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = values.collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Area under the ROC curve of `score` for predicting `positive` (ties count one half).
/// `None` when there are no positives or no negatives.
pub fn auroc(score: &[f32], positive: &[bool]) -> Option<f64> {
    let mut pairs: Vec<(f32, bool)> = score.iter().copied().zip(positive.iter().copied()).collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (n_pos, n_neg) = (
        pairs.iter().filter(|p| p.1).count() as f64,
        pairs.iter().filter(|p| !p.1).count() as f64,
    );
    if n_pos == 0.0 || n_neg == 0.0 {
        return None;
    }
    // Mann-Whitney U with average ranks over ties.
    let mut rank_sum = 0.0f64;
    let mut i = 0;
    while i < pairs.len() {
        let mut j = i;
        while j < pairs.len() && pairs[j].0 == pairs[i].0 {
            j += 1;
        }
        let avg_rank = (i + j + 1) as f64 / 2.0; // ranks are 1-based: (i+1 + j) / 2
        rank_sum += avg_rank * pairs[i..j].iter().filter(|p| p.1).count() as f64;
        i = j;
    }
    Some((rank_sum - n_pos * (n_pos + 1.0) / 2.0) / (n_pos * n_neg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn semantic_kitti_api_example() {
        // 7x7 grid; truth class 1 at [2:4, 2:4], prediction class 1 at [3:5, 3:5].
        let (mut truth, mut pred) = (vec![0u8; 49], vec![0u8; 49]);
        for r in 2..4 {
            for c in 2..4 {
                truth[r * 7 + c] = 1;
            }
        }
        for r in 3..5 {
            for c in 3..5 {
                pred[r * 7 + c] = 1;
            }
        }
        let mut m = ConfusionMatrix::default();
        m.add(&truth, &pred);
        assert!((m.iou(Class::Void).expect("0") - 42.0 / 48.0).abs() < 1e-12);
        assert!((m.iou(Class::Dynamic).expect("1") - 1.0 / 7.0).abs() < 1e-12);
        assert!((m.overall_accuracy().expect("acc") - 43.0 / 49.0).abs() < 1e-12);
        // Classes absent from both are n/a, not 0 or 1.
        assert_eq!(m.iou(Class::Bush), None);
        assert!((m.mean_iou().expect("miou") - (42.0 / 48.0 + 1.0 / 7.0) / 2.0).abs() < 1e-12);
        // The truth has both classes here, so the same mean.
        assert!((m.mean_iou_truth_classes().expect("truth") - (42.0 / 48.0 + 1.0 / 7.0) / 2.0).abs() < 1e-12);
        // semantic-kitti-api averages over every class, absent ones at 0.
        assert!((m.mean_iou_all_classes().expect("all") - (42.0 / 48.0 + 1.0 / 7.0) / 10.0).abs() < 1e-12);
        // Mean precision: class 0: 42/45, class 1: 1/4.
        assert!((m.mean_precision().expect("mp") - (42.0 / 45.0 + 0.25) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_class_only_predicted_counts_its_cells_but_not_in_the_truths_mean() {
        // Truth: 6 grass (4), 4 road (3). Prediction: one grass cell as dynamic (1), one road
        // cell as grass.
        let truth = [4, 4, 4, 4, 4, 4, 3, 3, 3, 3];
        let pred = [4, 4, 4, 4, 4, 1, 3, 3, 3, 4];
        let mut m = ConfusionMatrix::default();
        m.add(&truth, &pred);
        let (grass, road) = (5.0 / 7.0, 3.0 / 4.0);
        assert!((m.iou(Class::Grass).expect("grass") - grass).abs() < 1e-12);
        assert!((m.iou(Class::Road).expect("road") - road).abs() < 1e-12);
        assert_eq!(m.iou(Class::Dynamic), Some(0.0));
        assert!((m.mean_iou().expect("present") - (grass + road) / 3.0).abs() < 1e-12);
        assert!((m.mean_iou_truth_classes().expect("truth") - (grass + road) / 2.0).abs() < 1e-12);
        assert!((m.mean_iou_all_classes().expect("all") - (grass + road) / 10.0).abs() < 1e-12);
        assert_eq!(ConfusionMatrix::default().mean_iou_truth_classes(), None);
    }

    #[test]
    fn unknown_cells_are_not_scored() {
        let mut m = ConfusionMatrix::default();
        m.add(&[UNKNOWN_LABEL, 3, 3], &[3, UNKNOWN_LABEL, 3]);
        assert_eq!(m.total(), 1);
    }

    #[test]
    fn auroc_by_hand() {
        assert_eq!(auroc(&[0.1, 0.2, 0.8, 0.9], &[false, false, true, true]), Some(1.0));
        assert_eq!(auroc(&[0.9, 0.8, 0.2, 0.1], &[false, false, true, true]), Some(0.0));
        assert_eq!(auroc(&[0.5, 0.5], &[true, false]), Some(0.5));
        assert_eq!(auroc(&[0.3], &[true]), None);
    }
}
