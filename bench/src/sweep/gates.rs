//! Regression gates over a sweep's cells.

use anyhow::Result;

use crate::report::pct;
use crate::sweep::file::{Cell, Gates};

/// Every gate failure, one line per failing cell and gate.
pub fn failures(g: &Gates, cells: &[Cell]) -> Vec<String> {
    let mut failures = Vec::new();
    for c in cells {
        let ufo = c.method("ufo").and_then(|m| m.mean_iou_pseudo);
        if let Some(floor) = g.min_ufo_miou
            && !ufo.is_some_and(|v| v >= floor)
        {
            failures.push(format!(
                "cell {}: UFO mIoU vs pseudo truth {} below the floor {}",
                c.id,
                pct(ufo),
                pct(Some(floor))
            ));
        }
        if let Some(floor) = g.min_pseudo_accuracy
            && !c.pseudo_accuracy.is_some_and(|v| v >= floor)
        {
            failures.push(format!(
                "cell {}: pseudo-label accuracy vs exact truth {} below the floor {}",
                c.id,
                pct(c.pseudo_accuracy),
                pct(Some(floor))
            ));
        }
        // Means over seeds; with two seeds or more, UFO is behind only where LiDAR-only leads
        // by more than both spreads (the report's rule for a lead): a difference within the
        // spread is the seeds' noise, and a gate on it flips with any change.
        if g.ufo_at_least_lidar_only {
            let ufo_std = c.method("ufo").and_then(|m| m.mean_iou_pseudo_std);
            let lidar = c.method("lidar_only").and_then(|m| m.mean_iou_pseudo);
            let lidar_std = c.method("lidar_only").and_then(|m| m.mean_iou_pseudo_std);
            let behind = match (ufo, lidar) {
                (Some(u), Some(l)) => match (ufo_std, lidar_std) {
                    (Some(su), Some(sl)) => l - u > su.max(sl),
                    _ => u < l,
                },
                _ => true,
            };
            if behind {
                let with_std = |m: Option<f64>, s: Option<f64>| match s {
                    Some(s) => format!("{} ± {:.1}", pct(m), s * 100.0),
                    None => pct(m),
                };
                failures.push(format!(
                    "cell {}: UFO mIoU {} behind LiDAR-only {}{}",
                    c.id,
                    with_std(ufo, ufo_std),
                    with_std(lidar, lidar_std),
                    if ufo_std.is_some() && lidar_std.is_some() {
                        " by more than both spreads over seeds"
                    } else {
                        ""
                    }
                ));
            }
        }
    }
    failures
}

/// Fails with every gate failure, or prints that all passed.
pub fn gates(g: &Gates, cells: &[Cell]) -> Result<()> {
    let failures = failures(g, cells);
    if failures.is_empty() {
        println!("gates: all passed ({} cells)", cells.len());
        Ok(())
    } else {
        anyhow::bail!("gates failed:\n  {}", failures.join("\n  "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::file::MethodScores;

    fn cell(id: &str, ufo: Option<f64>, lidar: Option<f64>, pseudo: Option<f64>) -> Cell {
        cell_with_stds(id, (ufo, None), (lidar, None), pseudo)
    }

    fn cell_with_stds(
        id: &str,
        ufo: (Option<f64>, Option<f64>),
        lidar: (Option<f64>, Option<f64>),
        pseudo: Option<f64>,
    ) -> Cell {
        let m = |name: &str, (v, s): (Option<f64>, Option<f64>)| MethodScores {
            method: name.into(),
            mean_iou_pseudo: v,
            accuracy_pseudo: None,
            mean_iou_exact: None,
            accuracy_exact: None,
            mean_iou_pseudo_std: s,
            mean_iou_exact_std: None,
            mean_iou_pseudo_truth_classes: None,
            mean_iou_exact_truth_classes: None,
        };
        Cell {
            id: id.into(),
            values: Vec::new(),
            methods: vec![m("ufo", ufo), m("lidar_only", lidar)],
            converged: true,
            pseudo_accuracy: pseudo,
            pseudo_miou: None,
            pseudo_miou_truth_classes: None,
            segmentation_miou: None,
            colour_classifier_miou: None,
        }
    }

    #[test]
    fn each_failing_gate_names_its_cell() {
        let g = Gates {
            min_ufo_miou: Some(0.2),
            min_pseudo_accuracy: Some(0.6),
            ufo_at_least_lidar_only: true,
        };
        let cells = [
            cell("ok", Some(0.3), Some(0.25), Some(0.7)),
            cell("low", Some(0.1), Some(0.05), Some(0.7)),
            cell("behind", Some(0.3), Some(0.35), Some(0.5)),
            cell("missing", None, Some(0.1), None),
        ];
        let f = failures(&g, &cells);
        assert!(!f.iter().any(|l| l.starts_with("cell ok:")), "{f:?}");
        assert_eq!(f.iter().filter(|l| l.starts_with("cell low:")).count(), 1, "{f:?}");
        assert_eq!(f.iter().filter(|l| l.starts_with("cell behind:")).count(), 2, "{f:?}");
        assert_eq!(f.iter().filter(|l| l.starts_with("cell missing:")).count(), 3, "{f:?}");
        assert!(gates(&g, &cells[..1]).is_ok());
        assert!(gates(&Gates::default(), &cells).is_ok(), "no gates, no failures");
    }

    #[test]
    fn with_seeds_ufo_is_behind_only_beyond_both_spreads() {
        let g = Gates {
            ufo_at_least_lidar_only: true,
            ..Gates::default()
        };
        // 11.0 +- 2.0 against 11.2 +- 1.4: within the spread (the CI sweep's network cell once).
        let noise = cell_with_stds("noise", (Some(0.110), Some(0.020)), (Some(0.112), Some(0.014)), None);
        assert!(failures(&g, &[noise]).is_empty());
        // 10.0 +- 0.5 against 12.0 +- 1.0: LiDAR-only leads by 2.0 > 1.0.
        let behind = cell_with_stds("behind", (Some(0.100), Some(0.005)), (Some(0.120), Some(0.010)), None);
        let f = failures(&g, &[behind]);
        assert_eq!(f.len(), 1, "{f:?}");
        assert!(f[0].contains("10.0 ± 0.5") && f[0].contains("12.0 ± 1.0"), "{f:?}");
        // One seed (no spread): the means decide.
        let one = cell("one", Some(0.110), Some(0.112), None);
        assert_eq!(failures(&g, &[one]).len(), 1);
    }
}
