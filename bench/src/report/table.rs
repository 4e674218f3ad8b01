//! Tables of the reports: Table I (one row per method and truth), shares as percentages,
//! latency quantiles.

use serde::Serialize;
use sim::Class;

use crate::pipeline::methods::{Lead, MethodResult, RowStats, Stat};
use crate::pipeline::predict::{PredictSummary, ReferenceScores, Scores};
use crate::pipeline::segmenter::SegmentationReport;

/// Median and 99th percentile of a stage, milliseconds.
#[derive(Clone, Debug, Serialize)]
pub struct Latency {
    pub stage: String,
    pub median_ms: f64,
    pub p99_ms: f64,
}

pub fn latency(stage: &str, mut ms: Vec<f64>) -> Latency {
    ms.sort_by(f64::total_cmp);
    let q = |p: f64| {
        if ms.is_empty() {
            f64::NAN
        } else {
            ms[((ms.len() - 1) as f64 * p).round() as usize]
        }
    };
    Latency {
        stage: stage.into(),
        median_ms: q(0.5),
        p99_ms: q(0.99),
    }
}

/// A share as a percentage with one decimal, or n/a.
pub fn pct(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{:.1}", 100.0 * v))
}

/// A statistic over seeds as `mean ± std` in percent (`n/a` without values).
pub fn pct_stat(s: &Stat) -> String {
    match (s.mean, s.std) {
        (Some(m), Some(d)) => format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * d),
        (Some(m), None) => format!("{:.1}", 100.0 * m),
        _ => "n/a".into(),
    }
}

/// The label of the row of the observed cells the frame's own scan hits.
pub const SCAN_ROW: &str = "exact, the scan's own cells";

/// The rows of Table I in order, with their labels, the optional ones where present: one
/// place for the seeds' statistics ([`truths`]) and one seed's scores ([`table_one`]).
fn rows<'a, T>(
    pseudo: &'a T,
    observed: &'a T,
    scan: Option<&'a T>,
    unobserved: &'a T,
    aggregated: Option<&'a T>,
) -> Vec<(&'static str, &'a T)> {
    [
        Some(("pseudo", pseudo)),
        Some(("exact, observed cells", observed)),
        scan.map(|s| (SCAN_ROW, s)),
        Some(("exact, unobserved cells", unobserved)),
        aggregated.map(|a| ("exact aggregated", a)),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// The truths of Table I, in row order, with their labels.
pub fn truths(m: &MethodResult) -> Vec<(&'static str, &RowStats)> {
    rows(
        &m.pseudo,
        &m.exact_observed,
        m.exact_scan.as_ref(),
        &m.exact_unobserved,
        m.exact_aggregated.as_ref(),
    )
}

/// The paper's Table I layout: one row per method and truth, mean ± std over seeds.
pub fn table(methods: &[&MethodResult]) -> String {
    let mut s = class_header(&[
        "method",
        "truth",
        "Acc",
        "mIoU",
        "mIoU (truth's classes)",
        "mIoU (10 classes)",
    ]);
    for m in methods {
        for (truth, r) in truths(m) {
            s.push_str(&format!("| {} | {truth} |{}\n", m.method, stat_cells(r)));
        }
    }
    s
}

/// A markdown table's header and separator lines: `columns`, then one per class.
fn class_header(columns: &[&str]) -> String {
    let mut s = String::from("|");
    for c in columns.iter().copied().chain(Class::ALL.iter().map(|c| c.name())) {
        s.push_str(&format!(" {c} |"));
    }
    s.push_str("\n|");
    s.push_str(&"---|".repeat(columns.len() + Class::ALL.len()));
    s.push('\n');
    s
}

/// The cells of a row of statistics over seeds: accuracy, the three mIoU, each class's mean IoU.
fn stat_cells(r: &RowStats) -> String {
    let mut s = format!(
        " {} | {} | {} | {} |",
        pct_stat(&r.accuracy),
        pct_stat(&r.mean_iou),
        pct_stat(&r.mean_iou_truth_classes),
        pct_stat(&r.mean_iou_all_classes)
    );
    for v in &r.iou {
        s.push_str(&format!(" {} |", pct(v.mean)));
    }
    s
}

/// Table I of one seed's prediction (what `predict` prints).
pub fn table_one(p: &PredictSummary) -> String {
    table_of(&p.scores)
}

/// Table I of one set of scores: a row per truth, with its cells.
fn table_of(sc: &Scores) -> String {
    let mut s = class_header(&[
        "truth",
        "Acc",
        "mIoU",
        "mIoU (truth's classes)",
        "mIoU (10 classes)",
        "cells",
    ]);
    let rows = rows(
        &sc.pseudo,
        &sc.exact_observed,
        sc.exact_scan.as_ref(),
        &sc.exact_unobserved,
        sc.exact_aggregated.as_ref(),
    );
    for (truth, score) in rows {
        s.push_str(&format!(
            "| {truth} | {} | {} | {} | {} | {} |",
            pct(score.accuracy),
            pct(score.mean_iou),
            pct(score.mean_iou_truth_classes),
            pct(score.mean_iou_all_classes),
            score.cells
        ));
        for v in &score.iou {
            s.push_str(&format!(" {} |", pct(*v)));
        }
        s.push('\n');
    }
    s
}

/// The reference without a network beside Table I: its scores on the same cells, and how
/// each method's mean compares on the exact rows.
pub fn reference_section(r: &ReferenceScores, methods: &[&MethodResult]) -> String {
    let mut s = format!(
        "### Without a network: the image projected through the frame's own scan\n\n\
         Each evaluation frame labelled by its segmentation projected through its own scan alone (Eq. 1-3 \
         with a window of one frame: the majority class of the returns in each cell), the cells it leaves \
         open given `{}` (the training pseudo-labels' most frequent class), scored on the same cells as \
         Table I: the one scan and one image a network sees, without learning. It labels {}% of the cells \
         of the `{SCAN_ROW}` row itself and {}% of the observed cells. One deterministic figure, no seeds.\n\n",
        r.fallback.name(),
        pct(r.own_share_scan_cells),
        pct(r.own_share_observed),
    );
    s.push_str(&table_of(&r.scores));
    s.push('\n');
    let sc = &r.scores;
    let exact_rows = [
        ("exact, observed cells", Some(&sc.exact_observed)),
        (SCAN_ROW, sc.exact_scan.as_ref()),
    ];
    for (truth, score) in exact_rows {
        let Some(mine) = score.and_then(|x| x.mean_iou) else {
            continue;
        };
        let theirs: Vec<String> = methods
            .iter()
            .filter_map(|m| {
                let (_, row) = truths(m).into_iter().find(|(t, _)| *t == truth)?;
                let mean = row.mean_iou.mean?;
                Some(format!(
                    "{} {} ({:+.1})",
                    m.method,
                    pct_stat(&row.mean_iou),
                    100.0 * (mean - mine)
                ))
            })
            .collect();
        s.push_str(&format!(
            "- {truth}: the projection {}; {}\n",
            pct(Some(mine)),
            theirs.join(", ")
        ));
    }
    s.push_str(
        "\nOn the observed cells the projection labels itself (its frame's returns in the image; no \
         fallback), against the exact world truth, every method on the same cells: where the image's \
         information is in the network's input.\n\n",
    );
    s.push_str(&class_header(&[
        "method",
        "Acc",
        "mIoU",
        "mIoU (truth's classes)",
        "mIoU (10 classes)",
    ]));
    for (method, r) in &r.own_cells {
        s.push_str(&format!("| {method} |{}\n", stat_cells(r)));
    }
    s
}

/// How two methods compare on each truth's mIoU: a lead only beyond both spreads.
pub fn comparison(a: &MethodResult, b: &MethodResult) -> String {
    let mut s = String::new();
    let theirs = truths(b);
    for (truth, ra) in truths(a) {
        // The rows both have, by name.
        let Some(&(_, rb)) = theirs.iter().find(|(t, _)| *t == truth) else {
            continue;
        };
        let (ma, mb) = (&ra.mean_iou, &rb.mean_iou);
        let diff = match (ma.mean, mb.mean) {
            (Some(x), Some(y)) => format!("{:+.1}", 100.0 * (x - y)),
            _ => "n/a".into(),
        };
        let verdict = match Lead::of(ma, mb) {
            Lead::Leads => format!("{} leads", a.method),
            Lead::Trails => format!("{} leads", b.method),
            Lead::Within => "no lead (within the spread)".into(),
        };
        s.push_str(&format!(
            "- {truth}: {} {} vs {} {}: {diff} mIoU, {verdict}\n",
            a.method,
            pct_stat(ma),
            b.method,
            pct_stat(mb)
        ));
    }
    s
}

/// The loss of the fusion networks in a report's header: "Eq. 5" (the paper's) or "Eq. 5 with
/// class weights (median / frequency)^0.5".
pub fn fusion_loss(class_weights: f32) -> String {
    if class_weights == 0.0 {
        "the loss of Eq. 5".into()
    } else {
        format!("the loss of Eq. 5 with class weights (median / frequency)^{class_weights}")
    }
}

/// "every frame", "every 2nd frame", "every 3rd frame", "every 12th frame".
pub fn every_nth_frame(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    if n == 1 {
        "every frame".into()
    } else {
        format!("every {n}{suffix} frame")
    }
}

/// `n` and the noun, plural unless `n` is 1.
pub fn count(n: usize, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}

/// The report's section on the image segmentation network against the per-pixel colour
/// classifier.
pub fn segmentation_section(r: &SegmentationReport) -> String {
    let mut s = format!(
        "\n## Image segmentation (held-out frames of the evaluation sequences)\n\n\
         The segmentation network (trained on {} images of the training sequences, {:.0} s) against \
         a per-pixel colour classifier fitted on the same images (the most frequent class of each \
         16^3 colour bin): what the image tells beyond its colours.\n\n\
         | segmenter | mIoU | accuracy |\n|---|---|---|\n\
         | network | {} | {} |\n| colour classifier | {} | {} |\n",
        r.training_images,
        r.training_s,
        pct(r.held_out_mean_iou),
        pct(r.held_out_accuracy),
        pct(r.colour_classifier_mean_iou),
        pct(r.colour_classifier_accuracy),
    );
    if !r.held_out_class_iou.is_empty() {
        s.push_str("\n| class | network IoU | colour classifier IoU |\n|---|---|---|\n");
        for c in sim::Class::ALL {
            let get = |m: &std::collections::BTreeMap<String, Option<f64>>| m.get(c.name()).copied().flatten();
            s.push_str(&format!(
                "| {} | {} | {} |\n",
                c.name(),
                pct(get(&r.held_out_class_iou)),
                pct(get(&r.colour_classifier_class_iou))
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    /// The header of every per-class table: the given columns, then the ten classes in
    /// index order, and a separator cell for each.
    #[test]
    fn a_class_header_names_the_columns_then_the_ten_classes() {
        assert_eq!(
            super::class_header(&["method", "Acc"]),
            "| method | Acc | void | dynamic | static | road | grass | dirt | puddle | rubble | tree | bush |\n\
             |---|---|---|---|---|---|---|---|---|---|---|---|\n"
        );
    }
}
