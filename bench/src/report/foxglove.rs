//! `results/SEQUENCE.mcap`: a run's BEV layers of each evaluation sequence for Foxglove, at the
//! log times of the recording, so that both files opened together (and `docs/foxglove-layout.json`)
//! show prediction, pseudo-label and truth over the point cloud and the image.
//!
//! Topics, all foxglove.Grid in the LiDAR frame with `red`, `green`, `blue`, `alpha` per cell:
//! `/bev/pseudo_label` (class), `/bev/uncertainty` (value: Eq. 4's normalised entropy, green 0 to
//! red 1; transparent where no pseudo-label), `/bev/truth` (class, the exact world truth) and
//! `/bev/prediction/METHOD` (class, the first seed's network).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use sim::record::mcap::{GridValues, Recorder, bev_classes, bev_grid};
use sim::{BevGrid, UNKNOWN_LABEL};

use crate::pipeline::predict::Predictions;
use crate::pipeline::split::SplitFrame;

/// The colour of an uncertainty in [0, 1]: green (certain) to red; transparent without a label.
pub fn uncertainty_rgba(u: f32, labelled: bool) -> [u8; 4] {
    if !labelled || !u.is_finite() {
        return [0, 0, 0, 0];
    }
    let u = u.clamp(0.0, 1.0);
    [(255.0 * u).round() as u8, (255.0 * (1.0 - u)).round() as u8, 0, 255]
}

/// Writes one results MCAP per sequence of `frames` into `dir`; `methods` are each method's
/// predictions. Returns the files written.
pub fn write_results(
    dir: &Path,
    grid: &BevGrid,
    frames: &[SplitFrame],
    methods: &[(&str, &Predictions)],
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut by_sequence: BTreeMap<&str, Vec<&SplitFrame>> = BTreeMap::new();
    for f in frames {
        by_sequence.entry(f.sequence.as_str()).or_default().push(f);
    }
    let mut written = Vec::new();
    for (sequence, frames) in by_sequence {
        let path = dir.join(format!("{sequence}.mcap"));
        let mut r = Recorder::results(&path)?;
        for f in frames {
            let t = f.stamp_s;
            let labels = &f.sample.labels;
            r.put_grid("/bev/pseudo_label", t, &bev_classes(t, grid, labels))?;
            let u = &f.sample.uncertainty;
            r.put_grid(
                "/bev/uncertainty",
                t,
                &bev_grid(t, grid, GridValues::Scalar(u), |k| {
                    uncertainty_rgba(u[k], labels[k] != UNKNOWN_LABEL)
                }),
            )?;
            if let Some(truth) = &f.exact {
                r.put_grid("/bev/truth", t, &bev_classes(t, grid, truth))?;
            }
            for (method, predictions) in methods {
                let Some((indices, maps)) = predictions.get(sequence) else {
                    continue;
                };
                let Some(at) = indices.iter().position(|&i| i as usize == f.index) else {
                    continue;
                };
                r.put_grid(
                    &format!("/bev/prediction/{method}"),
                    t,
                    &bev_classes(t, grid, &maps[at]),
                )?;
            }
        }
        r.finish()?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uncertainty_runs_green_to_red_and_hides_unlabelled_cells() {
        assert_eq!(uncertainty_rgba(0.0, true), [0, 255, 0, 255]);
        assert_eq!(uncertainty_rgba(1.0, true), [255, 0, 0, 255]);
        assert_eq!(uncertainty_rgba(2.0, true), [255, 0, 0, 255]);
        assert_eq!(uncertainty_rgba(0.5, false)[3], 0);
        assert_eq!(uncertainty_rgba(f32::NAN, true)[3], 0);
    }
}
