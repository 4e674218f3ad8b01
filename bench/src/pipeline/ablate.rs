//! Ablations: the variants of the network trained on the same pseudo-labels, and
//! Tables II and III in the paper's layout, against pseudo truth and exact truth.

use std::path::Path;

use anyhow::Result;
use sim::Scenario;
use ufo::nn::fusion::Variant;

use crate::options::RunOptions;
use crate::pipeline::methods::{self, Lead, MethodResult};
use crate::pipeline::run::{not_converged, prepare, training_section};
use crate::report::png;
use crate::report::table::{self, pct_stat};

/// `mIoU (pseudo) | Acc (pseudo) | mIoU (exact) | Acc (exact)`, mean ± std.
fn cells(r: &MethodResult) -> String {
    format!(
        "{} | {} | {} | {}",
        pct_stat(&r.pseudo.mean_iou),
        pct_stat(&r.pseudo.accuracy),
        pct_stat(&r.exact_observed.mean_iou),
        pct_stat(&r.exact_observed.accuracy)
    )
}

/// Whether the paper's ordering `a > b` holds on both truths' mIoU.
fn ordering(label: &str, a: &MethodResult, b: &MethodResult) -> String {
    let verdict = |x: &crate::pipeline::methods::Stat, y: &crate::pipeline::methods::Stat| match Lead::of(x, y) {
        Lead::Leads => "holds",
        Lead::Trails => "reversed",
        Lead::Within => "not resolved (within the spread)",
    };
    format!(
        "- {label} ({} > {}): pseudo truth {}, exact truth {}\n",
        a.method,
        b.method,
        verdict(&a.pseudo.mean_iou, &b.pseudo.mean_iou),
        verdict(&a.exact_observed.mean_iou, &b.exact_observed.mean_iou)
    )
}

/// The ablation on a simulation of `scenario`, or on `recordings` when given (see
/// [`prepare`]).
pub fn run(scenario: &Scenario, out: &Path, opt: &RunOptions, recordings: Option<&Path>) -> Result<String> {
    let p = prepare(scenario, out, opt, recordings)?;
    let steps = opt.steps_for(p.train_frames.len());
    let seeds = opt.seeds();
    let runs = [
        (Variant::LidarOnly, false),
        (Variant::LidarOnly, true),
        (Variant::Ufo, false),
        (Variant::Ufo, true),
        (Variant::EarlyFusion, false),
        (Variant::NoAttention, false),
        (Variant::NoMultiscale, false),
    ];
    eprintln!(
        "[ablation] {} variants of {}: {}",
        runs.len(),
        table::count(seeds, "seed"),
        runs.iter()
            .map(|&(v, w)| methods::method_name(v, w))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let results = methods::train_and_predict(&p, out, &runs, steps, opt.batch(), opt.class_weights(), seeds)?;
    let get = |v: Variant, w: bool| &results[runs.iter().position(|&r| r == (v, w)).expect("run")];
    let mark = |b: bool| if b { "yes" } else { "no" };
    let mut md = format!("# Ablations on `{}`\n\n", scenario.name);
    md.push_str(&format!(
        "{} training frames ({}), up to {steps} steps of {} ({}), {} per network, `{}` segmenter; \
         {} evaluation frames. Figures in %, mean ± std over seeds; exact = the exact world truth on the \
         observed cells.\n\n",
        p.train_frames.len(),
        table::every_nth_frame(opt.train_stride()),
        opt.batch(),
        table::fusion_loss(opt.class_weights()),
        table::count(seeds, "seed"),
        opt.segmenter,
        p.eval_frames.len()
    ));
    let all: Vec<&MethodResult> = results.iter().collect();
    if let Some(line) = not_converged(&all) {
        md.push_str(&line);
        md.push_str("\n\n");
    }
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
    md.push_str("\n## The paper's orderings (a lead only beyond both standard deviations)\n\n");
    md.push_str(&ordering(
        "fusion helps",
        get(Variant::Ufo, false),
        get(Variant::LidarOnly, false),
    ));
    md.push_str(&ordering(
        "Eq. 5 helps with fusion",
        get(Variant::Ufo, true),
        get(Variant::Ufo, false),
    ));
    md.push_str(&ordering(
        "attention helps",
        get(Variant::Ufo, false),
        get(Variant::NoAttention, false),
    ));
    md.push_str(&ordering(
        "multi-scale helps",
        get(Variant::Ufo, false),
        get(Variant::NoMultiscale, false),
    ));
    md.push_str(&ordering(
        "feature fusion beats early fusion",
        get(Variant::NoAttention, false),
        get(Variant::EarlyFusion, false),
    ));
    md.push_str("\n## Training\n\n");
    md.push_str(&training_section(&all));
    png::write_atomic(&out.join("ablation.md"), &md)?;
    png::write_atomic(&out.join("ablation.json"), &serde_json::to_string_pretty(&results)?)?;
    Ok(md)
}
