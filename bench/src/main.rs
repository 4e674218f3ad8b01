//! `ufo-bench`: the benchmark harness for off-road semantic terrain mapping. The command line
//! and what each command prints; the work is in the `bench` library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use bench::options::{
    CropArg, ImageFeatures, PresetArg, Protocol, RunOptions, SegmenterKind, Split, VariantArg, at_least_one,
    positive_m, unit_interval,
};
use bench::pipeline::segmenter::ImageSegmenter;
use bench::pipeline::{ablate, predict, pseudo, run, simulate, split, train};
use bench::report::{console, table};
use bench::{inspect, sweep};
use clap::{Parser, Subcommand};
use sim::Scenario;
use sim::scenario::spec::PipelinePreset;
use ufo::nn::seg2d::SegTrainConfig;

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
        /// Network preset (BEV grid, voxels, channels); default: the scenario's `[pipeline] preset`.
        #[arg(long, value_enum)]
        preset: Option<PresetArg>,
        /// Run on these recordings instead of simulating the scenario: a `simulate` output, a
        /// folder of .mcap files, a RELLIS-3D sequence folder or the dataset's root. The run
        /// starts at the pseudo-labels; the scenario gives the preset and the height crop.
        #[arg(long)]
        recordings: Option<PathBuf>,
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
        /// Also write the whole world as a triangle mesh (binary PLY with a class, an instance
        /// and a colour per face; MeshLab, Blender, trimesh and Open3D read it).
        #[arg(long)]
        mesh: Option<PathBuf>,
        /// Simulated time the mesh's actors are placed at, seconds.
        #[arg(long, default_value_t = 0.0, requires = "mesh")]
        mesh_time_s: f64,
        /// Largest distance of a tessellated face from its curved primitive, metres.
        #[arg(long, default_value_t = sim::world::mesh::DEFAULT_TOLERANCE_M, value_parser = positive_m, requires = "mesh")]
        mesh_tolerance_m: f32,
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
        /// Also write the scan's rays, world frame: float32 array (rays, 7) of origin x y z,
        /// unit direction x y z and maximum range, in scan order (column * beams + ring).
        #[arg(long)]
        rays: Option<PathBuf>,
        /// Also write the scan's geometric hits (no noise or dropout) in the same order: a
        /// record array of `range_m` (float32, inf: no hit), `class` (uint8, 255: no hit) and
        /// `instance` (uint32).
        #[arg(long)]
        hits: Option<PathBuf>,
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
        /// A `simulate` output folder, a folder of .mcap files, one .mcap file, a RELLIS-3D
        /// sequence folder, or a folder of them (the dataset's root).
        recordings: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Segmenter: the noisy oracle, the exact label image, or the network (trained here on
        /// the train_* recordings, scored on the others beside a per-pixel colour classifier).
        #[arg(long, value_enum, default_value_t = SegmenterKind::Oracle)]
        segmenter: SegmenterKind,
        /// Training steps of the segmentation network.
        #[arg(long, value_parser = at_least_one, default_value_t = RunOptions::default().seg_steps)]
        seg_steps: usize,
        /// Seed of the segmentation network's initial weights and image order (`run` uses the
        /// default): train with several to see its spread.
        #[arg(long, default_value_t = SegTrainConfig::lean().seed)]
        seg_seed: u64,
        /// What the network segmenter gives `train`'s fusion network (recorded in
        /// `segmenter.json`).
        #[arg(long, value_enum, default_value_t = RunOptions::default().image_features)]
        image_features: ImageFeatures,
        /// Noise of the oracle, in [0, 1].
        #[arg(long, value_parser = unit_interval, default_value_t = RunOptions::default().noise)]
        noise: f32,
        /// What the height crop (-3, 5) m measures heights from: `fixed` (the paper's, z in the
        /// LiDAR frame) or `terrain` (from the local ground); `train` uses the same.
        #[arg(long, value_enum, default_value_t = CropArg::Terrain)]
        height_crop: CropArg,
        /// Aggregate each scan at its start's pose, as the paper's method reads, instead of
        /// moving each return into the world at its own time within the sweep (the default:
        /// the SLAM poses of the frame and the next one interpolated, as a LiDAR-inertial
        /// front end deskews).
        #[arg(long)]
        no_deskew: bool,
        /// Let returns that the segmentation puts on the sky vote `void` (the sky's class in
        /// the ten), as the paper's method reads, instead of dropping their votes (the default:
        /// a return is a surface, so a sky label there is the segmentation's error).
        #[arg(long)]
        sky_as_void: bool,
        /// Frames before and after each reference frame whose scans vote, as `PAST,FUTURE`
        /// (the paper's: 50,100). `0,0` labels each frame from its own scan alone: the image
        /// projected through one scan, the reference a network's "scan's own cells" row can be
        /// held against. `run` and `train` use the paper's.
        #[arg(long, value_parser = pseudo::parse_window, default_value = "50,100")]
        window: (usize, usize),
    },
    /// Train the fusion network on the train_* recordings and their pseudo-labels (resumes
    /// from OUT/checkpoint when interrupted).
    Train {
        /// A `simulate` output folder (or a folder of .mcap files, a RELLIS-3D sequence folder
        /// or the dataset's root).
        recordings: PathBuf,
        /// The `pseudo-label` output folder (labels and the segmenter).
        #[arg(long)]
        labels: PathBuf,
        /// Output folder for the model.
        #[arg(long)]
        out: PathBuf,
        /// The network variant.
        #[arg(long, value_enum, default_value_t = VariantArg::Ufo)]
        variant: VariantArg,
        /// Plain cross-entropy instead of Eq. 5.
        #[arg(long)]
        plain_loss: bool,
        /// Optimiser steps (default: those of `run --protocol quick`, 8 epochs of 1,200 to 2,400
        /// frames; the paper preset without `--batch`: its 30 epochs of 8). Training stops
        /// earlier once the validation loss has flattened.
        #[arg(long, value_parser = at_least_one)]
        steps: Option<usize>,
        /// Frames per step (default 2; the paper preset without `--steps`: the paper's 8).
        #[arg(long, value_parser = at_least_one)]
        batch: Option<usize>,
        /// Class weights of the loss: each cell's term times (median frequency / frequency of
        /// its class)^POWER over the training pseudo-labels, in [0, 1] (default 0.5; the paper
        /// preset without `--steps` and `--batch`: 0, the paper's loss).
        #[arg(long, value_name = "POWER", value_parser = unit_interval)]
        class_weights: Option<f32>,
        /// Seed of the initial weights, the batch order and the augmentations.
        #[arg(long, default_value_t = bench::pipeline::methods::seed(0))]
        seed: u64,
        /// Use every n-th training frame.
        #[arg(long, value_parser = at_least_one, default_value_t = 1)]
        stride: usize,
    },
    /// Predict recordings with a trained model, from one scan and one image per frame, and
    /// score against the pseudo truth and the exact truth.
    Predict {
        /// A `simulate` output folder (or a folder of .mcap files, a RELLIS-3D sequence folder
        /// or the dataset's root).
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
        /// Which recordings.
        #[arg(long, value_enum, default_value_t = Split::Eval)]
        split: Split,
    },
    /// Train the variants (fusion on/off, Eq. 5 on/off, early fusion, without attention,
    /// without multi-scale) on the same pseudo-labels and print Tables II and III.
    Ablate {
        /// Scenario file; the embedded default when left out.
        scenario: Option<PathBuf>,
        /// Output folder; default `runs/NAME-ablate`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Network preset (BEV grid, voxels, channels); default: the scenario's `[pipeline] preset`.
        #[arg(long, value_enum)]
        preset: Option<PresetArg>,
        /// Train the variants on these recordings instead of simulating the scenario (as `run
        /// --recordings`: a `simulate` output, a folder of .mcap files, RELLIS-3D sequences).
        #[arg(long)]
        recordings: Option<PathBuf>,
        #[command(flatten)]
        options: RunOptions,
    },
    /// A grid of full runs over scenario fields and run options (SWEEP.toml; see
    /// `sweeps/ci.toml`): one table, a CSV, PNG plots and regression gates; finished
    /// cells are skipped on a re-run. `sweep FILE` runs every cell here; `sweep plan`,
    /// `sweep cell` and `sweep merge` hand the cells to Slurm or Kubernetes.
    Sweep(SweepArgs),
    /// Check a scenario file and print it fully resolved (every default filled in).
    Check {
        /// Scenario file.
        scenario: PathBuf,
    },
}

#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct SweepArgs {
    #[command(subcommand)]
    step: Option<SweepStep>,
    /// The sweep file (plan, run every cell here, merge).
    #[arg(required = true)]
    sweep: Option<PathBuf>,
    /// Output folder; default `runs/sweep-NAME`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Cells run at once (default: the file's `jobs`, else 1).
    #[arg(long, value_parser = at_least_one)]
    jobs: Option<usize>,
}

#[derive(Subcommand, Debug)]
enum SweepStep {
    /// Check every cell and write the plan folder: each cell's resolved scenario and options,
    /// `slurm.sbatch` (a job array over the cells) and `k8s-indexed-job.yaml` (an Indexed Job).
    Plan {
        /// The sweep file.
        sweep: PathBuf,
        /// Plan folder; default `runs/sweep-NAME`.
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        resources: sweep::scheduler::Resources,
    },
    /// Run one cell of a plan folder and write its `cells/ID/cell.json` (skipped when it
    /// exists; on failure `cells/ID/error.txt` and no `cell.json`).
    Cell {
        /// The plan folder.
        dir: PathBuf,
        /// The cell, from 0; default `$SLURM_ARRAY_TASK_ID`, else `$JOB_COMPLETION_INDEX`.
        #[arg(long)]
        index: Option<usize>,
    },
    /// Build `sweep.md`, `sweep.csv` and the plots from the finished cells of a plan folder and
    /// apply the gates; names every cell missing or failed.
    Merge {
        /// The plan folder.
        dir: PathBuf,
    },
}

fn sweep_command(args: SweepArgs) -> Result<()> {
    match args.step {
        None => {
            let Some(file) = args.sweep else {
                anyhow::bail!("sweep: give a sweep file, or one of the steps plan, cell, merge")
            };
            sweep::run(&file, args.out, args.jobs)
        }
        Some(SweepStep::Plan { sweep, out, resources }) => {
            let dir = out.unwrap_or_else(|| sweep::default_dir(&sweep));
            let plan = sweep::plan(&sweep, &dir, &resources)?;
            println!(
                "{} cells planned in {d}; run them with one of\n  sbatch {d}/slurm.sbatch\n  kubectl apply -f {d}/k8s-indexed-job.yaml\n  ufo-bench sweep cell {d} --index N   (N from 0 to {})\nthen: ufo-bench sweep merge {d}",
                plan.cells.len(),
                plan.cells.len().saturating_sub(1),
                d = dir.display()
            );
            Ok(())
        }
        Some(SweepStep::Cell { dir, index }) => {
            let plan = sweep::plan::Plan::load(&dir)?;
            let index = sweep::plan::cell_index(index, |v| std::env::var(v).ok())?;
            let cell = sweep::cell(&dir, &plan, index)?;
            println!(
                "cell {} (index {index}) finished: {}",
                cell.id,
                sweep::plan::cell_dir(&dir, &cell.id).join(sweep::plan::CELL).display()
            );
            Ok(())
        }
        Some(SweepStep::Merge { dir }) => sweep::merge(&dir),
    }
}

fn load(path: &Option<PathBuf>) -> Result<Scenario> {
    Ok(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::embedded_default(),
    })
}

/// The scenario with `--preset` applied (it is stored resolved beside the results); without
/// one, `--protocol full` raises a `ci` scenario to `lean`.
fn with_preset(mut scenario: Scenario, preset: Option<PresetArg>, options: &RunOptions) -> Scenario {
    if let Some(p) = preset {
        scenario.spec.pipeline.preset = p.into();
    } else if options.protocol == Protocol::Full && scenario.spec.pipeline.preset == PipelinePreset::Ci {
        scenario.spec.pipeline.preset = PipelinePreset::Lean;
    }
    scenario
}

/// `runs/NAME[/sub]` unless `--out` says otherwise.
fn out_or(out: Option<PathBuf>, scenario: &Scenario, sub: &str) -> PathBuf {
    out.unwrap_or_else(|| {
        let dir = PathBuf::from("runs").join(&scenario.name);
        if sub.is_empty() { dir } else { dir.join(sub) }
    })
}

fn train_command(recordings: &Path, labels: &Path, out: &Path, opt: train::TrainOptions, stride: usize) -> Result<()> {
    let seg = ImageSegmenter::load(labels)?;
    let (grid, frames, validation) = split::load_training(recordings, labels, &seg, stride)?;
    let s = train::train_on(&frames, &validation, &grid, &seg, out, &opt)?;
    let losses = &s.report.losses;
    println!(
        "trained {} on {} frames: {} steps in {:.0} s ({:.1} frames/s), loss {:.3} -> {:.3}; model in {}",
        opt.variant.name(),
        s.frames,
        s.report.steps,
        s.report.wall_s,
        s.report.frames_per_s,
        losses.first().copied().unwrap_or(f32::NAN),
        losses.last().copied().unwrap_or(f32::NAN),
        out.display()
    );
    Ok(())
}

fn predict_command(recordings: &Path, labels: &Path, model: &Path, out: &Path, which: Split) -> Result<()> {
    let seg = ImageSegmenter::load(labels)?;
    let net = train::load_model(model)?;
    let (grid, frames) = split::load_split(recordings, labels, &seg, which, 1)?;
    train::check_model_fits(&net.config, &grid, &seg, model, labels)?;
    let s = predict::predict_on(&frames, &grid, &net, net.config.variant.name(), out)?;
    let results = bench::report::foxglove::write_results(
        &out.join("results"),
        &grid,
        &frames,
        &[(net.config.variant.name(), &s.predictions)],
    )?;
    print!("{}", table::table_one(&s));
    for l in &s.latency {
        println!("{:>16}: median {:.1} ms, p99 {:.1} ms", l.stage, l.median_ms, l.p99_ms);
    }
    println!("predictions and predict.json in {}", out.display());
    for r in results {
        println!("for Foxglove (open beside the recording): {}", r.display());
    }
    Ok(())
}

fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::Run {
            scenario,
            out,
            preset,
            recordings,
            options,
        } => {
            let scenario = with_preset(load(&scenario)?, preset, &options);
            run::run_on(&scenario, &out_or(out, &scenario, ""), &options, recordings.as_deref())?;
        }
        Command::Ablate {
            scenario,
            out,
            preset,
            recordings,
            options,
        } => {
            let scenario = with_preset(load(&scenario)?, preset, &options);
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-ablate", scenario.name)));
            let md = ablate::run(&scenario, &out, &options, recordings.as_deref())?;
            println!("{md}");
            println!("ablation.md and ablation.json in {}", out.display());
        }
        Command::Sweep(args) => sweep_command(args)?,
        Command::World {
            scenario,
            out,
            mesh,
            mesh_time_s,
            mesh_tolerance_m,
        } => {
            let scenario = load(&scenario)?;
            let out = out_or(out, &scenario, "world");
            let (world, summary) = inspect::world::run(&scenario, &out)?;
            console::print_world(&summary, &out);
            if let Some(path) = mesh {
                let faces = inspect::world::save_mesh(&scenario, &world, &path, mesh_time_s, mesh_tolerance_m)?;
                println!(
                    "mesh: {faces} faces (curved primitives within {} mm) in {}",
                    mesh_tolerance_m * 1e3,
                    path.display()
                );
            }
        }
        Command::Scan {
            scenario,
            out,
            at_m,
            rays,
            hits,
        } => {
            let scenario = load(&scenario)?;
            let out = out_or(out, &scenario, "scan");
            let export = inspect::scan::Export { rays, hits };
            let summary = inspect::scan::run(&scenario, &out, at_m, &export)?;
            console::print_scan(&summary, &out);
        }
        Command::Simulate { scenario, out, rellis } => {
            let scenario = load(&scenario)?;
            let out = out_or(out, &scenario, "");
            let summary = simulate::run(&scenario, &out, rellis)?;
            console::print_simulate(&summary, &out);
        }
        Command::PseudoLabel {
            recordings,
            out,
            segmenter,
            noise,
            seg_steps,
            seg_seed,
            image_features,
            height_crop,
            no_deskew,
            sky_as_void,
            window,
        } => {
            let seg = ImageSegmenter::build(segmenter, noise, seg_steps, seg_seed, image_features, &recordings, &out)?;
            let reading = pseudo::Reading {
                deskew: !no_deskew,
                skip_sky: !sky_as_void,
                window,
            };
            let results = pseudo::run(&recordings, &out, &seg, None, height_crop.into(), reading)?;
            console::print_audit(&results, &out);
        }
        Command::Train {
            recordings,
            labels,
            out,
            variant,
            plain_loss,
            steps,
            batch,
            class_weights,
            seed,
            stride,
        } => {
            let opt = train::TrainOptions {
                variant: variant.into(),
                uncertainty_weighted: !plain_loss,
                steps,
                batch,
                class_weights,
                seed,
                crop: pseudo::height_crop(&labels)?,
            };
            train_command(&recordings, &labels, &out, opt, stride)?;
        }
        Command::Predict {
            recordings,
            labels,
            model,
            out,
            split,
        } => predict_command(&recordings, &labels, &model, &out, split)?,
        Command::Check { scenario } => {
            let scenario = Scenario::load(&scenario)?;
            print!("{}", scenario.to_toml());
        }
    }
    Ok(())
}

#[global_allocator]
static ALLOCATOR: bench::allocator::MiMalloc = bench::allocator::MiMalloc;

fn main() -> ExitCode {
    bench::allocator::tune();
    bench::headless::quiet_vulkan_device_select();
    let cli = Cli::parse();
    // No subcommand: the whole job on the embedded default scenario.
    let command = cli.command.unwrap_or(Command::Run {
        scenario: None,
        out: None,
        preset: None,
        recordings: None,
        options: RunOptions::default(),
    });
    match dispatch(command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
