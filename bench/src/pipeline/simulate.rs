//! Simulation: every sequence of a scenario, recorded as MCAP (and optionally in the
//! RELLIS-3D layout), with a progress bar and a summary.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use sim::drive::{Drive, Route, routes};
use sim::record::mcap::Recorder;
use sim::scenario::EvalWorld;
use sim::simulate::Simulator;
use sim::{Scenario, World};

use crate::report::{Latency, latency, png};

/// One sequence's summary.
#[derive(Debug, Serialize)]
pub struct SequenceSummary {
    pub name: String,
    pub role: String,
    pub frames: usize,
    pub path_length_m: f32,
    pub max_path_error_m: f32,
    pub min_wheels_in_contact: usize,
    pub recording: String,
}

/// The run's summary (also `simulate.json`).
#[derive(Debug, Serialize)]
pub struct SimulateSummary {
    pub scenario: String,
    pub adapter: String,
    pub sequences: Vec<SequenceSummary>,
    pub frames: usize,
    pub sensing_s: f64,
    pub frames_per_s: f64,
    pub world_s: f64,
    /// Per frame: LiDAR scan, camera render, exact BEV truth.
    pub latency: Vec<Latency>,
}

pub fn run(scenario: &Scenario, out: &Path, rellis: bool) -> Result<SimulateSummary> {
    let spec = &scenario.spec;
    let seq_dir = out.join("sequences");
    std::fs::create_dir_all(&seq_dir).with_context(|| format!("creating {}", seq_dir.display()))?;
    png::write_atomic(&out.join("scenario.toml"), &scenario.to_toml())?;
    let start = Instant::now();
    eprintln!("generating world of scenario '{}'...", scenario.name);
    let world = World::generate(&spec.world);
    // The evaluation sequences' own world, unless they drive the training world reversed.
    let eval_world = match spec.split.eval_world {
        EvalWorld::Unseen => {
            eprintln!(
                "generating the unseen evaluation world (seed {})...",
                spec.eval_world_spec().seed
            );
            Some(World::generate(&spec.eval_world_spec()))
        }
        EvalWorld::Reversed => None,
    };
    let world_s = start.elapsed().as_secs_f64();
    let mut sim = Simulator::new(&world, spec)?;
    let mut eval_sim = match &eval_world {
        Some(w) => Some(Simulator::new(w, spec)?),
        None => None,
    };
    let plan = plan(spec.split.train_sequences, spec.split.eval_sequences);
    let total = plan.len() * spec.drive.frames as usize;
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} frames, {per_sec}, ETA {eta}")
            .expect("template")
            .progress_chars("=> "),
    );
    let sense_start = Instant::now();
    let mut sequences = Vec::new();
    let mut times = StageTimes::default();
    for (seq_index, s) in plan.iter().enumerate() {
        bar.set_message(s.name.clone());
        let simulator = match (s.role, eval_sim.as_mut()) {
            ("eval", Some(e)) => e,
            _ => &mut sim,
        };
        let drive = simulator.drive(s.route, seq_index as u64);
        let path = seq_dir.join(format!("{}.mcap", s.name));
        let frames = record(simulator, &drive, seq_index as u64, &path, rellis, &bar, &mut times)?;
        if rellis {
            // JPEG camera frames, as the dataset distributes them.
            let dir = out.join("rellis").join(&s.name);
            sim::record::rellis::export(&dir, &frames, sim::record::rellis::CameraFormat::Jpeg)?;
        }
        let length = drive
            .frames
            .windows(2)
            .map(|w| (w[1].exact_world_from_lidar.translation - w[0].exact_world_from_lidar.translation).length())
            .sum();
        sequences.push(SequenceSummary {
            name: s.name.clone(),
            role: s.role.to_string(),
            frames: drive.frames.len(),
            path_length_m: length,
            max_path_error_m: drive.max_path_error_m,
            min_wheels_in_contact: drive.min_wheels_in_contact,
            recording: path.display().to_string(),
        });
    }
    bar.finish_and_clear();
    let sensing_s = sense_start.elapsed().as_secs_f64();
    let summary = SimulateSummary {
        scenario: scenario.name.clone(),
        adapter: sim.adapter_name().to_string(),
        sequences,
        frames: total,
        sensing_s,
        frames_per_s: total as f64 / sensing_s.max(1e-9),
        world_s,
        latency: vec![
            latency("LiDAR scan", times.lidar_ms),
            latency("camera render", times.camera_ms),
            latency("BEV truth", times.truth_ms),
        ],
    };
    png::write_atomic(&out.join("simulate.json"), &serde_json::to_string_pretty(&summary)?)?;
    Ok(summary)
}

/// One sequence to drive and record.
struct SequencePlan {
    name: String,
    role: &'static str,
    route: Route,
}

/// The sequences of a split: `train_NN` driven forward, `eval_NN` the other way round.
fn plan(train: u32, eval: u32) -> Vec<SequencePlan> {
    let (train, eval) = routes(train, eval);
    let seq = |role: &'static str| {
        move |(k, route): (usize, &Route)| SequencePlan {
            name: format!("{role}_{k:02}"),
            role,
            route: *route,
        }
    };
    train
        .iter()
        .enumerate()
        .map(seq("train"))
        .chain(eval.iter().enumerate().map(seq("eval")))
        .collect()
}

/// Per-frame times of the simulator's stages, milliseconds.
#[derive(Default)]
struct StageTimes {
    lidar_ms: Vec<f64>,
    camera_ms: Vec<f64>,
    truth_ms: Vec<f64>,
}

/// Senses every frame of a drive and records it to `path`. Recording (protobuf encoding, zstd)
/// runs on its own thread, one frame behind sensing; on an error the temporary file is removed
/// and nothing is renamed into place. Returns the frames when `keep` (for the RELLIS export).
fn record(
    sim: &mut Simulator,
    drive: &Drive,
    sequence: u64,
    path: &Path,
    keep: bool,
    bar: &ProgressBar,
    times: &mut StageTimes,
) -> Result<Vec<sim::Frame>> {
    let base_from_lidar = sim.lidar.base_from_lidar;
    std::thread::scope(|scope| -> Result<Vec<sim::Frame>> {
        // `None` aborts the recording.
        let (tx, rx) = std::sync::mpsc::sync_channel::<Option<sim::Frame>>(2);
        let writer = scope.spawn(|| -> Result<Vec<sim::Frame>> {
            let mut recorder = Recorder::create(path)?;
            let mut kept = Vec::new();
            for frame in rx {
                let Some(frame) = frame else {
                    recorder.abandon();
                    anyhow::bail!("recording of {} abandoned", path.display());
                };
                recorder.write(&frame, &base_from_lidar)?;
                if keep {
                    kept.push(frame);
                }
            }
            recorder.finish()?;
            Ok(kept)
        });
        for i in 0..drive.frames.len() {
            let frame = match sim.frame(drive, i, sequence) {
                Ok(frame) => frame,
                Err(e) => {
                    let _ = tx.send(None);
                    return Err(e.into());
                }
            };
            let [lidar, camera, truth] = sim.last_times_ms;
            times.lidar_ms.push(lidar);
            times.camera_ms.push(camera);
            times.truth_ms.push(truth);
            if tx.send(Some(frame)).is_err() {
                break; // the writer failed: its error is reported below
            }
            bar.inc(1);
        }
        drop(tx);
        writer
            .join()
            .map_err(|_| anyhow::anyhow!("the recording thread panicked"))?
    })
}
