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
        // Means over seeds.
        if g.ufo_at_least_lidar_only {
            let lidar = c.method("lidar_only").and_then(|m| m.mean_iou_pseudo);
            if !matches!((ufo, lidar), (Some(u), Some(l)) if u >= l) {
                failures.push(format!(
                    "cell {}: UFO mIoU {} below LiDAR-only {}",
                    c.id,
                    pct(ufo),
                    pct(lidar)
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
        let m = |name: &str, v| MethodScores {
            method: name.into(),
            mean_iou_pseudo: v,
            accuracy_pseudo: None,
            mean_iou_exact: None,
            accuracy_exact: None,
            mean_iou_pseudo_std: None,
            mean_iou_exact_std: None,
        };
        Cell {
            id: id.into(),
            values: Vec::new(),
            methods: vec![m("ufo", ufo), m("lidar_only", lidar)],
            converged: true,
            pseudo_accuracy: pseudo,
            pseudo_miou: None,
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
}
