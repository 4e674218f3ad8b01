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
    /// Mean IoU over the classes the truth has cells of: the same classes for every method
    /// (a class only predicted is not added to the mean as a 0). Absent from files written
    /// before it existed.
    #[serde(default)]
    pub mean_iou_truth_classes: Option<f64>,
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
            mean_iou_truth_classes: m.mean_iou_truth_classes(),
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
/// - `exact_scan`: the exact world truth on those of them that the frame's own scan has a
///   point in (after the height crop: the network's input cells). The pseudo-label of a frame
///   aggregates the scans of its window, so most observed cells are cells only other scans
///   hit, which the network, seeing one scan, completes; this row is what it does where its
///   input is. Scored when the frames' scans are given;
/// - `exact_unobserved`: the exact world truth on the cells no pseudo-label covers (scene
///   completion: nothing supervised them);
/// - `exact_aggregated`: the exact aggregated truth (the paper's aggregation with exact point
///   labels) on its own labelled cells, when recorded.
#[derive(Clone, Debug, Default)]
pub struct Matrices {
    pub pseudo: ConfusionMatrix,
    pub exact_observed: ConfusionMatrix,
    pub exact_scan: ConfusionMatrix,
    pub exact_unobserved: ConfusionMatrix,
    pub exact_aggregated: ConfusionMatrix,
}

impl Matrices {
    /// Adds one frame: the prediction against its pseudo-labels, the exact world truth and
    /// the exact aggregated truth; `scan` marks the cells the frame's own scan has a point in.
    pub fn add(
        &mut self,
        pred: &[u8],
        pseudo: &[u8],
        world: Option<&[u8]>,
        aggregated: Option<&[u8]>,
        scan: Option<&[bool]>,
    ) {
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
                if let Some(scan) = scan {
                    let world_scan: Vec<u8> = world_observed
                        .iter()
                        .zip(scan)
                        .map(|(&w, &hit)| if hit { w } else { UNKNOWN_LABEL })
                        .collect();
                    self.exact_scan.add(&world_scan, pred);
                }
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
    /// Absent where no scan was given (and in `metrics.json` files written before it existed).
    #[serde(default)]
    pub exact_scan: Option<Score>,
    pub exact_unobserved: Score,
    pub exact_aggregated: Option<Score>,
}

impl Scores {
    pub fn of(m: &Matrices) -> Scores {
        Scores {
            pseudo: Score::of(&m.pseudo),
            exact_observed: Score::of(&m.exact_observed),
            exact_scan: (m.exact_scan.total() > 0).then(|| Score::of(&m.exact_scan)),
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
    /// The predicted classes: per sequence, the frame indices and their maps (also in
    /// `SEQUENCE.safetensors`).
    #[serde(skip)]
    pub predictions: Predictions,
}

/// Per sequence, the frame indices and the class maps predicted for them.
pub type Predictions = std::collections::BTreeMap<String, (Vec<u32>, Vec<Vec<u8>>)>;

/// The cells of `grid` (row-major, rows along x) that hold an active voxel of `v` (one scan):
/// the cells the network has input in. The voxel grid is the BEV grid of the preset.
fn input_cells(v: &ufo::voxel::Voxels, grid: &BevGrid) -> Vec<bool> {
    let (rows, cols) = (grid.rows(), grid.cols());
    let mut hit = vec![false; rows * cols];
    for &[_, x, y, _] in &v.coords {
        if (0..rows as i32).contains(&x) && (0..cols as i32).contains(&y) {
            hit[x as usize * cols + y as usize] = true;
        }
    }
    hit
}

/// A reference without a network, scored like the networks: its class maps, the cells it
/// labels itself, and its scores on the rows' cells.
#[derive(Clone, Debug, Serialize)]
pub struct ReferenceScores {
    /// What it is, for a report.
    pub method: String,
    pub frames: usize,
    /// The class its unlabelled cells get (the most frequent of the training pseudo-labels).
    pub fallback: Class,
    /// Share of the cells of the `exact, the scan's own cells` row that it labels itself (the
    /// rest get the fallback).
    pub own_share_scan_cells: Option<f64>,
    /// The same over the observed cells (the headline exact row's).
    pub own_share_observed: Option<f64>,
    pub scores: Scores,
    /// Against the exact world truth on the observed cells it labels itself (no fallback):
    /// the reference first, then each method over its seeds on the same cells.
    pub own_cells: Vec<(String, crate::pipeline::methods::RowStats)>,
}

/// The observed cells of a frame (pseudo-label and world truth known) that `labels` labels.
pub fn own_observed_cells(f: &SplitFrame, labels: &[u8]) -> Vec<bool> {
    labels
        .iter()
        .enumerate()
        .map(|(k, &c)| {
            c != UNKNOWN_LABEL
                && f.sample.labels[k] != UNKNOWN_LABEL
                && f.exact.as_ref().is_some_and(|e| e[k] != UNKNOWN_LABEL)
        })
        .collect()
}

/// `predictions` (one class map per frame) against each frame's exact world truth on its
/// `cells`.
pub fn score_on_cells(frames: &[SplitFrame], predictions: &[&[u8]], cells: &[Vec<bool>]) -> Score {
    let mut m = ConfusionMatrix::default();
    for ((f, pred), cells) in frames.iter().zip(predictions).zip(cells) {
        let Some(world) = &f.exact else { continue };
        let truth: Vec<u8> = world
            .iter()
            .zip(cells)
            .map(|(&w, &c)| if c { w } else { UNKNOWN_LABEL })
            .collect();
        m.add(&truth, pred);
    }
    Score::of(&m)
}

/// Scores `labels` (one class map per evaluation frame, `UNKNOWN_LABEL` where it has none) on
/// the cells of every row of the networks' ([`Matrices`]; the scan's cells are those of
/// `voxel`, the networks' input), its unknown cells given `fallback`: every row's cells are
/// the same for it as for the networks, and a cell it leaves open costs what a wrong class
/// costs, not nothing.
pub fn score_reference(
    frames: &[SplitFrame],
    labels: &[Vec<u8>],
    fallback: Class,
    voxel: &ufo::voxel::VoxelConfig,
    grid: &BevGrid,
    method: &str,
) -> Result<ReferenceScores> {
    anyhow::ensure!(
        frames.len() == labels.len(),
        "{method}: {} class maps for {} frames",
        labels.len(),
        frames.len()
    );
    let mut matrices = Matrices::default();
    let (mut own, mut scan_cells, mut own_observed, mut observed) = (0u64, 0u64, 0u64, 0u64);
    for (f, l) in frames.iter().zip(labels) {
        anyhow::ensure!(
            l.len() == grid.len(),
            "{method}: {} frame {}: {} cells, the grid has {}",
            f.sequence,
            f.index,
            l.len(),
            grid.len()
        );
        let v = voxelise(voxel, &[(&f.sample.scan, Augment::default())]);
        let hit = input_cells(&v, grid);
        for (k, &c) in l.iter().enumerate() {
            let known = f.sample.labels[k] != UNKNOWN_LABEL && f.exact.as_ref().is_none_or(|e| e[k] != UNKNOWN_LABEL);
            if known {
                observed += 1;
                own_observed += u64::from(c != UNKNOWN_LABEL);
                if hit[k] {
                    scan_cells += 1;
                    own += u64::from(c != UNKNOWN_LABEL);
                }
            }
        }
        let pred: Vec<u8> = l
            .iter()
            .map(|&c| if c == UNKNOWN_LABEL { fallback.index() } else { c })
            .collect();
        matrices.add(
            &pred,
            &f.sample.labels,
            f.exact.as_deref(),
            f.exact_aggregated.as_deref(),
            Some(&hit),
        );
    }
    let share = |a: u64, b: u64| (b > 0).then(|| a as f64 / b as f64);
    let cells: Vec<Vec<bool>> = frames
        .iter()
        .zip(labels)
        .map(|(f, l)| own_observed_cells(f, l))
        .collect();
    let maps: Vec<&[u8]> = labels.iter().map(|l| l.as_slice()).collect();
    let own_score = score_on_cells(frames, &maps, &cells);
    Ok(ReferenceScores {
        own_cells: vec![(
            method.to_string(),
            crate::pipeline::methods::RowStats::of(std::iter::once(&own_score)),
        )],
        method: method.into(),
        frames: frames.len(),
        fallback,
        own_share_scan_cells: share(own, scan_cells),
        own_share_observed: share(own_observed, observed),
        scores: Scores::of(&matrices),
    })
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
            Some(&input_cells(&v, grid)),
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
        predictions: classes.into_iter().map(|(k, v)| (k.to_string(), v)).collect(),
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
        // The frame's scan hits cells 0, 1 and 2, not 3.
        let scan = [true, true, true, false];
        let mut m = Matrices::default();
        m.add(&pred, &pseudo, Some(&world), None, Some(&scan));
        assert_eq!(m.pseudo.total(), 2, "pseudo rows on observed cells only");
        assert_eq!(m.exact_observed.total(), 2, "the same cells");
        assert_eq!(m.exact_unobserved.total(), 1);
        assert_eq!(m.pseudo.counts[4][4], 1);
        assert_eq!(m.exact_observed.counts[3][4], 1, "pseudo said 4 where the world is 3");
        assert_eq!(m.exact_unobserved.counts[5][5], 1);
        // The scan's cells among the observed ones: cell 0 only (1 is unobserved, 2 outside
        // the world, 3 not hit).
        assert_eq!(m.exact_scan.total(), 1);
        assert_eq!(m.exact_scan.counts[3][3], 1);
        let s = Scores::of(&m);
        // Pseudo: 2 of 2 right; exact: 1 of 2; exact on the scan's cells: 1 of 1.
        assert_eq!(s.pseudo.accuracy, Some(1.0));
        assert_eq!(s.exact_observed.accuracy, Some(0.5));
        assert_eq!(s.exact_scan.as_ref().and_then(|s| s.accuracy), Some(1.0));
        // Without scans the row is absent, not empty.
        let mut m = Matrices::default();
        m.add(&pred, &pseudo, Some(&world), None, None);
        assert!(Scores::of(&m).exact_scan.is_none());
        assert!(s.protocol_bias().expect("bias") > 0.0);
    }

    #[test]
    fn input_cells_are_the_pillars_of_the_active_voxels() {
        let grid = BevGrid::for_preset(sim::scenario::PipelinePreset::Ci);
        let cols = grid.cols();
        // Two voxels of one pillar, one at the far corner, one outside the grid.
        let v = ufo::voxel::Voxels {
            batch: 1,
            coords: vec![[0, 1, 2, 0], [0, 1, 2, 3], [0, 127, 127, 1], [0, 128, 0, 0]],
            offsets: Vec::new(),
            gather: Vec::new(),
            image: Vec::new(),
            image_channels: 0,
        };
        let hit = input_cells(&v, &grid);
        let cells: Vec<usize> = (0..hit.len()).filter(|&i| hit[i]).collect();
        assert_eq!(cells, [cols + 2, 127 * cols + 127]);
    }

    /// Hand-built: cell A is observed and hit by the scan, the projection right; cell B is
    /// observed, not hit, the projection open (fallback grass, the world dirt); cell C is
    /// unobserved (no pseudo-label), the projection right. Every row counts its cells as the
    /// networks' do, and B costs a wrong class.
    #[test]
    fn a_reference_scores_the_rows_cells_and_pays_for_open_cells() {
        use sim::scenario::PipelinePreset;
        use ufo::nn::fusion::{NetConfig, Variant};
        use ufo::train::TrainSample;
        use ufo::voxel::ScanInput;
        let grid = BevGrid::for_preset(PipelinePreset::Ci);
        let voxel = NetConfig::preset(PipelinePreset::Ci, 0, Variant::LidarOnly)
            .with_crop(sim::scenario::spec::HeightCrop::Fixed)
            .voxel;
        let cell = |x: f32, y: f32| {
            let (r, c) = grid.cell_of(x, y).expect("in the grid");
            r * grid.cols() + c
        };
        let (a, b, c) = (cell(10.1, 0.1), cell(20.1, 4.1), cell(30.1, -6.1));
        let [road, grass, dirt, tree] = [Class::Road, Class::Grass, Class::Dirt, Class::Tree].map(|k| k.index());
        let mut pseudo = vec![UNKNOWN_LABEL; grid.len()];
        let mut world = vec![UNKNOWN_LABEL; grid.len()];
        let mut projection = vec![UNKNOWN_LABEL; grid.len()];
        (pseudo[a], world[a], projection[a]) = (road, road, road);
        (pseudo[b], world[b]) = (grass, dirt);
        (world[c], projection[c]) = (tree, tree);
        let frame = SplitFrame {
            sequence: "eval_00".into(),
            index: 0,
            stamp_s: 0.0,
            sample: TrainSample {
                scan: ScanInput {
                    points: vec![[10.1, 0.1, -1.5]; 3],
                    pixel: vec![u32::MAX; 3],
                    features: Default::default(),
                },
                uncertainty: vec![0.0; grid.len()],
                labels: pseudo,
            },
            exact: Some(world),
            exact_aggregated: None,
            features_ms: 0.0,
        };
        let frames = [frame];
        let r = score_reference(
            &frames,
            &[projection.clone()],
            Class::Grass,
            &voxel,
            &grid,
            "projection",
        )
        .expect("scores");
        // Its own cells: A only (B is open, C unobserved); a network that says grass there is wrong.
        let cells = [own_observed_cells(&frames[0], &projection)];
        assert_eq!(cells[0].iter().filter(|&&c| c).count(), 1);
        assert_eq!(r.own_cells.len(), 1);
        assert_eq!(r.own_cells[0].1.accuracy.mean, Some(1.0));
        let grass_everywhere = vec![grass; grid.len()];
        let other = score_on_cells(&frames, &[grass_everywhere.as_slice()], &cells);
        assert_eq!((other.cells, other.accuracy), (1, Some(0.0)));
        assert_eq!(other.confusion.counts[road as usize][grass as usize], 1);
        assert_eq!((r.own_share_scan_cells, r.own_share_observed), (Some(1.0), Some(0.5)));
        let sc = &r.scores;
        assert_eq!(
            (sc.pseudo.cells, sc.pseudo.accuracy),
            (2, Some(1.0)),
            "A and B against pseudo"
        );
        assert_eq!((sc.exact_observed.cells, sc.exact_observed.accuracy), (2, Some(0.5)));
        assert_eq!(sc.exact_observed.confusion.counts[dirt as usize][grass as usize], 1);
        let scan = sc.exact_scan.as_ref().expect("the scan's row");
        assert_eq!((scan.cells, scan.accuracy), (1, Some(1.0)), "A only");
        assert_eq!(
            (sc.exact_unobserved.cells, sc.exact_unobserved.accuracy),
            (1, Some(1.0)),
            "C"
        );
        assert!(sc.exact_aggregated.is_none());
        let short = score_reference(&[], &[vec![0; grid.len()]], Class::Grass, &voxel, &grid, "projection");
        assert!(
            short
                .expect_err("one map, no frame")
                .to_string()
                .contains("1 class maps for 0 frames")
        );
    }

    /// A "network" that predicts the pseudo-labels themselves scores, on the headline exact
    /// row, exactly what the pseudo-label audit says of them against the world truth, and on
    /// the exact aggregated row what the audit says against the exact aggregation: the two
    /// score the same cells.
    #[test]
    fn predicting_the_pseudo_labels_scores_the_audit_figures() {
        use ufo::pseudo::aggregate::PseudoLabels;
        use ufo::pseudo::audit::Audit;
        let cells = 4096;
        // Classes 0..10 with unknown cells mixed in, in every truth.
        let draw = |seed: u64, i: usize, unknown_per_16: u64| {
            let r = sim::rng::finalise(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            if r % 16 < unknown_per_16 {
                UNKNOWN_LABEL
            } else {
                ((r >> 8) % Class::COUNT as u64) as u8
            }
        };
        let mut audit = Audit::default();
        let mut m = Matrices::default();
        for frame in 0..5u64 {
            // Pseudo-labels agree with the world on about half the cells.
            let world: Vec<u8> = (0..cells).map(|i| draw(frame * 3 + 1, i, 2)).collect();
            let labels: Vec<u8> = (0..cells)
                .map(|i| {
                    let p = draw(frame * 3 + 2, i, 6);
                    if p != UNKNOWN_LABEL && i % 2 == 0 { world[i] } else { p }
                })
                .collect();
            let aggregated: Vec<u8> = (0..cells).map(|i| draw(frame * 3 + 3, i, 5)).collect();
            let pseudo = PseudoLabels {
                uncertainty: labels
                    .iter()
                    .map(|&l| if l == UNKNOWN_LABEL { 1.0 } else { 0.5 })
                    .collect(),
                points: vec![1; cells],
                labels,
            };
            let exact_aggregated = PseudoLabels {
                labels: aggregated,
                uncertainty: vec![0.0; cells],
                points: vec![1; cells],
            };
            audit.add(&pseudo, &exact_aggregated, &world);
            m.add(
                &pseudo.labels,
                &pseudo.labels,
                Some(&world),
                Some(&exact_aggregated.labels),
                None,
            );
        }
        let report = audit.report();
        let s = Scores::of(&m);
        assert!(report.cells_vs_world > 10_000, "{} cells", report.cells_vs_world);
        assert_eq!(s.exact_observed.cells, report.cells_vs_world);
        assert_eq!(s.exact_observed.confusion.counts, audit.vs_world.counts);
        assert_eq!(s.exact_observed.accuracy, report.accuracy_vs_world);
        assert_eq!(s.exact_observed.mean_iou, report.mean_iou_vs_world);
        assert_eq!(
            s.exact_observed.mean_iou_truth_classes,
            report.mean_iou_vs_world_truth_classes
        );
        let acc = report.accuracy_vs_world.expect("accuracy");
        assert!(acc > 0.5 && acc < 0.6, "about half the cells agree: {acc}");
        let aggregated = s.exact_aggregated.as_ref().expect("aggregated row");
        assert_eq!(aggregated.confusion.counts, audit.vs_exact_aggregated.counts);
        assert_eq!(aggregated.mean_iou, report.mean_iou_vs_exact_aggregated);
        // And against its own pseudo truth it is perfect.
        assert_eq!(s.pseudo.accuracy, Some(1.0));
    }
}
