//! The frames of a split (training or evaluation recordings): the network's input, the frame's
//! pseudo-labels and its exact world truth.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use sim::BevGrid;
use ufo::pseudo::aggregate::SweepMotion;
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

/// The training frames (every `stride`-th of the `train_*` recordings) and the validation
/// frames: those of the `val_*` recordings where there are any (a world of their own,
/// `[split] validation_sequences`: every training frame then trains), taken at the stride that
/// makes them as many as 15% of the training frames, so that a validation costs what the
/// held-out frames cost; else the last 15% of each training sequence, held out
/// ([`hold_out`](crate::pipeline::run::hold_out)).
pub fn load_training(
    input: &Path,
    labels: &Path,
    seg: &ImageSegmenter,
    stride: usize,
) -> Result<(BevGrid, Vec<SplitFrame>, Vec<SplitFrame>)> {
    const SHARE: f64 = 0.15;
    let (grid, train) = load_split(input, labels, seg, Split::Train, stride)?;
    let validation: Vec<Recording> = recordings(input)?
        .into_iter()
        .filter(|r| r.split() == Some(Split::Validation))
        .collect();
    if validation.is_empty() {
        let (train, held) = crate::pipeline::run::hold_out(train, SHARE);
        return Ok((grid, train, held));
    }
    let mut recorded = 0;
    for r in &validation {
        let path = labels.join(&r.name).join("labels.safetensors");
        recorded += ufo::pseudo::labels::load(&path)
            .with_context(|| "run `ufo-bench pseudo-label` on these recordings first")?
            .1
            .len();
    }
    let wanted = ((train.len() as f64 * SHARE).round() as usize).max(1);
    let (g, validation) = load_split(input, labels, seg, Split::Validation, recorded.div_ceil(wanted).max(1))?;
    anyhow::ensure!(
        g == grid,
        "{}: the validation recordings' pseudo-labels are on another grid than the training ones'",
        labels.display()
    );
    Ok((grid, train, validation))
}

/// Where validation frames come from, for a report: "the validation world's `val_*`
/// sequences" or "held out from the training sequences".
pub fn validation_source(validation: &[SplitFrame]) -> &'static str {
    match validation.first() {
        Some(f) if f.sequence.starts_with(Split::Validation.prefix()) => {
            "from the validation world's `val_*` sequences"
        }
        _ => "held out from the training sequences",
    }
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
    // The network sees each return where the pseudo-labels put it.
    let deskew = crate::pipeline::pseudo::deskew(labels)?;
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
            let motion = deskew.then(|| SweepMotion::past(&frames, k)).flatten();
            let scan = ScanInput::from_frame_deskewed(f, motion.as_ref(), features);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::options::{ImageFeatures, SegmenterKind};
    use sim::Scenario;

    /// With a validation world, every training frame trains and the validation frames are the
    /// `val_*` sequences', 15% as many; without one, the last 15% of each training sequence.
    #[test]
    fn validation_frames_come_from_the_validation_world_when_there_is_one() {
        let mut scenario = Scenario::embedded_ci();
        scenario.spec.drive.frames = 20;
        scenario.spec.split.train_sequences = 1;
        scenario.spec.split.train_worlds = 1;
        scenario.spec.split.validation_sequences = 1;
        scenario.spec.split.validation_frames = Some(14);
        let dir = crate::scratch("validation-world");
        let summary = crate::pipeline::simulate::run(&scenario, &dir, false).expect("simulate");
        let world = |name: &str| summary.sequences.iter().find(|s| s.name == name).map(|s| s.world_seed);
        assert_eq!(world("val_00"), Some(scenario.spec.validation_world_spec().seed));
        let frames = |name: &str| summary.sequences.iter().find(|s| s.name == name).map(|s| s.frames);
        assert_eq!((frames("train_00"), frames("val_00")), (Some(20), Some(14)));
        assert!(world("val_00") != world("train_00") && world("val_00") != world("eval_00"));
        let seg = ImageSegmenter::build(
            SegmenterKind::Exact,
            0.0,
            0,
            0,
            ImageFeatures::Penultimate,
            &dir,
            &dir.join("pseudo"),
        )
        .expect("segmenter");
        crate::pipeline::pseudo::run(
            &dir,
            &dir.join("pseudo"),
            &seg,
            None,
            scenario.spec.pipeline.height_crop,
            crate::pipeline::pseudo::Reading::RUN,
        )
        .expect("pseudo-labels");
        let (_, train, validation) = load_training(&dir, &dir.join("pseudo"), &seg, 1).expect("load");
        assert_eq!(train.len(), 20, "every training frame trains");
        assert!(train.iter().all(|f| f.sequence == "train_00"));
        // 15% of 20 is 3: every 5th of the 14 validation frames.
        let picked: Vec<(&str, usize)> = validation.iter().map(|f| (f.sequence.as_str(), f.index)).collect();
        assert_eq!(picked, [("val_00", 0), ("val_00", 5), ("val_00", 10)]);
        assert_eq!(
            validation_source(&validation),
            "from the validation world's `val_*` sequences"
        );
        // Without the validation recordings: the last 3 of the training sequence, held out.
        std::fs::remove_file(dir.join("sequences").join("val_00.mcap")).expect("remove");
        let (_, train, held) = load_training(&dir, &dir.join("pseudo"), &seg, 1).expect("load");
        assert_eq!(train.len(), 17);
        let picked: Vec<usize> = held.iter().map(|f| f.index).collect();
        assert_eq!(picked, [17, 18, 19]);
        assert_eq!(validation_source(&held), "held out from the training sequences");
        std::fs::remove_dir_all(&dir).ok();
    }
}
