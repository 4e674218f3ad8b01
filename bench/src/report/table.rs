//! Tables of the reports: Table I (one row per method and truth), shares as percentages,
//! latency quantiles.

use serde::Serialize;
use sim::Class;

use crate::pipeline::predict::PredictSummary;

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

/// The paper's Table I layout, one row per method and truth.
pub fn table(rows: &[&PredictSummary]) -> String {
    let mut s = String::from("| method | truth | Acc | mIoU | mean prec. |");
    for c in Class::ALL {
        s.push_str(&format!(" {} |", c.name()));
    }
    s.push_str("\n|---|---|---|---|---|");
    s.push_str(&"---|".repeat(Class::ALL.len()));
    s.push('\n');
    for r in rows {
        for (truth, score) in [("pseudo", &r.against_pseudo), ("exact", &r.against_exact)] {
            s.push_str(&format!(
                "| {} | {truth} | {} | {} | {} |",
                r.method,
                pct(score.accuracy),
                pct(score.mean_iou),
                pct(score.mean_precision)
            ));
            for v in &score.iou {
                s.push_str(&format!(" {} |", pct(*v)));
            }
            s.push('\n');
        }
    }
    s
}
