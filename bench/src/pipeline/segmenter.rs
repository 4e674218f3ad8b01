//! The image segmenter of a run: an oracle (exact or noisy) or the segmentation network trained
//! on the `train_*` recordings; its files (`segmenter.json`, `segnet.safetensors`) so that
//! `train` and `predict` rebuild the same one.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;
use sim::Class;
use ufo::Segmenter;
use ufo::nn::seg2d::{
    ColourClassifier, SegNet, SegSample, SegTrainConfig, image_features, one_hot_features, resize_label, resize_rgb,
    segment, train,
};
use ufo::voxel::FeatureMap;

use crate::options::{ImageFeatures, SegmenterKind, Split};
use crate::pipeline::recordings::{Recording, recordings};
use crate::report::{pct, png};

/// How images are segmented.
pub enum ImageSegmenter {
    /// No training: exact or noisy-oracle.
    Oracle(Segmenter),
    /// The segmentation network, trained on the `train_*` recordings, and what of it the
    /// fusion network reads.
    Network(Box<SegNet>, SegTrainConfig, ImageFeatures),
}

/// What `segmenter.json` records, so that `train` and `predict` rebuild the same segmenter.
#[derive(Debug, Serialize, serde::Deserialize)]
struct SegmenterFile {
    /// `exact`, `oracle` or `network` (weights in `segnet.safetensors`).
    kind: String,
    noise: f32,
    seed: u64,
    width: usize,
    height: usize,
    /// The network's image features; files written before the field: the penultimate map.
    #[serde(default)]
    image_features: ImageFeatures,
}

impl ImageSegmenter {
    /// A class index per pixel of the frame's image, or [`sim::SKY_LABEL`] for the sky (the
    /// oracles read it off the depth image, where one was recorded).
    pub fn segment(&self, f: &sim::Frame) -> Vec<u8> {
        match self {
            ImageSegmenter::Oracle(s) => {
                s.segment(&f.image.label_with_sky(), f.image.width, f.image.height, f.index as u64)
            }
            ImageSegmenter::Network(model, cfg, _) => segment(
                model,
                cfg,
                &f.image.rgb,
                f.image.width as usize,
                f.image.height as usize,
            ),
        }
    }

    /// The image features the fusion network samples: the network's penultimate feature map
    /// (and its class probabilities, as asked), or one-hot labels of an oracle segmentation at
    /// 80 x 50.
    pub fn features(&self, f: &sim::Frame) -> FeatureMap {
        let (w, h) = (f.image.width as usize, f.image.height as usize);
        match self {
            ImageSegmenter::Oracle(s) => {
                let label = s.segment(&f.image.label, f.image.width, f.image.height, f.index as u64);
                one_hot_features(&label, w, h, 80, 50)
            }
            ImageSegmenter::Network(model, cfg, which) => {
                image_features(model, cfg, &f.image.rgb, w, h, which.with_probabilities())
            }
        }
    }

    /// Channels of [`ImageSegmenter::features`].
    pub fn feature_channels(&self) -> usize {
        match self {
            ImageSegmenter::Oracle(_) => Class::COUNT,
            ImageSegmenter::Network(_, _, which) => {
                ufo::nn::seg2d::FEATURE_CHANNELS
                    + if which.with_probabilities() {
                        ufo::nn::seg2d::SEG_CLASSES
                    } else {
                        0
                    }
            }
        }
    }

    /// Writes `segmenter.json` (and `segnet.safetensors` for the network) into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let file = match self {
            ImageSegmenter::Oracle(ufo::Segmenter::Exact) => SegmenterFile {
                kind: "exact".into(),
                noise: 0.0,
                seed: 0,
                width: 0,
                height: 0,
                image_features: ImageFeatures::Penultimate,
            },
            ImageSegmenter::Oracle(ufo::Segmenter::NoisyOracle { noise, seed }) => SegmenterFile {
                kind: "oracle".into(),
                noise: *noise,
                seed: *seed,
                width: 0,
                height: 0,
                image_features: ImageFeatures::Penultimate,
            },
            ImageSegmenter::Network(model, cfg, which) => {
                ufo::train::save_weights(model.as_ref(), &dir.join("segnet.safetensors"))?;
                SegmenterFile {
                    kind: "network".into(),
                    noise: 0.0,
                    seed: cfg.seed,
                    width: cfg.width,
                    height: cfg.height,
                    image_features: *which,
                }
            }
        };
        png::write_atomic(&dir.join("segmenter.json"), &serde_json::to_string_pretty(&file)?)
    }

    /// Reads what [`ImageSegmenter::save`] wrote.
    pub fn load(dir: &Path) -> Result<ImageSegmenter> {
        let path = dir.join("segmenter.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {} (run `ufo-bench pseudo-label` first)", path.display()))?;
        let file: SegmenterFile = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        Ok(match file.kind.as_str() {
            "exact" => ImageSegmenter::Oracle(ufo::Segmenter::Exact),
            "oracle" => ImageSegmenter::Oracle(ufo::Segmenter::NoisyOracle {
                noise: file.noise,
                seed: file.seed,
            }),
            "network" => {
                let cfg = SegTrainConfig {
                    width: file.width,
                    height: file.height,
                    seed: file.seed,
                    ..SegTrainConfig::lean()
                };
                let model = ufo::train::load_weights(
                    ufo::nn::seeded(&burn::prelude::Device::flex(), 0, || {
                        SegNet::new(&burn::prelude::Device::flex())
                    }),
                    &dir.join("segnet.safetensors"),
                )
                .with_context(|| {
                    format!(
                        "{}: weights of another network than this build's (those written before \
                         the sky became its eleventh class have 10 outputs): run `ufo-bench \
                         pseudo-label` again",
                        dir.display()
                    )
                })?;
                ImageSegmenter::Network(Box::new(model), cfg, file.image_features)
            }
            other => anyhow::bail!(
                "{}: field `kind` = {other:?}: expected \"exact\", \"oracle\" or \"network\"",
                path.display()
            ),
        })
    }
}

/// What training the network gave (also in `segmentation.json`).
#[derive(Debug, Serialize, serde::Deserialize)]
pub struct SegmentationReport {
    pub training_images: usize,
    pub training_s: f64,
    pub first_loss: f32,
    pub last_loss: f32,
    /// On the evaluation recordings (never trained on): network and per-pixel colour classifier.
    pub held_out_mean_iou: Option<f64>,
    pub held_out_accuracy: Option<f64>,
    pub colour_classifier_mean_iou: Option<f64>,
    pub colour_classifier_accuracy: Option<f64>,
    /// IoU per class on the held-out frames (classes absent there: null), network and colour
    /// classifier.
    #[serde(default)]
    pub held_out_class_iou: BTreeMap<String, Option<f64>>,
    #[serde(default)]
    pub colour_classifier_class_iou: BTreeMap<String, Option<f64>>,
}

impl SegmentationReport {
    /// The report a run with the network segmenter left in `pseudo_dir` (its `pseudo/`
    /// folder); `None` for a run with an oracle segmenter, or a file that does not parse.
    pub fn load(pseudo_dir: &Path) -> Option<SegmentationReport> {
        serde_json::from_str(&std::fs::read_to_string(pseudo_dir.join("segmentation.json")).ok()?).ok()
    }
}

/// Trains the segmentation network on the `train_*` recordings and scores it on the others
/// but the `val_*` ones.
pub fn train_network(
    input: &Path,
    out: &Path,
    cfg: SegTrainConfig,
    features: ImageFeatures,
) -> Result<(ImageSegmenter, SegmentationReport)> {
    let files = recordings(input)?;
    let is_train = |r: &Recording| r.split() == Some(Split::Train);
    let mut samples = Vec::new();
    for file in files.iter().filter(|p| is_train(p)) {
        // Frames without a label image (RELLIS-3D labels a subset) teach nothing.
        for f in file
            .read()?
            .iter()
            .step_by(2)
            .filter(|f| f.image.label.iter().any(|&c| c != sim::UNKNOWN_LABEL))
        {
            let (w, h) = (f.image.width as usize, f.image.height as usize);
            samples.push(SegSample {
                rgb: resize_rgb(&f.image.rgb, w, h, cfg.width, cfg.height),
                label: resize_label(&f.image.label_with_sky(), w, h, cfg.width, cfg.height),
            });
        }
    }
    anyhow::ensure!(
        !samples.is_empty(),
        "{}: no train_* recordings to train the segmentation network on",
        input.display()
    );
    eprintln!(
        "training the segmentation network on {} images ({} steps of {})...",
        samples.len(),
        cfg.steps,
        cfg.batch
    );
    let start = Instant::now();
    let (model, losses) = train(&samples, &cfg);
    let training_s = start.elapsed().as_secs_f64();
    let colour = ColourClassifier::fit(&samples);
    let (mut net, mut base) = (ufo::ConfusionMatrix::default(), ufo::ConfusionMatrix::default());
    // Scored on the evaluation recordings (and any of no split), not the validation world's.
    let held_out = |r: &Recording| !is_train(r) && r.split() != Some(Split::Validation);
    for file in files.iter().filter(|p| held_out(p)) {
        for f in file.read()?.iter().step_by(5) {
            let labels = segment(
                &model,
                &cfg,
                &f.image.rgb,
                f.image.width as usize,
                f.image.height as usize,
            );
            // Scored in the ten classes: the sky is `void` there.
            net.add(
                &f.image.label,
                &labels.into_iter().map(sim::sky_as_void).collect::<Vec<u8>>(),
            );
            base.add(&f.image.label, &colour.segment(&f.image.rgb));
        }
    }
    let report = SegmentationReport {
        training_images: samples.len(),
        training_s,
        first_loss: losses.first().copied().unwrap_or(f32::NAN),
        last_loss: losses.last().copied().unwrap_or(f32::NAN),
        held_out_mean_iou: net.mean_iou(),
        held_out_accuracy: net.overall_accuracy(),
        colour_classifier_mean_iou: base.mean_iou(),
        colour_classifier_accuracy: base.overall_accuracy(),
        held_out_class_iou: Class::ALL.iter().map(|c| (c.name().to_string(), net.iou(*c))).collect(),
        colour_classifier_class_iou: Class::ALL
            .iter()
            .map(|c| (c.name().to_string(), base.iou(*c)))
            .collect(),
    };
    std::fs::create_dir_all(out)?;
    png::write_atomic(&out.join("segmentation.json"), &serde_json::to_string_pretty(&report)?)?;
    Ok((ImageSegmenter::Network(Box::new(model), cfg, features), report))
}

impl ImageSegmenter {
    /// The segmenter a run asks for; the network is trained here (`seg_steps` steps from the
    /// seed `seg_seed`) on the `train_*` recordings under `recordings` (its report goes to
    /// `out/segmentation.json`) and gives the fusion network `features`.
    pub fn build(
        kind: SegmenterKind,
        noise: f32,
        seg_steps: usize,
        seg_seed: u64,
        features: ImageFeatures,
        recordings: &Path,
        out: &Path,
    ) -> Result<Self> {
        anyhow::ensure!((0.0..=1.0).contains(&noise), "noise {noise}: must be in [0, 1]");
        Ok(match kind {
            SegmenterKind::Exact => ImageSegmenter::Oracle(Segmenter::Exact),
            SegmenterKind::Oracle => ImageSegmenter::Oracle(Segmenter::NoisyOracle { noise, seed: 1 }),
            SegmenterKind::Network => {
                let cfg = SegTrainConfig {
                    seed: seg_seed,
                    ..SegTrainConfig::lean().with_steps(seg_steps)
                };
                let (seg, report) = train_network(recordings, out, cfg, features)?;
                println!(
                    "segmentation network: {} images, {:.0} s, loss {:.3} -> {:.3}; held-out mIoU {}% (accuracy {}%), \
                     colour classifier mIoU {}% (accuracy {}%)",
                    report.training_images,
                    report.training_s,
                    report.first_loss,
                    report.last_loss,
                    pct(report.held_out_mean_iou),
                    pct(report.held_out_accuracy),
                    pct(report.colour_classifier_mean_iou),
                    pct(report.colour_classifier_accuracy)
                );
                seg
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `train_network` writes loads back, and the report's section shows it; a file of an
    /// older run without the per-class IoU loads with the section's first table only; no
    /// file (an oracle run) is no report.
    #[test]
    fn the_segmentation_report_loads_back_into_the_runs_section() {
        let dir = crate::scratch("segmentation-report");
        assert!(SegmentationReport::load(&dir).is_none());
        let report = SegmentationReport {
            training_images: 400,
            training_s: 65.4,
            first_loss: 2.3,
            last_loss: 0.26,
            held_out_mean_iou: Some(0.502),
            held_out_accuracy: Some(0.908),
            colour_classifier_mean_iou: Some(0.325),
            colour_classifier_accuracy: Some(0.796),
            held_out_class_iou: Class::ALL.iter().map(|c| (c.name().to_string(), Some(0.5))).collect(),
            colour_classifier_class_iou: Class::ALL.iter().map(|c| (c.name().to_string(), None)).collect(),
        };
        let path = dir.join("segmentation.json");
        std::fs::write(&path, serde_json::to_string(&report).expect("json")).expect("write");
        let back = SegmentationReport::load(&dir).expect("loads");
        let section = crate::report::table::segmentation_section(&back);
        assert!(
            section.contains("400 images of the training sequences, 65 s"),
            "{section}"
        );
        assert!(section.contains("| network | 50.2 | 90.8 |"), "{section}");
        assert!(section.contains("| rubble | 50.0 | n/a |"), "{section}");
        let old = r#"{"training_images": 10, "training_s": 1.0, "first_loss": 2.0, "last_loss": 1.0,
            "held_out_mean_iou": 0.4, "held_out_accuracy": 0.8, "colour_classifier_mean_iou": 0.3,
            "colour_classifier_accuracy": 0.7}"#;
        std::fs::write(&path, old).expect("write");
        let section = crate::report::table::segmentation_section(&SegmentationReport::load(&dir).expect("loads"));
        assert!(
            section.contains("| colour classifier | 30.0 | 70.0 |") && !section.contains("| class |"),
            "{section}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A network segmenter's `segmenter.json` keeps what it gives the fusion network, so that
    /// `train` and `predict` read the channels `pseudo-label` chose; a file written before the
    /// field reads as the penultimate map it then was.
    #[test]
    fn the_image_features_load_back_and_old_files_read_as_the_penultimate_map() {
        let dir = crate::scratch("segmenter-features");
        let device = burn::prelude::Device::flex();
        let cfg = SegTrainConfig {
            width: 64,
            height: 32,
            ..SegTrainConfig::lean()
        };
        let model = ufo::nn::seeded(&device, 0, || SegNet::new(&device));
        let seg = ImageSegmenter::Network(Box::new(model), cfg, ImageFeatures::WithProbabilities);
        assert_eq!(
            seg.feature_channels(),
            ufo::nn::seg2d::FEATURE_CHANNELS + ufo::nn::seg2d::SEG_CLASSES
        );
        seg.save(&dir).expect("save");
        let back = ImageSegmenter::load(&dir).expect("load");
        assert_eq!(back.feature_channels(), seg.feature_channels());
        let path = dir.join("segmenter.json");
        let old = r#"{"kind": "network", "noise": 0.0, "seed": 5, "width": 64, "height": 32}"#;
        std::fs::write(&path, old).expect("write");
        let old = ImageSegmenter::load(&dir).expect("load");
        assert_eq!(old.feature_channels(), ufo::nn::seg2d::FEATURE_CHANNELS);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
