//! The whole job on one scenario: simulate, segment and pseudo-label, image features, train UFO
//! and the LiDAR-only baseline, predict the evaluation frames, and the report.

use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use serde::Serialize;
use sim::{BevGrid, Scenario};
use ufo::nn::fusion::Variant;

use crate::options::RunOptions;
use crate::pipeline::predict::{PredictSummary, predict_on};
use crate::pipeline::pseudo::{self, SequenceAudit};
use crate::pipeline::segmenter::ImageSegmenter;
use crate::pipeline::simulate;
use crate::pipeline::split::{SplitFrame, load_split};
use crate::pipeline::train::{TrainOptions, TrainSummary, load_model, train_on};
use crate::report::table::{self, pct};
use crate::report::{Latency, png};

/// `metrics.json`.
#[derive(Serialize)]
struct RunMetrics<'a> {
    scenario: &'a str,
    simulation_frames_per_s: f64,
    pseudo_label_audit: &'a [SequenceAudit],
    training: Vec<&'a TrainSummary>,
    methods: Vec<&'a PredictSummary>,
    stages: Vec<StageTime>,
}

/// The wall time of one stage of a run.
#[derive(Clone, Debug, Serialize)]
pub struct StageTime {
    pub stage: String,
    pub wall_s: f64,
}

/// The shared first stages of `run`, `ablate` and each sweep cell: simulate, segmentation and
/// pseudo-labels, image features.
pub struct Prepared {
    pub seg: ImageSegmenter,
    pub grid: BevGrid,
    pub train_frames: Vec<SplitFrame>,
    pub eval_frames: Vec<SplitFrame>,
    pub audit: Vec<SequenceAudit>,
    pub frames: usize,
    pub sim_s: f64,
    pub sim_latency: Vec<Latency>,
    pub stages: Vec<StageTime>,
}

pub fn prepare(scenario: &Scenario, out: &Path, opt: &RunOptions) -> Result<Prepared> {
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

    eprintln!("[1/5] simulate");
    let sim = simulate::run(scenario, out, false)?;
    crate::report::console::print_simulate(&sim, out);
    let frames: usize = sim.sequences.iter().map(|s| s.frames).sum();
    let sim_s = t.elapsed().as_secs_f64();
    lap("simulate", &mut t);

    eprintln!("[2/5] segmentation and pseudo-labels");
    let pseudo_dir = out.join("pseudo");
    let seg = ImageSegmenter::build(opt.segmenter, opt.noise, opt.seg_steps, out, &pseudo_dir)?;
    let audit = pseudo::run(out, &pseudo_dir, &seg, None)?;
    crate::report::console::print_audit(&audit, &pseudo_dir);
    lap("segmentation + pseudo-labels", &mut t);

    eprintln!("[3/5] image features");
    let (grid, train_frames) = load_split(out, &pseudo_dir, &seg, "train", opt.train_stride)?;
    let (_, eval_frames) = load_split(out, &pseudo_dir, &seg, "eval", opt.eval_stride)?;
    lap("image features", &mut t);
    Ok(Prepared {
        seg,
        grid,
        train_frames,
        eval_frames,
        audit,
        frames,
        sim_s,
        sim_latency: sim.latency,
        stages,
    })
}

/// Trains one variant and predicts the evaluation frames with it.
pub fn train_and_predict(
    p: &Prepared,
    out: &Path,
    variant: Variant,
    weighted: bool,
    opt: &RunOptions,
) -> Result<(TrainSummary, PredictSummary)> {
    let name = format!("{}{}", variant.name(), if weighted { "" } else { "_plain" });
    let o = TrainOptions {
        variant,
        uncertainty_weighted: weighted,
        epochs: Some(opt.epochs),
    };
    let model_dir = out.join("models").join(&name);
    let trained = train_on(&p.train_frames, &p.grid, &p.seg, &model_dir, &o)?;
    let model = load_model(&model_dir)?;
    let predicted = predict_on(
        &p.eval_frames,
        &p.grid,
        &model,
        &name,
        &out.join("predictions").join(&name),
    )?;
    Ok((trained, predicted))
}

/// What `run` measured.
pub struct RunResult {
    pub audit: Vec<SequenceAudit>,
    pub methods: Vec<PredictSummary>,
}

pub fn run(scenario: &Scenario, out: &Path, opt: &RunOptions) -> Result<RunResult> {
    let began = Instant::now();
    let p = prepare(scenario, out, opt)?;
    let mut stages = p.stages.clone();
    let (frames, sim_s, audit) = (p.frames, p.sim_s, &p.audit);
    let (train_frames, eval_frames) = (&p.train_frames, &p.eval_frames);

    eprintln!("[4/5] train UFO and the LiDAR-only baseline; [5/5] predict the evaluation sequences");
    let t = Instant::now();
    let mut trained = Vec::new();
    let mut predicted = Vec::new();
    for variant in [Variant::Ufo, Variant::LidarOnly] {
        let (a, b) = train_and_predict(&p, out, variant, true, opt)?;
        trained.push(a);
        predicted.push(b);
    }
    stages.push(StageTime {
        stage: "train + predict".into(),
        wall_s: t.elapsed().as_secs_f64(),
    });

    let rows: Vec<&PredictSummary> = predicted.iter().collect();
    let table = table::table(&rows);
    let mut report = format!("# Run `{}`\n\n", scenario.name);
    report.push_str(&format!(
        "{} frames simulated at {:.1} frames/s; pseudo-labels from the `{}` segmenter; {} training frames (every {}th), {} epoch(s); {} evaluation frames (every {}th).\n\n",
        frames, frames as f64 / sim_s.max(1e-9), opt.segmenter, train_frames.len(), opt.train_stride, opt.epochs, eval_frames.len(), opt.eval_stride
    ));
    report.push_str(
        "## Table I: BEV terrain classification (%), against pseudo truth (the paper's protocol) and exact truth\n\n",
    );
    report.push_str(&table);
    report.push_str("\nAcc = overall accuracy (sum TP / sum (TP + FP)); mean prec. = what BEVNet's code calls acc; n/a = class absent from truth and prediction.\n\n");
    report.push_str("## Pseudo-label audit\n\n| sequence | vs exact aggregated: Acc | mIoU | vs exact world: Acc | mIoU | AUROC(u) |\n|---|---|---|---|---|---|\n");
    for a in audit {
        let r = &a.audit;
        report.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            a.sequence,
            pct(r.accuracy_vs_exact_aggregated),
            pct(r.mean_iou_vs_exact_aggregated),
            pct(r.accuracy_vs_world),
            pct(r.mean_iou_vs_world),
            r.uncertainty_auroc.map_or("n/a".into(), |v| format!("{v:.3}"))
        ));
    }
    report.push_str("\n## Latency on this machine (one scan and one image per frame)\n\n| method | stage | median ms | p99 ms |\n|---|---|---|---|\n");
    for l in &p.sim_latency {
        report.push_str(&format!(
            "| simulation | {} | {:.1} | {:.1} |\n",
            l.stage, l.median_ms, l.p99_ms
        ));
    }
    for p in &predicted {
        for l in &p.latency {
            report.push_str(&format!(
                "| {} | {} | {:.1} | {:.1} |\n",
                p.method, l.stage, l.median_ms, l.p99_ms
            ));
        }
    }
    report.push_str("\n## Stages\n\n");
    for s in &stages {
        report.push_str(&format!("- {}: {:.0} s\n", s.stage, s.wall_s));
    }
    report.push_str(&format!("- total: {:.0} s\n", began.elapsed().as_secs_f64()));
    png::write_atomic(&out.join("report.md"), &report)?;
    let metrics = RunMetrics {
        scenario: &scenario.name,
        simulation_frames_per_s: frames as f64 / sim_s.max(1e-9),
        pseudo_label_audit: audit,
        training: trained.iter().collect(),
        methods: rows.clone(),
        stages: stages.clone(),
    };
    png::write_atomic(&out.join("metrics.json"), &serde_json::to_string_pretty(&metrics)?)?;
    println!("{report}");
    println!("run folder: {}", out.display());
    Ok(RunResult {
        audit: p.audit,
        methods: predicted,
    })
}
