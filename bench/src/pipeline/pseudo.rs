//! Pseudo-labels of recordings (Eq. 1-4): segment, project, aggregate; their files, PNGs and
//! the audit against the exact aggregated truth and the exact world truth.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use parry3d::math::{Pose, Vector};
use rayon::prelude::*;
use serde::Serialize;
use sim::scenario::spec::HeightCrop;
use sim::{BevGrid, UNKNOWN_LABEL};
use ufo::crop::Heights;
use ufo::pseudo::aggregate::{
    LabelledPoints, PseudoConfig, SweepMotion, aggregate_all, label_points_deskewed, label_points_exact_deskewed,
};
use ufo::pseudo::audit::{Audit, AuditReport};

use crate::pipeline::recordings::recordings;
use crate::pipeline::segmenter::ImageSegmenter;
use crate::report::{plot, png};

/// The audit of one sequence's pseudo-labels.
#[derive(Debug, Serialize)]
pub struct SequenceAudit {
    pub sequence: String,
    pub frames: usize,
    pub reference_frames_per_s: f64,
    /// The paper's pseudo-labels against the exact aggregated and the exact world truth.
    pub audit: AuditReport,
    /// The same with only the points the depth image shows unoccluded (what a simulator can
    /// do and a real camera cannot): the difference is the cost of occlusion to the paper's
    /// projection.
    pub visible_only: AuditReport,
    /// What the height crop drops of each frame's returns that the camera sees inside the
    /// BEV crop.
    pub height_crop: CropStats,
}

/// Share of a frame's in-view returns inside the BEV crop (x, y) that the height crop drops,
/// for the paper's fixed crop and for the terrain crop (each frame's heights from its own scan,
/// as the voxeliser takes them).
#[derive(Debug, Serialize)]
pub struct CropStats {
    pub z_range_m: (f32, f32),
    /// The crop of these pseudo-labels.
    pub crop: HeightCrop,
    pub fixed: CropShare,
    pub terrain: CropShare,
}

/// Shares of the in-view returns below the crop's floor (what the crop should not drop: the
/// ground and what stands on it) and above its top (beyond the vehicle's reach).
#[derive(Debug, Serialize)]
pub struct CropShare {
    pub mean_below: f64,
    pub max_below: f64,
    pub mean_above: f64,
    pub below_per_frame: Vec<f32>,
    pub above_per_frame: Vec<f32>,
}

impl CropShare {
    fn of(below: Vec<f32>, above: Vec<f32>) -> CropShare {
        let n = below.len().max(1) as f64;
        CropShare {
            mean_below: below.iter().map(|&v| v as f64).sum::<f64>() / n,
            max_below: below.iter().fold(0.0f32, |m, &v| m.max(v)) as f64,
            mean_above: above.iter().map(|&v| v as f64).sum::<f64>() / n,
            below_per_frame: below,
            above_per_frame: above,
        }
    }
}

impl CropStats {
    fn of(frames: &[sim::Frame], cfg: &PseudoConfig) -> CropStats {
        let g = &cfg.grid;
        let (lo, hi) = cfg.z_range_m;
        let shares: Vec<[f32; 4]> = frames
            .par_iter()
            .map(|f| {
                let points: Vec<[f32; 3]> = f.scan.return_positions().collect();
                let terrain = Heights::of_points(HeightCrop::Terrain, g, &points);
                let (mut seen, mut counts) = (0usize, [0usize; 4]);
                for p in &points {
                    let inside = p[0] >= g.x_min_m && p[0] < g.x_max_m && p[1] >= g.y_min_m && p[1] < g.y_max_m;
                    if inside && f.camera.project(Vector::new(p[0], p[1], p[2])).is_some() {
                        seen += 1;
                        let t = terrain.height(*p);
                        counts[0] += (p[2] < lo) as usize;
                        counts[1] += (p[2] > hi) as usize;
                        counts[2] += (t < lo) as usize;
                        counts[3] += (t > hi) as usize;
                    }
                }
                counts.map(|c| c as f32 / seen.max(1) as f32)
            })
            .collect();
        let column = |k: usize| shares.iter().map(|s| s[k]).collect::<Vec<f32>>();
        CropStats {
            z_range_m: cfg.z_range_m,
            crop: cfg.crop,
            fixed: CropShare::of(column(0), column(1)),
            terrain: CropShare::of(column(2), column(3)),
        }
    }
}

/// The height crop a `pseudo-label` folder was made with (`pseudo.json`; folders written
/// before it: the paper's fixed crop).
pub fn height_crop(labels: &Path) -> Result<HeightCrop> {
    setting(labels, "height_crop", "\"fixed\" or \"terrain\"", HeightCrop::Fixed)
}

/// Whether a `pseudo-label` folder's returns were deskewed (`pseudo.json`; folders written
/// before the field: not); the network's input follows it.
pub fn deskew(labels: &Path) -> Result<bool> {
    setting(labels, "deskew", "true or false", false)
}

/// A field of `labels/pseudo.json`; `absent` where the file or the field is missing.
fn setting<T: serde::de::DeserializeOwned>(labels: &Path, name: &str, expected: &str, absent: T) -> Result<T> {
    let path = labels.join("pseudo.json");
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let v: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
            let Some(field) = v.get(name).cloned() else {
                return Ok(absent);
            };
            serde_json::from_value(field.clone())
                .with_context(|| format!("{}: field `{name}` = {field}: expected {expected}", path.display()))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(absent),
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}

/// The file of a sequence's folder that holds the image projected through each frame's own
/// scan ([`PseudoConfig::single_scan`]): the reference without a network of `run`'s report.
pub const PROJECTION_FILE: &str = "projection.safetensors";

/// One frame's returns with their votes: with the segmentation (as the window reads them),
/// only the unoccluded ones, with their exact classes, and with the segmentation as the
/// frame's own scan reads them for the projection.
struct Labelled {
    points: LabelledPoints,
    visible: Option<LabelledPoints>,
    exact: LabelledPoints,
    own: LabelledPoints,
}

/// How the returns are read before they vote, beyond the paper's method (both on in `run`,
/// `pseudo-label --no-deskew --sky-as-void` for the paper's reading), and the window of scans
/// that vote.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    /// Each return moved into the world at its own time ([`SweepMotion`]).
    pub deskew: bool,
    /// Returns the segmentation puts on the sky cast no vote ([`PseudoConfig::skip_sky`]).
    pub skip_sky: bool,
    /// Frames before and after the reference aggregated: the paper's 50 and 100 in `run`;
    /// `(0, 0)` labels each frame from its own scan alone (the image projected through one
    /// scan: what a frame tells without a window).
    pub window: (usize, usize),
}

impl Reading {
    /// What `run` reads with.
    pub const RUN: Reading = Reading {
        deskew: true,
        skip_sky: true,
        window: PAPER_WINDOW,
    };
}

/// The paper's window: 50 frames before the reference, 100 after.
pub const PAPER_WINDOW: (usize, usize) = (50, 100);

/// Parses `PAST,FUTURE` (frames before and after the reference), each at most 10,000.
pub fn parse_window(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("`{s}` is not PAST,FUTURE (two counts of frames, such as 50,100)");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let count = |t: &str| -> Result<usize, String> {
        match t.trim().parse::<usize>() {
            Ok(v) if v <= 10_000 => Ok(v),
            Ok(v) => Err(format!("{v} frames is above 10000 in `{s}`")),
            Err(_) => Err(bad()),
        }
    };
    Ok((count(a)?, count(b)?))
}

pub fn run(
    input: &Path,
    out: &Path,
    segmenter: &ImageSegmenter,
    grid: Option<BevGrid>,
    crop: HeightCrop,
    reading: Reading,
) -> Result<Vec<SequenceAudit>> {
    let Reading {
        deskew,
        skip_sky,
        window: (past, future),
    } = reading;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    segmenter.save(out)?;
    png::write_atomic(
        &out.join("pseudo.json"),
        &serde_json::to_string_pretty(&serde_json::json!({
            "height_crop": crop,
            "deskew": deskew,
            "skip_sky": skip_sky,
            "window": { "past": past, "future": future },
        }))?,
    )?;
    let mut results = Vec::new();
    for file in recordings(input)? {
        let name = file.name.clone();
        eprintln!("reading {}...", file.path.display());
        let frames = file.read()?;
        anyhow::ensure!(!frames.is_empty(), "{}: no frames", file.path.display());
        let grid = grid
            .or_else(|| frames[0].bev_truth.as_ref().map(|t| t.grid))
            .unwrap_or(BevGrid::paper_crop(0.2));
        let cfg = PseudoConfig::paper(grid)
            .with_window(past, future)
            .with_crop(crop)
            .with_deskew(deskew)
            .with_sky_skipped(skip_sky);
        let bar = ProgressBar::new(frames.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{msg:>10} segment+project [{bar:30}] {pos}/{len} {per_sec} ETA {eta}")
                .expect("template"),
        );
        bar.set_message(name.clone());
        let visible_cfg = cfg.with_visibility_filter();
        let has_depth = frames.iter().all(|f| !f.image.depth_m.is_empty());
        // Frames in parallel (each one's labels are a function of the frame alone).
        let labelled: Vec<Labelled> = frames
            .par_iter()
            .enumerate()
            .map(|(k, f)| {
                let seg = segmenter.segment(f);
                let motion = cfg.deskew.then(|| SweepMotion::of(&frames, k)).flatten();
                let m = motion.as_ref();
                // The projection reads the scan as the network does: deskewed by the motion
                // up to the frame (not by the next frame's pose), placed in the world.
                let past = cfg.deskew.then(|| SweepMotion::past_in_world(&frames, k)).flatten();
                let labelled = Labelled {
                    points: label_points_deskewed(f, m, &cfg, &seg),
                    visible: has_depth.then(|| label_points_deskewed(f, m, &visible_cfg, &seg)),
                    exact: label_points_exact_deskewed(f, m, &cfg),
                    own: label_points_deskewed(f, past.as_ref(), &cfg, &seg),
                };
                bar.inc(1);
                labelled
            })
            .collect();
        bar.finish_and_clear();
        let mut points: Vec<LabelledPoints> = Vec::with_capacity(frames.len());
        let mut visible_points: Vec<LabelledPoints> = Vec::with_capacity(frames.len());
        let mut exact_points: Vec<LabelledPoints> = Vec::with_capacity(frames.len());
        let mut own_points: Vec<LabelledPoints> = Vec::with_capacity(frames.len());
        for l in labelled {
            points.push(l.points);
            visible_points.extend(l.visible);
            exact_points.push(l.exact);
            own_points.push(l.own);
        }
        let poses: Vec<Pose> = frames.iter().map(|f| f.slam_world_from_lidar).collect();
        let start = Instant::now();
        let pseudo = aggregate_all(&cfg, &points, &poses);
        let rate = frames.len() as f64 / start.elapsed().as_secs_f64().max(1e-9);
        let projection = aggregate_all(&cfg.single_scan(), &own_points, &poses);
        drop(own_points);
        let exact = aggregate_all(&cfg, &exact_points, &poses);
        let visible = if has_depth {
            aggregate_all(&visible_cfg, &visible_points, &poses)
        } else {
            Vec::new()
        };
        let mut audit = Audit::default();
        let mut visible_audit = Audit::default();
        let seq_dir = out.join(&name);
        std::fs::create_dir_all(&seq_dir)?;
        ufo::pseudo::labels::save(&seq_dir.join("labels.safetensors"), &grid, &pseudo)?;
        ufo::pseudo::labels::save(&seq_dir.join(PROJECTION_FILE), &grid, &projection)?;
        // Point labels (the simulator's, or a dataset's annotations) give the exact aggregated truth.
        let annotated = frames
            .iter()
            .any(|f| f.scan.returns().any(|p| p.class != UNKNOWN_LABEL));
        if annotated {
            ufo::pseudo::labels::save(&seq_dir.join("exact.safetensors"), &grid, &exact)?;
        }
        for (k, f) in frames.iter().enumerate() {
            let Some(truth) = &f.bev_truth else {
                // Recorded data: the annotations' aggregation is the only truth.
                if annotated {
                    audit.add_without_world(&pseudo[k], &exact[k]);
                }
                continue;
            };
            anyhow::ensure!(
                truth.grid == grid,
                "{}: frame {k}: the recorded truth grid differs from the pseudo-label grid",
                file.path.display()
            );
            audit.add(&pseudo[k], &exact[k], &truth.labels);
            if let Some(v) = visible.get(k) {
                visible_audit.add(v, &exact[k], &truth.labels);
            }
            if k % 25 == 0 {
                // Pseudo-label, uncertainty, exact truth, error map, side by side.
                let p = &pseudo[k];
                let u = png::bev_map(&grid, |i| {
                    if p.labels[i] == UNKNOWN_LABEL {
                        [255, 255, 255]
                    } else {
                        png::turbo(p.uncertainty[i])
                    }
                });
                let side = png::side_by_side(&[
                    png::bev_classes(&grid, &p.labels),
                    u,
                    png::bev_classes(&grid, &truth.labels),
                    png::bev_errors(&grid, &p.labels, &truth.labels),
                ]);
                let title = "pseudo-label | uncertainty (blue 0 .. red 1) | exact world truth | error (green ok, red wrong); forward up";
                png::save_atomic(
                    &png::with_legend(&side, &png::class_legend(), title),
                    &seq_dir.join(format!("frame_{k:06}.png")),
                )?;
            }
        }
        let report = audit.report();
        png::save_atomic(&plot::reliability_plot(&report), &seq_dir.join("reliability.png"))?;
        results.push(SequenceAudit {
            sequence: name,
            frames: frames.len(),
            reference_frames_per_s: rate,
            audit: report,
            visible_only: visible_audit.report(),
            height_crop: CropStats::of(&frames, &cfg),
        });
    }
    png::write_atomic(&out.join("audit.json"), &serde_json::to_string_pretty(&results)?)?;
    Ok(results)
}
