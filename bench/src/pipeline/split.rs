//! The frames of a split (training or evaluation recordings): the network's input, the frame's
//! pseudo-labels and its exact world truth.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use sim::BevGrid;
use ufo::train::TrainSample;
use ufo::voxel::ScanInput;

use crate::options::Split;
use crate::pipeline::recordings::{Recording, recordings};
use crate::pipeline::segmenter::ImageSegmenter;
use crate::progress::bar;

/// One frame of a split: the network's input, its pseudo-labels, the exact world truth.
pub struct SplitFrame {
    pub sequence: String,
    pub index: usize,
    /// The frame's stamp, seconds (its log time in the recording).
    pub stamp_s: f64,
    pub sample: TrainSample,
    pub exact: Option<Vec<u8>>,
    /// The exact aggregated truth (the pseudo-label aggregation with exact point labels).
    pub exact_aggregated: Option<Vec<u8>>,
    /// Time of the segmenter's image features for this frame, milliseconds.
    pub features_ms: f64,
}

/// Frames of the recordings of `split`, every `stride`-th, with the pseudo-labels of
/// `labels/SEQUENCE/labels.safetensors`.
pub fn load_split(
    input: &Path,
    labels: &Path,
    seg: &ImageSegmenter,
    split: Split,
    stride: usize,
) -> Result<(BevGrid, Vec<SplitFrame>)> {
    let files: Vec<Recording> = recordings(input)?
        .into_iter()
        .filter(|r| r.split() == Some(split))
        .collect();
    anyhow::ensure!(
        !files.is_empty(),
        "{}: no {}_* recordings (or RELLIS-3D sequences of the split)",
        input.display(),
        split.prefix()
    );
    let mut grid = None;
    let mut out = Vec::new();
    for file in files {
        let name = file.name.clone();
        let label_path = labels.join(&name).join("labels.safetensors");
        let (g, pseudo) = ufo::pseudo::labels::load(&label_path)
            .with_context(|| "run `ufo-bench pseudo-label` on these recordings first")?;
        anyhow::ensure!(
            grid.is_none_or(|x| x == g),
            "{}: grid differs from the other sequences'",
            label_path.display()
        );
        grid = Some(g);
        // The exact aggregated truth, written beside the pseudo-labels for simulated recordings.
        let exact_path = labels.join(&name).join("exact.safetensors");
        let exact_aggregated = match exact_path.exists() {
            true => Some(ufo::pseudo::labels::load(&exact_path)?.1),
            false => None,
        };
        let frames = file.read()?;
        anyhow::ensure!(
            frames.len() == pseudo.len(),
            "{}: {} frames of labels for {} recorded frames",
            label_path.display(),
            pseudo.len(),
            frames.len()
        );
        let b = bar(frames.len().div_ceil(stride.max(1)), "features");
        b.set_message(name.clone());
        for (k, f) in frames.iter().enumerate().step_by(stride.max(1)) {
            let t = Instant::now();
            let features = seg.features(f);
            let features_ms = t.elapsed().as_secs_f64() * 1e3;
            let scan = ScanInput::from_frame(f, features);
            let p = &pseudo[k];
            out.push(SplitFrame {
                sequence: name.clone(),
                index: k,
                stamp_s: f.stamp_s,
                sample: TrainSample {
                    scan,
                    labels: p.labels.clone(),
                    uncertainty: p.uncertainty.clone(),
                },
                exact: f.bev_truth.as_ref().map(|t| t.labels.clone()),
                exact_aggregated: exact_aggregated
                    .as_ref()
                    .and_then(|e| e.get(k))
                    .map(|e| e.labels.clone()),
                features_ms,
            });
            b.inc(1);
        }
        b.finish_and_clear();
    }
    Ok((grid.expect("at least one sequence"), out))
}
