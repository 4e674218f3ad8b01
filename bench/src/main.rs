//! `ufo-bench`: the benchmark harness for off-road semantic terrain mapping.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use sim::Scenario;

mod cmd_ablate;
mod cmd_pseudo;
mod cmd_run;
mod cmd_scan;
mod cmd_simulate;
mod cmd_sweep;
mod cmd_train;
mod cmd_world;
mod png;

/// Benchmark harness for off-road semantic terrain mapping (UFO): procedural worlds, sensors
/// with exact labels, pseudo-labels, fusion network, scores against pseudo and exact truth.
#[derive(Parser, Debug)]
#[command(name = "ufo-bench", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The whole job on a scenario (default: the embedded default scenario): simulate, train
    /// the segmentation network, pseudo-labels and their audit, train UFO and the LiDAR-only
    /// baseline, predict the evaluation sequences, score against pseudo and exact truth.
    Run {
        /// Scenario file (`scenarios/*.toml`); the embedded default when left out.
        scenario: Option<PathBuf>,
        /// Output folder; default `runs/NAME`.
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        options: RunOptions,
    },
    /// Generate a scenario's world and write PNGs of its class map and relief.
    World {
        /// Scenario file; the embedded default when left out.
        scenario: Option<PathBuf>,
        /// Output folder; default `runs/NAME/world`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// One LiDAR scan and one camera frame from a pose on the road: RGB, label and depth
    /// images, the scan projected into the image, the scan from above.
    Scan {
        /// Scenario file; the embedded default when left out.
        scenario: Option<PathBuf>,
        /// Output folder; default `runs/NAME/scan`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Where along the first road to stand, metres of arc length.
        #[arg(long, default_value_t = 0.0)]
        at_m: f32,
    },
    /// Drive and record every sequence of a scenario: MCAP files (Foxglove schemas), and the
    /// RELLIS-3D layout with --rellis.
    Simulate {
        /// Scenario file; the embedded default when left out.
        scenario: Option<PathBuf>,
        /// Output folder; default `runs/NAME`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also export every sequence in the RELLIS-3D folder layout (`OUT/rellis/`).
        #[arg(long)]
        rellis: bool,
    },
    /// Pseudo-labels with uncertainty (Eq. 1-4) for recordings, and their audit against the
    /// exact aggregated truth and the exact world truth.
    PseudoLabel {
        /// A `simulate` output folder, a folder of .mcap files, or one .mcap file.
        recordings: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Segmenter: `oracle` (the noisy oracle), `exact` (the exact label image) or
        /// `network` (trained here on the train_* recordings, scored on the others beside a
        /// per-pixel colour classifier).
        #[arg(long, default_value = "oracle")]
        segmenter: String,
        /// Training steps of the segmentation network.
        #[arg(long, default_value_t = 300)]
        seg_steps: usize,
        /// Noise of the oracle, in [0, 1].
        #[arg(long, default_value_t = 0.2)]
        noise: f32,
    },
    /// Train the fusion network on the train_* recordings and their pseudo-labels (resumes
    /// from OUT/checkpoint when interrupted).
    Train {
        /// A `simulate` output folder (or a folder of .mcap files).
        recordings: PathBuf,
        /// The `pseudo-label` output folder (labels and the segmenter).
        #[arg(long)]
        labels: PathBuf,
        /// Output folder for the model.
        #[arg(long)]
        out: PathBuf,
        /// ufo, lidar_only, early_fusion, no_attention or no_multiscale.
        #[arg(long, default_value = "ufo")]
        variant: String,
        /// Plain cross-entropy instead of Eq. 5.
        #[arg(long)]
        plain_loss: bool,
        /// Epochs (default: the preset's).
        #[arg(long)]
        epochs: Option<usize>,
        /// Use every n-th training frame.
        #[arg(long, default_value_t = 1)]
        stride: usize,
    },
    /// Predict the eval_* recordings with a trained model, from one scan and one image per
    /// frame, and score against the pseudo truth and the exact truth.
    Predict {
        /// A `simulate` output folder (or a folder of .mcap files).
        recordings: PathBuf,
        /// The `pseudo-label` output folder.
        #[arg(long)]
        labels: PathBuf,
        /// The `train` output folder.
        #[arg(long)]
        model: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Which recordings: `eval` (held out) or `train` (to see the generalisation gap).
        #[arg(long, default_value = "eval")]
        split: String,
    },
    /// Train the variants (fusion on/off, Eq. 5 on/off, early fusion, without attention,
    /// without multi-scale) on the same pseudo-labels and print Tables II and III.
    Ablate {
        /// Scenario file; the embedded default when left out.
        scenario: Option<PathBuf>,
        /// Output folder; default `runs/NAME-ablate`.
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        options: RunOptions,
    },
    /// A grid of full runs over scenario fields and run options (SWEEP.toml; see
    /// `sweeps/ci.toml`): one table, a CSV, PNG plots and regression gates; finished
    /// cells are skipped on a re-run.
    Sweep {
        /// The sweep file.
        sweep: PathBuf,
        /// Output folder; default `runs/sweep-NAME`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Cells run at once (default: the file's `jobs`, else 1).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// Check a scenario file and print it fully resolved (every default filled in).
    Check {
        /// Scenario file.
        scenario: PathBuf,
    },
}

/// Options of `run`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunOptions {
    /// Segmenter of the pseudo-labels and source of image features: `network` (trained here),
    /// `oracle` (noisy oracle) or `exact`.
    #[arg(long, default_value = "network")]
    pub segmenter: String,
    /// Noise of the oracle segmenter, in [0, 1].
    #[arg(long, default_value_t = 0.2)]
    pub noise: f32,
    /// Training steps of the segmentation network.
    #[arg(long, default_value_t = 300)]
    pub seg_steps: usize,
    /// Fusion-network epochs. 1 by default so that the default scenario finishes in about
    /// 10 minutes on 2 cores; the paper trains 30.
    #[arg(long, default_value_t = 1)]
    pub epochs: usize,
    /// Train on every n-th frame of the training sequences.
    #[arg(long, default_value_t = 12)]
    pub train_stride: usize,
    /// Predict every n-th frame of the evaluation sequences.
    #[arg(long, default_value_t = 3)]
    pub eval_stride: usize,
}

fn segmenter(
    recordings: &std::path::Path,
    out: &std::path::Path,
    kind: &str,
    noise: f32,
    seg_steps: usize,
) -> Result<cmd_pseudo::ImageSegmenter> {
    anyhow::ensure!((0.0..=1.0).contains(&noise), "--noise {noise}: must be in [0, 1]");
    Ok(match kind {
        "exact" => cmd_pseudo::ImageSegmenter::Oracle(ufo::Segmenter::Exact),
        "oracle" => cmd_pseudo::ImageSegmenter::Oracle(ufo::Segmenter::NoisyOracle { noise, seed: 1 }),
        "network" => {
            let cfg = ufo::nn::seg2d::SegTrainConfig {
                steps: seg_steps,
                ..ufo::nn::seg2d::SegTrainConfig::lean()
            };
            let (seg, report) = cmd_pseudo::train_network(recordings, out, cfg)?;
            let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{:.1}%", 100.0 * v));
            println!(
                "segmentation network: {} images, {:.0} s, loss {:.3} -> {:.3}; held-out mIoU {} (accuracy {}), colour classifier mIoU {} (accuracy {})",
                report.training_images,
                report.training_secs,
                report.first_loss,
                report.last_loss,
                pct(report.held_out_mean_iou),
                pct(report.held_out_accuracy),
                pct(report.colour_classifier_mean_iou),
                pct(report.colour_classifier_accuracy)
            );
            seg
        }
        other => anyhow::bail!("--segmenter {other}: expected `network`, `exact` or `oracle`"),
    })
}

fn variant(name: &str) -> Result<ufo::nn::fusion::Variant> {
    ufo::nn::fusion::Variant::parse(name).with_context(|| {
        format!("--variant {name}: expected one of ufo, lidar_only, early_fusion, no_attention, no_multiscale")
    })
}

fn load(path: &Option<PathBuf>) -> Result<Scenario> {
    Ok(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::embedded_default(),
    })
}

fn run(cli: Cli) -> Result<()> {
    let default_run = || {
        let cli = Cli::parse_from(["ufo-bench", "run"]);
        cli.command.expect("run")
    };
    match cli.command.unwrap_or_else(default_run) {
        Command::Run { scenario, out, options } => {
            let scenario = load(&scenario)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(&scenario.name));
            cmd_run::run(&scenario, &out, &options)?;
        }
        Command::Ablate { scenario, out, options } => {
            let scenario = load(&scenario)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-ablate", scenario.name)));
            let md = cmd_ablate::run(&scenario, &out, &options)?;
            println!("{md}");
            println!("ablation.md and ablation.json in {}", out.display());
        }
        Command::Sweep { sweep, out, jobs } => cmd_sweep::run(&sweep, out, jobs)?,
        Command::World { scenario, out } => {
            let scenario = load(&scenario)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(&scenario.name).join("world"));
            let (_, summary) = cmd_world::run(&scenario, &out)?;
            cmd_world::print(&summary, &out);
        }
        Command::Scan { scenario, out, at_m } => {
            let scenario = load(&scenario)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(&scenario.name).join("scan"));
            let summary = cmd_scan::run(&scenario, &out, at_m)?;
            cmd_scan::print(&summary, &out);
        }
        Command::Simulate { scenario, out, rellis } => {
            let scenario = load(&scenario)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(&scenario.name));
            let summary = cmd_simulate::run(&scenario, &out, rellis)?;
            cmd_simulate::print(&summary, &out);
        }
        Command::PseudoLabel {
            recordings,
            out,
            segmenter: kind,
            noise,
            seg_steps,
        } => {
            let seg = segmenter(&recordings, &out, &kind, noise, seg_steps)?;
            let results = cmd_pseudo::run(&recordings, &out, &seg, None)?;
            cmd_pseudo::print(&results, &out);
        }
        Command::Train {
            recordings,
            labels,
            out,
            variant: name,
            plain_loss,
            epochs,
            stride,
        } => {
            let seg = cmd_pseudo::ImageSegmenter::load(&labels)?;
            let (grid, frames) = cmd_train::load_split(&recordings, &labels, &seg, "train", stride)?;
            let opt = cmd_train::TrainOptions {
                variant: variant(&name)?,
                uncertainty_weighted: !plain_loss,
                epochs,
            };
            let s = cmd_train::train_on(&frames, &grid, &seg, &out, &opt)?;
            println!(
                "trained {} on {} frames: {} steps in {:.0} s, loss {:.3} -> {:.3}; model in {}",
                name,
                s.frames,
                s.report.steps,
                s.report.secs,
                s.report.losses.first().copied().unwrap_or(f32::NAN),
                s.report.losses.last().copied().unwrap_or(f32::NAN),
                out.display()
            );
        }
        Command::Predict {
            recordings,
            labels,
            model,
            out,
            split,
        } => {
            anyhow::ensure!(
                split == "eval" || split == "train",
                "--split {split}: expected `eval` or `train`"
            );
            let seg = cmd_pseudo::ImageSegmenter::load(&labels)?;
            let net = cmd_train::load_model(&model)?;
            let (grid, frames) = cmd_train::load_split(&recordings, &labels, &seg, &split, 1)?;
            let s = cmd_train::predict_on(&frames, &grid, &net, net.config.variant.name(), &out)?;
            print!("{}", cmd_train::table(&[&s]));
            for l in &s.latency {
                println!("{:>16}: median {:.1} ms, p99 {:.1} ms", l.stage, l.median_ms, l.p99_ms);
            }
            println!("predictions and predict.json in {}", out.display());
        }
        Command::Check { scenario } => {
            let scenario = Scenario::load(&scenario)?;
            print!("{}", scenario.to_toml());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
