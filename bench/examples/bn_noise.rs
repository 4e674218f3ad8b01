//! Diagnostic: how much of a validation's noise is BatchNorm's running statistics? Loads a
//! trained model of a `run` folder, replaces its statistics by precise BN from windows of 4
//! and of 16 training batches at 6 different steps, and prints each one's validation loss and
//! mIoU (what `ufo::train::FAST_PRECISE_BN_BATCHES` was chosen from):
//!
//! ```text
//! cargo run --release -p bench --example bn_noise -- runs/default runs/default/models/ufo/seed-1007
//! ```
use std::path::PathBuf;

use anyhow::{Context, Result};
use bench::pipeline::segmenter::ImageSegmenter;
use bench::pipeline::split::load_training;
use burn::prelude::*;
use ufo::nn::fusion::{FusionNet, NetConfig};
use ufo::train::TrainConfig;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [run, model_dir] = args.as_slice() else {
        anyhow::bail!("usage: bn_noise RUN_FOLDER MODEL_FOLDER (e.g. runs/default runs/default/models/ufo/seed-7)");
    };
    let (run, model_dir) = (PathBuf::from(run), PathBuf::from(model_dir));
    let pseudo = run.join("pseudo");
    let seg = ImageSegmenter::load(&pseudo)?;
    let (_, train, val) = load_training(&run.join("sequences"), &pseudo, &seg, 1)?;
    let samples: Vec<_> = train.iter().map(|f| f.sample.clone()).collect();
    let held: Vec<_> = val.iter().map(|f| f.sample.clone()).collect();
    let read = |name: &str| -> Result<serde_json::Value> {
        let path = model_dir.join(name);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    };
    let net: NetConfig = serde_json::from_value(read("config.json")?)?;
    let summary = read("train.json")?;
    let cfg: TrainConfig = serde_json::from_value(summary["train"].clone())?;
    let device = Device::flex().autodiff();
    let fresh = || -> Result<FusionNet> {
        let m = ufo::nn::seeded(&device, 0, || FusionNet::new(&net, &device));
        Ok(ufo::train::load_weights(m, &model_dir.join("model.safetensors"))?)
    };
    let score = |m: &FusionNet| {
        let (loss, c) = ufo::train::validate(&m.clone().valid(), &net, &cfg, &held);
        (loss, 100.0 * c.mean_iou().unwrap_or(0.0))
    };
    let (l, i) = score(&fresh()?);
    println!("stored statistics: loss {l:.4} mIoU {i:.2}");
    for batches in [4usize, 16] {
        let mut out = Vec::new();
        for w in 0..6 {
            let m = fresh()?;
            let c = TrainConfig {
                precise_bn_batches: batches,
                ..cfg.clone()
            };
            ufo::train::precise_batch_norm(&m, &net, &c, &samples, 1000 + 97 * w);
            out.push(score(&m));
        }
        let ls: Vec<String> = out.iter().map(|(l, i)| format!("{l:.3}/{i:.1}")).collect();
        println!("{batches:>3} batches: {}", ls.join(" "));
    }
    Ok(())
}
