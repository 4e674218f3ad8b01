//! The sweep's table, CSV and plots.

use std::path::Path;

use anyhow::Result;

use crate::report::plot::{Line, plot};
use crate::report::{pct, png};
use crate::sweep::file::Cell;
use crate::sweep::plan::PlanAxis;

/// Writes `sweep.md`, `sweep.csv` and `plot_FIELD_{pseudo,exact}.png`, and prints the table.
pub fn report(axes: &[PlanAxis], cells: &[Cell], out: &Path) -> Result<()> {
    let fields: Vec<&str> = axes.iter().map(|a| a.field.as_str()).collect();
    let methods: Vec<String> = cells
        .first()
        .map(|c| c.methods.iter().map(|m| m.method.clone()).collect())
        .unwrap_or_default();
    let mut md = format!("| {} |", fields.join(" | "));
    let mut csv = fields.join(",");
    for m in &methods {
        md.push_str(&format!(
            " {m} mIoU pseudo | {m} Acc pseudo | {m} mIoU exact | {m} Acc exact |"
        ));
        csv.push_str(&format!(
            ",{m}_miou_pseudo,{m}_acc_pseudo,{m}_miou_exact,{m}_acc_exact,\
             {m}_miou_pseudo_truth_classes,{m}_miou_exact_truth_classes"
        ));
    }
    md.push_str(" pseudo-label Acc | pseudo-label mIoU | image seg. mIoU | colour classifier mIoU |\n|");
    csv.push_str(",pseudo_acc,pseudo_miou,pseudo_miou_truth_classes,segmentation_miou,colour_classifier_miou\n");
    md.push_str(&"---|".repeat(fields.len() + 4 * methods.len() + 4));
    md.push('\n');
    let num = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.4}"));
    for c in cells {
        md.push_str(&format!("| {} |", c.values.join(" | ")));
        csv.push_str(&c.values.join(","));
        for m in &c.methods {
            md.push_str(&format!(
                " {} | {} | {} | {} |",
                pct(m.mean_iou_pseudo),
                pct(m.accuracy_pseudo),
                pct(m.mean_iou_exact),
                pct(m.accuracy_exact)
            ));
            csv.push_str(&format!(
                ",{},{},{},{},{},{}",
                num(m.mean_iou_pseudo),
                num(m.accuracy_pseudo),
                num(m.mean_iou_exact),
                num(m.accuracy_exact),
                num(m.mean_iou_pseudo_truth_classes),
                num(m.mean_iou_exact_truth_classes)
            ));
        }
        md.push_str(&format!(
            " {} | {} | {} | {} |\n",
            pct(c.pseudo_accuracy),
            pct(c.pseudo_miou),
            pct(c.segmentation_miou),
            pct(c.colour_classifier_miou)
        ));
        csv.push_str(&format!(
            ",{},{},{},{},{}\n",
            num(c.pseudo_accuracy),
            num(c.pseudo_miou),
            num(c.pseudo_miou_truth_classes),
            num(c.segmentation_miou),
            num(c.colour_classifier_miou)
        ));
    }
    println!("{md}");
    png::write_atomic(&out.join("sweep.md"), &md)?;
    png::write_atomic(&out.join("sweep.csv"), &csv)?;
    // One plot per axis and truth: mIoU against the axis value (mean over the other axes), a
    // line per method and one for the pseudo-labels.
    for (ai, axis) in axes.iter().enumerate() {
        for (truth, exact) in [("pseudo", false), ("exact", true)] {
            let mut lines: Vec<Line> = Vec::new();
            let palette = [
                [31, 119, 180],
                [255, 127, 14],
                [44, 160, 44],
                [214, 39, 40],
                [148, 103, 189],
            ];
            for (mi, m) in methods.iter().enumerate() {
                let ys = (0..axis.values.len())
                    .map(|vi| {
                        let v: Vec<f64> = cells
                            .iter()
                            .filter(|c| c.values[ai] == axis.values[vi])
                            .filter_map(|c| {
                                c.methods
                                    .get(mi)
                                    .and_then(|x| if exact { x.mean_iou_exact } else { x.mean_iou_pseudo })
                            })
                            .collect();
                        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                    })
                    .collect();
                lines.push(Line {
                    name: format!("{m} mIoU"),
                    colour: palette[mi % palette.len()],
                    ys,
                });
            }
            let mean_of = |f: &dyn Fn(&Cell) -> Option<f64>| -> Vec<Option<f64>> {
                (0..axis.values.len())
                    .map(|vi| {
                        let v: Vec<f64> = cells
                            .iter()
                            .filter(|c| c.values[ai] == axis.values[vi])
                            .filter_map(f)
                            .collect();
                        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
                    })
                    .collect()
            };
            lines.push(Line {
                name: "pseudo-labels mIoU (vs exact)".into(),
                colour: [120, 120, 120],
                ys: mean_of(&|c| c.pseudo_miou),
            });
            // The images' segmenters (against the exact label images), where a network segments.
            if cells.iter().any(|c| c.segmentation_miou.is_some()) {
                lines.push(Line {
                    name: "image segmentation mIoU".into(),
                    colour: [23, 190, 207],
                    ys: mean_of(&|c| c.segmentation_miou),
                });
                lines.push(Line {
                    name: "colour classifier mIoU".into(),
                    colour: [188, 189, 34],
                    ys: mean_of(&|c| c.colour_classifier_miou),
                });
            }
            let img = plot(
                &format!("mIoU vs {} truth, by {}", truth, axis.field),
                &axis.values,
                &lines,
            );
            let file = format!("plot_{}_{truth}.png", axis.field.replace('.', "_"));
            png::save_atomic(&img, &out.join(file))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::file::MethodScores;

    #[test]
    fn the_csv_has_every_figure_of_a_cell_under_its_name() {
        let ufo = |v: f64| MethodScores {
            method: "ufo".into(),
            mean_iou_pseudo: Some(v),
            accuracy_pseudo: Some(0.5),
            mean_iou_exact: Some(v / 2.0),
            accuracy_exact: None,
            mean_iou_pseudo_std: None,
            mean_iou_exact_std: None,
            mean_iou_pseudo_truth_classes: Some(v + 0.125),
            mean_iou_exact_truth_classes: None,
        };
        let cell = |beams: &str, v: f64| Cell {
            id: format!("beams-{beams}"),
            values: vec![beams.into()],
            methods: vec![ufo(v)],
            converged: true,
            pseudo_accuracy: Some(0.75),
            pseudo_miou: Some(0.25),
            pseudo_miou_truth_classes: Some(0.375),
            segmentation_miou: None,
            colour_classifier_miou: None,
        };
        let axes = [PlanAxis {
            field: "sensors.lidar.beams".into(),
            values: vec!["32".into(), "64".into()],
        }];
        let dir = crate::scratch("sweep-report-csv");
        report(&axes, &[cell("32", 0.25), cell("64", 0.5)], &dir).expect("report");
        let csv = std::fs::read_to_string(dir.join("sweep.csv")).expect("sweep.csv");
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines,
            [
                "sensors.lidar.beams,ufo_miou_pseudo,ufo_acc_pseudo,ufo_miou_exact,ufo_acc_exact,\
                 ufo_miou_pseudo_truth_classes,ufo_miou_exact_truth_classes,pseudo_acc,pseudo_miou,\
                 pseudo_miou_truth_classes,segmentation_miou,colour_classifier_miou",
                "32,0.2500,0.5000,0.1250,,0.3750,,0.7500,0.2500,0.3750,,",
                "64,0.5000,0.5000,0.2500,,0.6250,,0.7500,0.2500,0.3750,,",
            ]
        );
        for truth in ["pseudo", "exact"] {
            let plot = dir.join(format!("plot_sensors_lidar_beams_{truth}.png"));
            assert!(plot.exists(), "{} missing", plot.display());
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
