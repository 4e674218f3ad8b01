//! `ufo-bench`: the benchmark harness for off-road semantic terrain mapping.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use sim::Scenario;

mod cmd_pseudo;
mod cmd_scan;
mod cmd_simulate;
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
    /// Run every stage this build has on a scenario (default: the embedded default scenario).
    Run {
        /// Scenario file (`scenarios/*.toml`); the embedded default when left out.
        scenario: Option<PathBuf>,
        /// Output folder; default `runs/NAME`.
        #[arg(long)]
        out: Option<PathBuf>,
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
        /// `network` (trained here on the train_* recordings; it does not beat a colour
        /// classifier yet).
        #[arg(long, default_value = "oracle")]
        segmenter: String,
        /// Training steps of the segmentation network.
        #[arg(long, default_value_t = 300)]
        seg_steps: usize,
        /// Noise of the oracle, in [0, 1].
        #[arg(long, default_value_t = 0.2)]
        noise: f32,
    },
    /// Check a scenario file and print it fully resolved (every default filled in).
    Check {
        /// Scenario file.
        scenario: PathBuf,
    },
}

fn load(path: &Option<PathBuf>) -> Result<Scenario> {
    Ok(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::embedded_default(),
    })
}

fn run(cli: Cli) -> Result<()> {
    match cli.command.unwrap_or(Command::Run { scenario: None, out: None }) {
        Command::Run { scenario, out } => {
            let scenario = load(&scenario)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(&scenario.name));
            std::fs::create_dir_all(&out)?;
            png::write_atomic(&out.join("scenario.toml"), &scenario.to_toml())?;
            let world_dir = out.join("world");
            let (_, summary) = cmd_world::run(&scenario, &world_dir)?;
            cmd_world::print(&summary, &world_dir);
            let scan_dir = out.join("scan");
            let summary = cmd_scan::run(&scenario, &scan_dir, 0.0)?;
            cmd_scan::print(&summary, &scan_dir);
            println!("stages in this build: world, sensors (scan). `ufo-bench simulate` drives and records the sequences; pseudo-labels, the fusion network and scoring are not built yet.");
            println!("resolved scenario: {}", out.join("scenario.toml").display());
        }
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
        Command::PseudoLabel { recordings, out, segmenter, noise, seg_steps } => {
            anyhow::ensure!((0.0..=1.0).contains(&noise), "--noise {noise}: must be in [0, 1]");
            let segmenter = match segmenter.as_str() {
                "exact" => cmd_pseudo::ImageSegmenter::Oracle(ufo::Segmenter::Exact),
                "oracle" => cmd_pseudo::ImageSegmenter::Oracle(ufo::Segmenter::NoisyOracle { noise, seed: 1 }),
                "network" => {
                    let cfg = ufo::seg2d::SegTrainConfig { steps: seg_steps, ..ufo::seg2d::SegTrainConfig::lean() };
                    let (seg, report) = cmd_pseudo::train_network(&recordings, &out, cfg)?;
                    let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{:.1}%", 100.0 * v));
                    println!(
                        "segmentation network: {} images, {:.0} s, loss {:.3} -> {:.3}; held-out mIoU {} (accuracy {}), colour classifier mIoU {} (accuracy {})",
                        report.training_images, report.training_secs, report.first_loss, report.last_loss,
                        pct(report.held_out_mean_iou), pct(report.held_out_accuracy), pct(report.colour_classifier_mean_iou), pct(report.colour_classifier_accuracy)
                    );
                    seg
                }
                other => anyhow::bail!("--segmenter {other}: expected `network`, `exact` or `oracle`"),
            };
            let results = cmd_pseudo::run(&recordings, &out, &segmenter, None)?;
            cmd_pseudo::print(&results, &out);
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
