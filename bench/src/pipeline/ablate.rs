//! Ablations: the variants of the network trained on the same pseudo-labels, and
//! Tables II and III in the paper's layout, against pseudo truth and exact truth.

use std::path::Path;

use anyhow::Result;
use serde::Serialize;
use sim::Scenario;
use ufo::nn::fusion::Variant;

use crate::options::RunOptions;
use crate::pipeline::predict::PredictSummary;
use crate::pipeline::run::{prepare, train_and_predict};
use crate::report::{pct, png};

#[derive(Serialize)]
struct Row<'a> {
    variant: Variant,
    uncertainty_weighted: bool,
    result: &'a PredictSummary,
}

fn cells(r: &PredictSummary) -> String {
    format!(
        "{} | {} | {} | {}",
        pct(r.against_pseudo.mean_iou),
        pct(r.against_pseudo.accuracy),
        pct(r.against_exact.mean_iou),
        pct(r.against_exact.accuracy)
    )
}

pub fn run(scenario: &Scenario, out: &Path, opt: &RunOptions) -> Result<String> {
    let p = prepare(scenario, out, opt)?;
    let runs = [
        (Variant::LidarOnly, false),
        (Variant::LidarOnly, true),
        (Variant::Ufo, false),
        (Variant::Ufo, true),
        (Variant::EarlyFusion, false),
        (Variant::NoAttention, false),
        (Variant::NoMultiscale, false),
    ];
    let mut results = Vec::new();
    for (k, &(variant, weighted)) in runs.iter().enumerate() {
        eprintln!(
            "[ablation {}/{}] {}{}",
            k + 1,
            runs.len(),
            variant.name(),
            if weighted { "" } else { " (plain loss)" }
        );
        results.push(train_and_predict(&p, out, variant, weighted, opt)?.1);
    }
    let get = |v: Variant, w: bool| &results[runs.iter().position(|&r| r == (v, w)).expect("run")];
    let mark = |b: bool| if b { "yes" } else { "no" };
    let mut md = format!("# Ablations on `{}`\n\n", scenario.name);
    md.push_str(&format!(
        "{} training frames (every {}th), {} epoch(s), `{}` segmenter; {} evaluation frames. Figures in %.\n\n",
        p.train_frames.len(),
        opt.train_stride,
        opt.epochs,
        opt.segmenter,
        p.eval_frames.len()
    ));
    md.push_str("## Table II: modules\n\n| Semantic fusion | Uncertainty-aware loss | mIoU (pseudo) | Acc (pseudo) | mIoU (exact) | Acc (exact) |\n|---|---|---|---|---|---|\n");
    for (fusion, weighted) in [(false, false), (false, true), (true, false), (true, true)] {
        let v = if fusion { Variant::Ufo } else { Variant::LidarOnly };
        md.push_str(&format!(
            "| {} | {} | {} |\n",
            mark(fusion),
            mark(weighted),
            cells(get(v, weighted))
        ));
    }
    md.push_str("\n## Table III: fusion method (plain loss)\n\n| Fusion method | mIoU (pseudo) | Acc (pseudo) | mIoU (exact) | Acc (exact) |\n|---|---|---|---|---|\n");
    for (label, v) in [
        ("Early fusion", Variant::EarlyFusion),
        ("Feature fusion (w.o. attention)", Variant::NoAttention),
        ("Feature fusion (w.o. multi-scale)", Variant::NoMultiscale),
        ("Feature fusion (Ours)", Variant::Ufo),
    ] {
        md.push_str(&format!("| {label} | {} |\n", cells(get(v, false))));
    }
    let rows: Vec<Row> = runs
        .iter()
        .zip(&results)
        .map(|(&(variant, w), r)| Row {
            variant,
            uncertainty_weighted: w,
            result: r,
        })
        .collect();
    png::write_atomic(&out.join("ablation.md"), &md)?;
    png::write_atomic(&out.join("ablation.json"), &serde_json::to_string_pretty(&rows)?)?;
    Ok(md)
}
