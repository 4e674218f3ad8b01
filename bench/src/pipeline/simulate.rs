//! Simulation: every sequence of a scenario, recorded as MCAP (and optionally in the
//! RELLIS-3D layout), with a progress bar and a summary.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use sim::drive::{Drive, Route, routes};
use sim::record::mcap::Recorder;
use sim::scenario::{EvalWorld, ScenarioSpec, WorldSpec};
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
    /// The seed of the world it drove in.
    pub world_seed: u64,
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
    let plan = plan(spec);
    let total: usize = plan.iter().map(|s| s.frames).sum();
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} frames, {per_sec}, ETA {eta}")
            .expect("template")
            .progress_chars("=> "),
    );
    let sense_start = Instant::now();
    let mut world_s = 0.0;
    let mut adapter = None;
    let mut sequences = Vec::new();
    let mut times = StageTimes::default();
    let indexed: Vec<(usize, &SequencePlan)> = plan.iter().enumerate().collect();
    // One world in memory at a time: the plan's sequences come in blocks of one world.
    for block in indexed.chunk_by(|a, b| a.1.world == b.1.world) {
        let world_plan = &block[0].1.world;
        let start = Instant::now();
        bar.suspend(|| eprintln!("generating {} (seed {})...", world_plan.name, world_plan.spec.seed));
        let world = World::generate(&world_plan.spec);
        world_s += start.elapsed().as_secs_f64();
        let mut simulator = Simulator::new(&world, spec)?;
        adapter.get_or_insert_with(|| simulator.adapter_name().to_string());
        for &(seq_index, s) in block {
            bar.set_message(s.name.clone());
            let mut drive = simulator.drive(s.route, seq_index as u64);
            // The first frames only (a shorter validation drive): the physics and the poses of
            // the frames kept are those of the whole drive's.
            drive.frames.truncate(s.frames);
            let path = seq_dir.join(format!("{}.mcap", s.name));
            let frames = record(
                &mut simulator,
                &drive,
                seq_index as u64,
                &path,
                rellis,
                &bar,
                &mut times,
            )?;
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
                world_seed: world_plan.spec.seed,
            });
        }
    }
    bar.finish_and_clear();
    let sensing_s = sense_start.elapsed().as_secs_f64();
    let summary = SimulateSummary {
        scenario: scenario.name.clone(),
        adapter: adapter.unwrap_or_default(),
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

/// A world some sequences drive in.
#[derive(Clone, Debug, PartialEq)]
struct WorldPlan {
    /// What the progress line calls it.
    name: String,
    spec: WorldSpec,
}

/// One sequence to drive and record.
#[derive(Debug)]
struct SequencePlan {
    name: String,
    role: &'static str,
    route: Route,
    world: WorldPlan,
    /// Frames to record: the first of the drive's.
    frames: usize,
}

/// The sequences of a split, in blocks of one world: `train_NN` driven forward, each training
/// world's block from start points spread over its own loop (`ScenarioSpec::train_world_of`),
/// then `eval_NN` the other way round, in the unseen evaluation world or in the first training
/// world, then `val_NN` forward in the validation world. With one training world, the routes of
/// `sim::drive::routes(train, eval)`; the validation sequences come last, so that the training
/// and evaluation recordings are the same with or without them (a sequence's index seeds its
/// sensor noise).
fn plan(spec: &ScenarioSpec) -> Vec<SequencePlan> {
    let split = &spec.split;
    let seeds = spec.train_world_seeds();
    let world = |k: usize| WorldPlan {
        name: if seeds.len() == 1 {
            "the training world".to_string()
        } else {
            format!("training world {} of {}", k + 1, seeds.len())
        },
        spec: spec.train_world_spec(seeds[k]),
    };
    let mut out = Vec::new();
    for w in 0..seeds.len() {
        let block: Vec<u32> = (0..split.train_sequences)
            .filter(|&k| spec.train_world_of(k) == w)
            .collect();
        let (routes, _) = routes(block.len() as u32, 0);
        for (&k, route) in block.iter().zip(routes) {
            out.push(SequencePlan {
                name: format!("train_{k:02}"),
                role: "train",
                route,
                world: world(w),
                frames: spec.drive.frames as usize,
            });
        }
    }
    let eval_world = match split.eval_world {
        EvalWorld::Unseen => WorldPlan {
            name: "the unseen evaluation world".into(),
            spec: spec.eval_world_spec(),
        },
        EvalWorld::Reversed => world(0),
    };
    let (_, eval) = routes(0, split.eval_sequences);
    for (k, route) in eval.into_iter().enumerate() {
        out.push(SequencePlan {
            name: format!("eval_{k:02}"),
            role: "eval",
            route,
            world: eval_world.clone(),
            frames: spec.drive.frames as usize,
        });
    }
    let validation_world = WorldPlan {
        name: "the validation world".into(),
        spec: spec.validation_world_spec(),
    };
    let (validation, _) = routes(split.validation_sequences, 0);
    for (k, route) in validation.into_iter().enumerate() {
        out.push(SequencePlan {
            name: format!("val_{k:02}"),
            role: "validation",
            route,
            world: validation_world.clone(),
            frames: split.validation_frames.unwrap_or(spec.drive.frames) as usize,
        });
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;
    use sim::Scenario;

    fn summary(plan: &[SequencePlan]) -> Vec<(String, u64, f32, bool)> {
        plan.iter()
            .map(|s| {
                (
                    s.name.clone(),
                    s.world.spec.seed,
                    s.route.start_fraction,
                    s.route.reversed,
                )
            })
            .collect()
    }

    #[test]
    fn one_training_world_keeps_the_routes_of_before() {
        let spec = Scenario::embedded_default().spec;
        let plan = plan(&spec);
        let (train, eval) = routes(spec.split.train_sequences, spec.split.eval_sequences);
        let expected: Vec<(String, u64, f32, bool)> = train
            .iter()
            .enumerate()
            .map(|(k, r)| (format!("train_{k:02}"), spec.world.seed, r.start_fraction, r.reversed))
            .chain(eval.iter().enumerate().map(|(k, r)| {
                (
                    format!("eval_{k:02}"),
                    spec.world.seed + 1,
                    r.start_fraction,
                    r.reversed,
                )
            }))
            // The default scenario's validation drives, last, in world seed + 2.
            .chain([
                ("val_00".to_string(), spec.world.seed + 2, 0.0, false),
                ("val_01".to_string(), spec.world.seed + 2, 0.5, false),
            ])
            .collect();
        assert_eq!(summary(&plan), expected);
    }

    #[test]
    fn training_worlds_get_blocks_of_sequences_over_their_own_loops() {
        let scenario = Scenario::from_toml_str(
            "[world]\nseed = 3\n[split]\ntrain_sequences = 4\ntrain_worlds = 2\neval_sequences = 1\n",
            "w.toml",
            "w",
        )
        .expect("valid");
        let s = |name: &str, seed, start, reversed| (name.to_string(), seed, start, reversed);
        assert_eq!(
            summary(&plan(&scenario.spec)),
            vec![
                s("train_00", 3, 0.0, false),
                s("train_01", 3, 0.5, false),
                s("train_02", 5, 0.0, false),
                s("train_03", 5, 0.5, false),
                s("eval_00", 4, 0.5, true),
            ]
        );
    }

    #[test]
    fn validation_sequences_come_last_in_a_world_of_their_own() {
        let spec = |validation: u32| {
            Scenario::from_toml_str(
                &format!("[world]\nseed = 3\n[split]\ntrain_sequences = 2\nvalidation_sequences = {validation}\n"),
                "v.toml",
                "v",
            )
            .expect("valid")
            .spec
        };
        let s = |name: &str, seed, start, reversed| (name.to_string(), seed, start, reversed);
        let without = summary(&plan(&spec(0)));
        let with = summary(&plan(&spec(2)));
        // The training and evaluation sequences are those of a plan without validation.
        assert_eq!(with[..without.len()], without[..]);
        assert_eq!(
            with[without.len()..],
            [s("val_00", 5, 0.0, false), s("val_01", 5, 0.5, false)]
        );
    }
}
