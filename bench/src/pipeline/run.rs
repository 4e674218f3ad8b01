//! The whole job on one scenario: simulate, segment and pseudo-label, image features, train UFO
//! and the LiDAR-only baseline, predict the evaluation frames, and the report.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;
use sim::scenario::spec::HeightCrop;
use sim::{BevGrid, Scenario};
use ufo::nn::fusion::Variant;
use ufo::nn::seg2d::SegTrainConfig;
use ufo::train::Keep;

use crate::options::{RunOptions, Split};
use crate::pipeline::methods::{self, MethodResult};
use crate::pipeline::predict::{self, Predictions, ReferenceScores};
use crate::pipeline::pseudo::{self, SequenceAudit};
use crate::pipeline::segmenter::{ImageSegmenter, SegmentationReport};
use crate::pipeline::simulate;
use crate::pipeline::split::{SplitFrame, load_split, load_training, validation_source};
use crate::pipeline::train::TrainSummary;
use crate::report::table::{self, pct, pct_stat};
use crate::report::{Latency, png};

/// `metrics.json`.
#[derive(Serialize)]
struct RunMetrics<'a> {
    scenario: &'a str,
    options: &'a RunOptions,
    /// The steps each network was given (it may stop earlier on a plateau).
    steps: usize,
    simulation_frames_per_s: f64,
    pseudo_label_audit: &'a [SequenceAudit],
    /// Every method over its seeds: per-seed training, scores and confusion matrices.
    methods: Vec<&'a MethodResult>,
    /// All networks' validation losses flattened: the table is a measurement.
    converged: bool,
    /// The image projected through each evaluation frame's own scan, on the same cells.
    reference: &'a ReferenceScores,
    stages: Vec<StageTime>,
}

/// The wall time of one stage of a run.
#[derive(Clone, Debug, Serialize)]
pub struct StageTime {
    pub stage: String,
    pub wall_s: f64,
}

/// The shared first stages of `run`, `ablate` and each sweep cell: simulate, segmentation and
/// pseudo-labels, image features; the training frames split into training and validation.
pub struct Prepared {
    pub seg: ImageSegmenter,
    pub grid: BevGrid,
    /// The height crop of the pseudo-labels and the networks.
    pub crop: HeightCrop,
    pub train_frames: Vec<SplitFrame>,
    /// For the validation loss: the `val_*` sequences' (a world of their own) where there are
    /// any, else held out from the training sequences, the last 15% of each (contiguous)
    /// ([`load_training`]).
    pub validation_frames: Vec<SplitFrame>,
    pub eval_frames: Vec<SplitFrame>,
    pub audit: Vec<SequenceAudit>,
    pub frames: usize,
    pub sim_s: f64,
    pub sim_latency: Vec<Latency>,
    pub stages: Vec<StageTime>,
}

/// Splits each sequence's frames: the last `share` of each (at least one frame of a sequence
/// of four or more) is held out.
pub fn hold_out(frames: Vec<SplitFrame>, share: f64) -> (Vec<SplitFrame>, Vec<SplitFrame>) {
    let mut counts: std::collections::BTreeMap<String, usize> = Default::default();
    for f in &frames {
        *counts.entry(f.sequence.clone()).or_default() += 1;
    }
    let (mut train, mut held) = (Vec::new(), Vec::new());
    let mut seen: std::collections::BTreeMap<String, usize> = Default::default();
    for f in frames {
        let n = counts[&f.sequence];
        let k = seen.entry(f.sequence.clone()).or_default();
        let held_n = if n >= 4 {
            ((n as f64 * share).round() as usize).max(1)
        } else {
            0
        };
        if *k >= n - held_n {
            held.push(f);
        } else {
            train.push(f);
        }
        *k += 1;
    }
    (train, held)
}

/// Recordings carry their exact truth on the grid of the preset they were simulated for: a run
/// on another preset's grid is refused here, before the segmentation network trains, rather
/// than minutes later at the first frame's audit.
fn check_truth_grid(path: &Path, grid: &BevGrid) -> Result<()> {
    let Some(first) = crate::pipeline::recordings::recordings(path)?.into_iter().next() else {
        return Ok(());
    };
    let frames = first.read()?;
    let Some(truth) = frames.first().and_then(|f| f.bev_truth.as_ref()) else {
        return Ok(()); // recorded data: no exact truth grid to match
    };
    let cells = |g: &BevGrid| format!("{} m cells ({} x {})", g.cell_size_m, g.rows(), g.cols());
    anyhow::ensure!(
        truth.grid == *grid,
        "{}: the exact truth is recorded on {}, the run's preset needs {}: run with the preset the \
         recordings were simulated for (`--preset`), or simulate them again with this one (`[pipeline] preset`)",
        first.path.display(),
        cells(&truth.grid),
        cells(grid)
    );
    Ok(())
}

/// `recordings`: run on these (a `simulate` output, MCAP files, RELLIS-3D sequences) instead of
/// simulating the scenario, which then gives the pipeline preset and the height crop only.
pub fn prepare(scenario: &Scenario, out: &Path, opt: &RunOptions, recordings: Option<&Path>) -> Result<Prepared> {
    let mut stages: Vec<StageTime> = Vec::new();
    std::fs::create_dir_all(out)?;
    png::write_atomic(&out.join("scenario.toml"), &scenario.to_toml())?;
    let mut t = Instant::now();
    let mut lap = |name: &str, since: &mut Instant| {
        stages.push(StageTime {
            stage: name.to_string(),
            wall_s: since.elapsed().as_secs_f64(),
        });
        *since = Instant::now();
    };

    let (source, grid, mut frames, sim_s, sim_latency) = match recordings {
        None => {
            eprintln!("[1/5] simulate");
            let sim = simulate::run(scenario, out, false)?;
            crate::report::console::print_simulate(&sim, out);
            let frames: usize = sim.sequences.iter().map(|s| s.frames).sum();
            let sim_s = t.elapsed().as_secs_f64();
            lap("simulate", &mut t);
            (out, None, frames, sim_s, sim.latency)
        }
        Some(path) => {
            eprintln!("[1/5] recordings in {} (not simulated)", path.display());
            let grid = BevGrid::for_preset(scenario.spec.pipeline.preset);
            check_truth_grid(path, &grid)?;
            (path, Some(grid), 0, 0.0, Vec::new())
        }
    };

    eprintln!("[2/5] segmentation and pseudo-labels");
    let pseudo_dir = out.join("pseudo");
    let seg = ImageSegmenter::build(
        opt.segmenter,
        opt.noise,
        opt.seg_steps,
        SegTrainConfig::lean().seed,
        opt.image_features,
        source,
        &pseudo_dir,
    )?;
    let crop = scenario.spec.pipeline.height_crop;
    let audit = pseudo::run(source, &pseudo_dir, &seg, grid, crop, pseudo::Reading::RUN)?;
    if recordings.is_some() {
        frames = audit.iter().map(|a| a.frames).sum();
    }
    crate::report::console::print_audit(&audit, &pseudo_dir);
    lap("segmentation + pseudo-labels", &mut t);

    eprintln!("[3/5] image features");
    let (grid, train_frames, validation_frames) = load_training(source, &pseudo_dir, &seg, opt.train_stride())?;
    let (_, eval_frames) = load_split(source, &pseudo_dir, &seg, Split::Eval, opt.eval_stride())?;
    lap("image features", &mut t);
    Ok(Prepared {
        seg,
        grid,
        crop,
        train_frames,
        validation_frames,
        eval_frames,
        audit,
        frames,
        sim_s,
        sim_latency,
        stages,
    })
}

/// What `run` measured.
pub struct RunResult {
    pub audit: Vec<SequenceAudit>,
    pub methods: Vec<MethodResult>,
    pub converged: bool,
}

/// The reference without a network: each evaluation frame's segmentation projected through
/// its own scan ([`pseudo::PROJECTION_FILE`], written beside the pseudo-labels), the cells it
/// leaves open given the training pseudo-labels' most frequent class, scored on the cells of
/// every row of Table I ([`predict::score_reference`]).
/// Each method's seeds are scored beside it on the observed cells the projection labels itself.
pub fn projection_reference(p: &Prepared, pseudo_dir: &Path, methods: &[&MethodResult]) -> Result<ReferenceScores> {
    let mut loaded: std::collections::BTreeMap<&str, Vec<ufo::pseudo::PseudoLabels>> = Default::default();
    let mut labels = Vec::with_capacity(p.eval_frames.len());
    for f in &p.eval_frames {
        if !loaded.contains_key(f.sequence.as_str()) {
            let path = pseudo_dir.join(&f.sequence).join(pseudo::PROJECTION_FILE);
            let (grid, maps) = ufo::pseudo::labels::load(&path).with_context(|| {
                format!(
                    "{}: run `ufo-bench pseudo-label` on these recordings again",
                    path.display()
                )
            })?;
            anyhow::ensure!(
                grid == p.grid,
                "{}: the projection's grid differs from the pseudo-labels'",
                path.display()
            );
            loaded.insert(f.sequence.as_str(), maps);
        }
        let map = loaded[f.sequence.as_str()].get(f.index).with_context(|| {
            format!(
                "{}: no frame {} in {}",
                pseudo_dir.join(&f.sequence).display(),
                f.index,
                pseudo::PROJECTION_FILE
            )
        })?;
        labels.push(map.labels.clone());
    }
    let counts =
        ufo::train::label_counts::<{ sim::Class::COUNT }>(p.train_frames.iter().map(|f| f.sample.labels.as_slice()));
    // The first of the most frequent (ties to the lower index: deterministic).
    let most = (0..counts.len()).fold(0, |best, k| if counts[k] > counts[best] { k } else { best });
    let preset = crate::pipeline::train::preset_of(&p.grid)?;
    let voxel = ufo::nn::fusion::NetConfig::preset(preset, p.seg.feature_channels(), Variant::Ufo)
        .with_crop(p.crop)
        .voxel;
    let mut reference = predict::score_reference(
        &p.eval_frames,
        &labels,
        sim::Class::ALL[most],
        &voxel,
        &p.grid,
        "projection",
    )?;
    let cells: Vec<Vec<bool>> = p
        .eval_frames
        .iter()
        .zip(&labels)
        .map(|(f, l)| predict::own_observed_cells(f, l))
        .collect();
    for m in methods {
        let mut scores = Vec::new();
        for s in &m.seeds {
            let maps = p
                .eval_frames
                .iter()
                .map(|f| {
                    let (indices, maps) = s.predict.predictions.get(&f.sequence)?;
                    let at = indices.iter().position(|&i| i as usize == f.index)?;
                    Some(maps[at].as_slice())
                })
                .collect::<Option<Vec<&[u8]>>>()
                .with_context(|| format!("{} seed {}: an evaluation frame without a prediction", m.method, s.seed))?;
            scores.push(predict::score_on_cells(&p.eval_frames, &maps, &cells));
        }
        reference
            .own_cells
            .push((m.method.clone(), methods::RowStats::of(scores.iter())));
    }
    Ok(reference)
}

/// The line a report prints when a network's validation (loss or mIoU) was still improving.
pub fn not_converged(methods: &[&MethodResult]) -> Option<String> {
    let open: Vec<String> = methods
        .iter()
        .flat_map(|m| {
            m.seeds
                .iter()
                .filter(|s| !s.train.report.plateaued)
                .map(move |s| format!("{} seed {}", m.method, s.seed))
        })
        .collect();
    let budget = methods
        .iter()
        .flat_map(|m| &m.seeds)
        .map(|s| s.train.train.steps)
        .max()
        .unwrap_or(0);
    (!open.is_empty()).then(|| {
        format!(
            "**Not a measurement**: the validation loss or mIoU of {} was still improving when training ended \
             after a budget of {budget} steps (see the loss curves); give the networks more steps or frames: \
             `--steps {}` is twice the budget, in about twice the training time (`ufo-bench run \
             --recordings THIS_RUN --steps {} --out NEW_RUN` trains again on these recordings; on the default \
             scenario twice the budget flattened 5 of the 6 networks: README, \"Results\"). The scores below \
             say what this budget gives, not what the method reaches.",
            open.join(", "),
            2 * budget,
            2 * budget
        )
    })
}

pub fn run(scenario: &Scenario, out: &Path, opt: &RunOptions) -> Result<RunResult> {
    run_on(scenario, out, opt, None)
}

/// [`run`], on `recordings` instead of a simulation of the scenario when given (see [`prepare`]).
pub fn run_on(scenario: &Scenario, out: &Path, opt: &RunOptions, recordings: Option<&Path>) -> Result<RunResult> {
    let began = Instant::now();
    let p = prepare(scenario, out, opt, recordings)?;
    let mut stages = p.stages.clone();
    let (frames, sim_s, audit) = (p.frames, p.sim_s, &p.audit);
    let steps = opt.steps_for(p.train_frames.len());
    let seeds = opt.seeds();

    eprintln!(
        "[4/5] train UFO and the LiDAR-only baseline ({} each); [5/5] predict the evaluation sequences",
        table::count(seeds, "seed")
    );
    let t = Instant::now();
    let methods = methods::train_and_predict(
        &p,
        out,
        &[(Variant::Ufo, true), (Variant::LidarOnly, true)],
        steps,
        opt.batch(),
        opt.class_weights(),
        seeds,
    )?;
    stages.push(StageTime {
        stage: "train + predict".into(),
        wall_s: t.elapsed().as_secs_f64(),
    });
    let rows: Vec<&MethodResult> = methods.iter().collect();
    let converged = rows.iter().all(|m| m.converged);
    let reference = projection_reference(&p, &out.join("pseudo"), &rows)?;
    let predictions: Vec<(&str, &Predictions)> = methods
        .iter()
        .filter_map(|m| Some((m.method.as_str(), &m.seeds.first()?.predict.predictions)))
        .collect();
    let results = crate::report::foxglove::write_results(&out.join("results"), &p.grid, &p.eval_frames, &predictions)?;
    let mut report = format!("# Run `{}`\n\n", scenario.name);
    let source = match recordings {
        None => format!(
            "{frames} frames simulated at {:.1} frames/s",
            frames as f64 / sim_s.max(1e-9)
        ),
        Some(path) => format!("{frames} recorded frames from `{}`", path.display()),
    };
    let eval_world = match recordings {
        None => format!("`{}`", scenario.spec.split.eval_world.name()),
        Some(_) => "recorded".into(),
    };
    report.push_str(&format!(
        "{source}; pseudo-labels from the `{}` segmenter; {} training frames \
         ({}; {} more for validation, {}), up to {steps} steps of {} frames per network ({}), {} per \
         method; {} evaluation frames ({}) of the {eval_world} evaluation sequences.\n\n",
        opt.segmenter,
        p.train_frames.len(),
        table::every_nth_frame(opt.train_stride()),
        p.validation_frames.len(),
        validation_source(&p.validation_frames),
        opt.batch(),
        table::fusion_loss(opt.class_weights()),
        table::count(seeds, "seed"),
        p.eval_frames.len(),
        table::every_nth_frame(opt.eval_stride()),
    ));
    report.push_str(&results_section(&rows));
    report.push_str(&table::reference_section(&reference, &rows));
    report.push_str("\n## Pseudo-label audit\n\n");
    report.push_str(&audit_table(audit));
    if let Some(seg) = SegmentationReport::load(&out.join("pseudo")) {
        report.push_str(&table::segmentation_section(&seg));
    }
    report.push_str("\n## Latency on this machine (one scan and one image per frame)\n\n| method | stage | median ms | p99 ms |\n|---|---|---|---|\n");
    for l in &p.sim_latency {
        report.push_str(&format!(
            "| simulation | {} | {:.1} | {:.1} |\n",
            l.stage, l.median_ms, l.p99_ms
        ));
    }
    for m in &methods {
        if let Some(first) = m.seeds.first() {
            for l in &first.predict.latency {
                report.push_str(&format!(
                    "| {} | {} | {:.1} | {:.1} |\n",
                    m.method, l.stage, l.median_ms, l.p99_ms
                ));
            }
        }
    }
    if !p.sim_latency.is_empty() {
        report.push_str(
            "\nIn the simulation the camera renders while the LiDAR casts and the truth is rasterised \
             (two cores shared), so those times overlap: a frame takes about the longer of the two.\n",
        );
    }
    report.push_str(&crate::report::html::pictures(out, &methods, audit)?);
    report.push_str(&format!(
        "\n## In Foxglove\n\nOpen `sequences/SEQUENCE.mcap` and `results/SEQUENCE.mcap` together (both files at \
         once) with the layout `docs/foxglove-layout.json` of the repository: the point cloud and the camera \
         (image and label in the paper's palette), with the BEV pseudo-label, its uncertainty, the exact truth \
         and each method's prediction (first seed) as layers. Results files: {}.\n",
        results
            .iter()
            .map(|p| format!("`{}`", p.strip_prefix(out).unwrap_or(p).display()))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    report.push_str("\n## Stages\n\n");
    for s in &stages {
        report.push_str(&format!("- {}: {:.0} s\n", s.stage, s.wall_s));
    }
    report.push_str(&format!("- total: {:.0} s\n", began.elapsed().as_secs_f64()));
    png::write_atomic(&out.join("report.md"), &report)?;
    crate::report::html::write_html(
        &report,
        out,
        &out.join("report.html"),
        &format!("Run {}", scenario.name),
    )?;
    let metrics = RunMetrics {
        scenario: &scenario.name,
        options: opt,
        steps,
        simulation_frames_per_s: frames as f64 / sim_s.max(1e-9),
        pseudo_label_audit: audit,
        methods: rows.clone(),
        converged,
        reference: &reference,
        stages: stages.clone(),
    };
    png::write_atomic(&out.join("metrics.json"), &serde_json::to_string_pretty(&metrics)?)?;
    println!("{report}");
    println!("run folder: {}", out.display());
    Ok(RunResult {
        audit: p.audit,
        methods,
        converged,
    })
}

/// Table I with its conventions, the comparison of the first two methods, the protocol bias,
/// the training; or, when a network did not converge, the statement that it is no measurement.
pub fn results_section(rows: &[&MethodResult]) -> String {
    let mut s = String::from("## Table I: BEV terrain classification (%), mean ± std over seeds\n\n");
    if let Some(line) = not_converged(rows) {
        s.push_str(&line);
        s.push_str("\n\n");
    }
    s.push_str(&table::table(rows));
    s.push_str(
        "\nRows: `pseudo` = the pseudo truth on the observed cells (pseudo-label and world truth known: the \
         paper's protocol); `exact, observed cells` = the exact world truth on the same cells (the headline exact \
         row); `exact, the scan's own cells` = the exact world truth on those of the observed cells the frame's \
         own scan has a point in (the network's input cells; the pseudo-label aggregates the scans of a window, \
         so the other observed cells are cells only other scans hit); `exact, unobserved cells` = the exact \
         world truth where no pseudo-label is (scene completion); \
         `exact aggregated` = the paper's aggregation fed with exact point labels. Acc = overall accuracy \
         (sum TP / sum (TP + FP)); mIoU over the classes present in truth or prediction (the headline); mIoU \
         (truth's classes) over the classes the row's truth has cells of (a class only predicted costs its \
         false positives but adds no 0 to the mean); mIoU (10 classes) counts absent classes as 0, as \
         semantic-kitti-api does. Per-class IoU are means over seeds; \
         n/a = class absent. Confusion matrices of every row and seed are in `metrics.json`, every prediction \
         in `predictions/METHOD/seed-S/SEQUENCE.safetensors`.\n\n",
    );
    if rows.len() >= 2 {
        s.push_str("Comparison (a lead only beyond both standard deviations):\n\n");
        s.push_str(&table::comparison(rows[0], rows[1]));
        s.push('\n');
    }
    s.push_str("Protocol bias (mIoU against pseudo truth minus against exact truth, same cells):");
    for m in rows {
        s.push_str(&format!(" {} {};", m.method, pct_stat(&m.protocol_bias)));
    }
    s.push_str("\n\n");
    s.push_str(&training_section(rows));
    s
}

/// Per network and seed: the steps taken, the validation whose weights were kept, whether the
/// validation's loss and mIoU flattened (and what the last 30% of the budget gained).
pub fn training_section(rows: &[&MethodResult]) -> String {
    let mut s = String::from(
        "Training (per seed: steps taken, the validation whose weights were kept, whether the validation's loss and mIoU flattened: the least-squares line through the validations of the last 30% of the run gains less than 2% over them):\n\n",
    );
    for m in rows {
        for r in &m.seeds {
            let rep = &r.train.report;
            // A run resumed from a checkpoint timed only its own steps (none, when the
            // checkpoint had finished).
            let speed = if rep.resumed_from >= rep.steps {
                "resumed from its finished checkpoint: not timed".to_string()
            } else if rep.resumed_from > 0 {
                format!(
                    "{:.1} frames/s over the steps after its resume at {}",
                    rep.frames_per_s, rep.resumed_from
                )
            } else {
                format!("{:.1} frames/s", rep.frames_per_s)
            };
            s.push_str(&format!(
                "- {} seed {}: {} steps ({} frames, {speed}), kept {}, {}; [loss curve](models/{}/seed-{}/loss.png)\n",
                m.method,
                r.seed,
                rep.steps,
                rep.frames_seen,
                kept_weights(&r.train),
                flatness(rep, r.train.train.steps),
                m.method,
                r.seed
            ));
        }
    }
    s
}

/// "flattened" or "still improving", with what the last 30% of the run gained: "flattened
/// (last 30%: loss +0.4%, mIoU +1.1%)". The last 30% are those of the budget `budget`, the
/// window the early stop tested ([`ufo::train::stops_early`]), also for a run stopped early.
fn flatness(rep: &ufo::train::TrainReport, budget: usize) -> String {
    let verdict = if rep.plateaued { "flattened" } else { "still improving" };
    let trend = ufo::train::plateau_trend(&rep.validation, budget).map(|t| {
        format!(
            "loss {:+.1}%{}",
            100.0 * t.loss_gain,
            t.mean_iou_gain
                .map(|g| format!(", mIoU {:+.1}%", 100.0 * g))
                .unwrap_or_default()
        )
    });
    match (rep.stopped_early, trend) {
        (true, Some(t)) => format!("{verdict} (stopped early; last 30% of the budget: {t})"),
        (true, None) => format!("{verdict} (stopped early)"),
        (false, Some(t)) => format!("{verdict} (last 30%: {t})"),
        (false, None) => verdict.to_string(),
    }
}

/// Which weights a training kept: "step 640 (highest validation mIoU 31.2, loss 0.842)".
fn kept_weights(t: &TrainSummary) -> String {
    let rep = &t.report;
    let Some(v) = rep.validation.iter().find(|v| Some(v.step) == rep.best_step) else {
        return "the last step (no validation)".into();
    };
    let miou = v.mean_iou.map_or("n/a".into(), |m| format!("{:.1}", 100.0 * m));
    match t.train.keep {
        Keep::Loss => format!("step {} (lowest validation loss {:.3}, mIoU {miou})", v.step, v.loss),
        Keep::MeanIou => format!("step {} (highest validation mIoU {miou}, loss {:.3})", v.step, v.loss),
    }
}

/// The pseudo-label audit, one row per sequence.
pub fn audit_table(audit: &[SequenceAudit]) -> String {
    let mut s = String::from(
        "| sequence | vs exact aggregated: Acc | mIoU | vs exact world: Acc | mIoU | mIoU (truth's classes) | exact labels aggregated, vs world: mIoU | AUROC(u) | unoccluded points only, vs world: Acc | mIoU | in-view returns below the floor, fixed crop: mean | max | terrain crop: mean | max | above the top, fixed | terrain |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for a in audit {
        let (r, v) = (&a.audit, &a.visible_only);
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            a.sequence,
            pct(r.accuracy_vs_exact_aggregated),
            pct(r.mean_iou_vs_exact_aggregated),
            pct(r.accuracy_vs_world),
            pct(r.mean_iou_vs_world),
            pct(r.mean_iou_vs_world_truth_classes),
            pct(r.mean_iou_exact_aggregated_vs_world),
            r.uncertainty_auroc.map_or("n/a".into(), |v| format!("{v:.3}")),
            pct(v.accuracy_vs_world),
            pct(v.mean_iou_vs_world),
            pct(Some(a.height_crop.fixed.mean_below)),
            pct(Some(a.height_crop.fixed.max_below)),
            pct(Some(a.height_crop.terrain.mean_below)),
            pct(Some(a.height_crop.terrain.max_below)),
            pct(Some(a.height_crop.fixed.mean_above)),
            pct(Some(a.height_crop.terrain.mean_above)),
        ));
    }
    let crop = audit.first().map_or("terrain", |a| a.height_crop.crop.name());
    s.push_str(&format!(
        "\nThe paper's projection labels every point that projects into the image, occluded ones with the \
         occluder's class; `unoccluded points only` keeps the points the depth image shows (only a simulator can): \
         the difference is what occlusion costs. `exact labels aggregated` is the same aggregation fed with the \
         points' exact classes, scored against the world truth on the same cells: what the aggregation itself \
         costs (the world truth is each cell's top surface; the vote counts every return in the cell, the ground \
         under a crown too), the ceiling of any segmenter's pseudo-labels. Height crop (-3, 5) m: `fixed` is the paper's (z in the LiDAR \
         frame), `terrain` measures heights from the local ground; shares of each frame's in-view returns inside the \
         BEV crop below the crop's floor (ground and what stands on it, lost) and above its top (beyond the \
         vehicle's reach); these pseudo-labels and networks use the `{crop}` crop.\n"
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::scenario::PipelinePreset;

    #[test]
    fn recordings_of_another_presets_grid_are_refused_before_any_training() {
        let mut scenario = Scenario::embedded_ci();
        scenario.spec.drive.frames = 2;
        scenario.spec.split.train_sequences = 1;
        scenario.spec.split.train_worlds = 1;
        assert_eq!(scenario.spec.pipeline.preset, PipelinePreset::Ci);
        let dir = crate::scratch("truth-grid");
        simulate::run(&scenario, &dir, false).expect("simulate");
        check_truth_grid(&dir, &BevGrid::for_preset(PipelinePreset::Ci)).expect("the recordings' own grid");
        let err = check_truth_grid(&dir, &BevGrid::for_preset(PipelinePreset::Lean)).expect_err("another grid");
        let msg = format!("{err:#}");
        assert!(
            msg.contains("eval_00.mcap")
                && msg.contains("0.4 m cells (128 x 128)")
                && msg.contains("0.2 m cells (256 x 256)")
                && msg.contains("--preset"),
            "{msg}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
