//! Image-guided pseudo-labels with uncertainty, exactly as section III-A of the paper:
//! LiDAR points of frames t-50 .. t+100 labelled by projecting them into their own frame's
//! segmentation (Eq. 1, I = K T P), moved into frame t with the SLAM poses, rasterised into the
//! BEV grid by x, y; class scores c = mean of one-hot votes (Eq. 2), label = argmax (Eq. 3),
//! uncertainty = normalised entropy with eps = 1e-6 (Eq. 4); cells with no point are unknown.
//! Dynamic-class points only come from the reference scan and the scans next to it, and weigh
//! more in the argmax (the paper: "given higher weight during the argmax operation"); the
//! class scores and the entropy count every vote once.
//!
//! Efficiency: each frame's points are projected and labelled once, and kept in world
//! coordinates (a per-sequence labelled map); a reference frame then only transforms and bins
//! the points of its window. `aggregate_naive` re-projects every frame of the window for every
//! reference frame, as the method reads; a test proves both give the same labels.

use parry3d::math::{Mat3, Pose, Vector};
use rayon::prelude::*;
use sim::{BevGrid, Class, Frame, SKY_LABEL, UNKNOWN_LABEL, sky_as_void};

use crate::crop::{GroundBuilder, HeightCrop};

/// Aggregation settings; the paper's are the defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PseudoConfig {
    /// Frames before the reference aggregated. Paper: 50.
    pub past: usize,
    /// Frames after the reference aggregated. Paper: 100.
    pub future: usize,
    /// Dynamic-class votes come from frames within this many of the reference. Paper: the
    /// reference scan and the scans around it (1: three scans).
    pub dynamic_half_window: usize,
    /// Weight of the dynamic class's votes in the argmax (Eq. 3) only; the scores (Eq. 2) and
    /// the entropy (Eq. 4) count every vote once.
    pub dynamic_weight: u16,
    /// The BEV grid (LiDAR frame of the reference).
    pub grid: BevGrid,
    /// Height crop in the reference LiDAR frame, metres. Paper: (-3, 5).
    pub z_range_m: (f32, f32),
    /// What the crop's heights are measured from (the paper's: z in the LiDAR frame; with
    /// `Terrain`, from the local ground of the window's points).
    pub crop: HeightCrop,
    /// A point counts as seen by the camera when the depth image agrees within this share of
    /// its depth (plus 5 cm); `None` keeps every point that projects into the image, as the
    /// paper does (a real camera gives no depth image).
    pub visibility_tolerance: Option<f32>,
    /// Move each return into the world at its own time within the sweep ([`SweepMotion`]);
    /// the paper's: off (each scan at its start's pose). Read by the callers of
    /// [`label_points_deskewed`], which are given the motion.
    pub deskew: bool,
    /// Returns that the segmentation puts on the sky ([`SKY_LABEL`]) cast no vote: a return
    /// is a surface, so such a label is the segmentation's error or the camera's edge. The
    /// paper's: off (they vote `void`, the sky's class in the ten).
    pub skip_sky: bool,
}

impl PseudoConfig {
    /// The paper's: windows of 50 and 100 frames, the height crop (-3, 5) m, every point that
    /// projects into the image labelled (occluded ones too).
    pub fn paper(grid: BevGrid) -> PseudoConfig {
        PseudoConfig {
            past: 50,
            future: 100,
            dynamic_half_window: 1,
            dynamic_weight: 3,
            grid,
            z_range_m: (-3.0, 5.0),
            crop: HeightCrop::Fixed,
            visibility_tolerance: None,
            deskew: false,
            skip_sky: false,
        }
    }

    /// The same with each return moved into the world at its own time ([`SweepMotion`]).
    pub fn with_deskew(self, deskew: bool) -> PseudoConfig {
        PseudoConfig { deskew, ..self }
    }

    /// The same with the sky's votes dropped or not ([`PseudoConfig::skip_sky`]).
    pub fn with_sky_skipped(self, skip_sky: bool) -> PseudoConfig {
        PseudoConfig { skip_sky, ..self }
    }

    /// The same with `past` frames before the reference and `future` after it voting.
    pub fn with_window(self, past: usize, future: usize) -> PseudoConfig {
        PseudoConfig { past, future, ..self }
    }

    /// The same for one scan alone: no frame before or after the reference votes, so a
    /// frame's label is its segmentation projected through its own scan (Eq. 1-3 with a
    /// window of one), the cells its returns fall in and no others.
    pub fn single_scan(self) -> PseudoConfig {
        self.with_window(0, 0)
    }

    /// The same with heights measured by `crop`.
    pub fn with_crop(self, crop: HeightCrop) -> PseudoConfig {
        PseudoConfig { crop, ..self }
    }

    /// The paper's, but only points the depth image shows unoccluded are labelled: what only
    /// a simulator can do; the audit's difference between the two is the cost of occlusion.
    pub fn with_visibility_filter(self) -> PseudoConfig {
        PseudoConfig {
            visibility_tolerance: Some(0.05),
            ..self
        }
    }
}

/// Labelled points of one frame, in the world frame (through the frame's SLAM pose).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LabelledPoints {
    pub world: Vec<Vector>,
    pub class: Vec<u8>,
}

/// Pseudo-labels of one reference frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PseudoLabels {
    /// Class per cell, row-major, `UNKNOWN_LABEL` where no point fell.
    pub labels: Vec<u8>,
    /// Normalised entropy per cell in [0, 1] (1 where unknown).
    pub uncertainty: Vec<f32>,
    /// Points per cell.
    pub points: Vec<u32>,
}

/// The LiDAR's motion over one sweep, to undo the skew of its points: each return is measured
/// in the LiDAR frame of its own firing time, `time_offset_s` after the scan's start, while the
/// frame's pose is that of the start (at 5 m/s the returns ahead, fired half a turn in, sit
/// 0.25 m from where the start's pose puts them). The pose `dt` after the start is the frame's
/// SLAM pose moved by the share `dt / span` of the motion to the next frame's (the last frame
/// of a sequence carries on the motion from the one before): what a LiDAR-inertial front end
/// such as LIO-SAM does with its odometry, from recorded data alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepMotion {
    start: Pose,
    /// Motion from frame `a` to frame `b` in `a`'s frame, over `span_s`.
    delta: Pose,
    span_s: f32,
}

impl SweepMotion {
    /// The motion of frame `k` of a sequence; `None` for a sequence of one frame or where
    /// stamps do not increase.
    pub fn of(frames: &[Frame], k: usize) -> Option<SweepMotion> {
        let (a, b) = if k + 1 < frames.len() {
            (k, k + 1)
        } else if k >= 1 && k < frames.len() {
            (k - 1, k)
        } else {
            return None;
        };
        let span_s = (frames[b].stamp_s - frames[a].stamp_s) as f32;
        let (from, to) = (frames[a].slam_world_from_lidar, frames[b].slam_world_from_lidar);
        SweepMotion::new(frames[k].slam_world_from_lidar, from, to, span_s)
    }

    /// The motion of frame `k` as known when its scan arrives (from the frame before to it), in
    /// the LiDAR frame of the scan's start: [`SweepMotion::pose_at`] then moves a return into
    /// that frame, what the network's input needs online. `None` for the first frame.
    pub fn past(frames: &[Frame], k: usize) -> Option<SweepMotion> {
        if k == 0 || k >= frames.len() {
            return None;
        }
        let span_s = (frames[k].stamp_s - frames[k - 1].stamp_s) as f32;
        let (from, to) = (frames[k - 1].slam_world_from_lidar, frames[k].slam_world_from_lidar);
        SweepMotion::new(Pose::IDENTITY, from, to, span_s)
    }

    /// [`SweepMotion::past`] from the frame's pose in the world: what places the returns of
    /// one scan in the world as the network's input reads them (for labels of one scan alone).
    pub fn past_in_world(frames: &[Frame], k: usize) -> Option<SweepMotion> {
        SweepMotion::past(frames, k).map(|m| SweepMotion {
            start: frames[k].slam_world_from_lidar,
            ..m
        })
    }

    /// The motion of a sweep starting at `start`, moving as from `from` to `to` in `span_s`
    /// seconds (in `from`'s frame); `None` unless `span_s` is positive.
    pub fn new(start: Pose, from: Pose, to: Pose, span_s: f32) -> Option<SweepMotion> {
        (span_s > 0.0).then(|| SweepMotion {
            start,
            delta: from.inverse() * to,
            span_s,
        })
    }

    /// The LiDAR's pose `dt_s` after the scan's start.
    pub fn pose_at(&self, dt_s: f32) -> Pose {
        self.start * Pose::IDENTITY.lerp(&self.delta, dt_s / self.span_s)
    }
}

/// Eq. 1: the frame's returns that project into its image (and, with a tolerance, that the
/// depth image shows unoccluded), labelled by `label_of(point index, pixel index)`; moved into
/// the world by the frame's pose, or with `motion` by the pose at each return's own time.
fn project(
    frame: &Frame,
    motion: Option<&SweepMotion>,
    cfg: &PseudoConfig,
    label_of: impl Fn(usize, usize) -> u8,
) -> LabelledPoints {
    let cam = &frame.camera;
    let img = &frame.image;
    let mut out = LabelledPoints::default();
    for (k, p) in frame.scan.points.iter().enumerate() {
        if !p.is_return() {
            continue;
        }
        let Some((u, v, depth)) = cam.project(p.position()) else {
            continue;
        };
        let pixel = v as usize * img.width as usize + u as usize;
        if let (Some(tol), Some(&d)) = (cfg.visibility_tolerance, img.depth_m.get(pixel))
            && (d <= 0.0 || (d - depth).abs() > tol * depth + 0.05)
        {
            continue;
        }
        let class = match label_of(k, pixel) {
            UNKNOWN_LABEL => continue,
            SKY_LABEL if cfg.skip_sky => continue,
            c => sky_as_void(c),
        };
        out.world.push(match motion {
            Some(m) => m.pose_at(p.time_offset_s) * p.position(),
            None => frame.slam_world_from_lidar * p.position(),
        });
        out.class.push(class);
    }
    out
}

/// Labels a frame's points with a segmentation of its image (class per pixel).
pub fn label_points(frame: &Frame, cfg: &PseudoConfig, segmentation: &[u8]) -> LabelledPoints {
    project(frame, None, cfg, |_, pixel| segmentation[pixel])
}

/// [`label_points`] with each return moved into the world at its own time ([`SweepMotion`]).
pub fn label_points_deskewed(
    frame: &Frame,
    motion: Option<&SweepMotion>,
    cfg: &PseudoConfig,
    segmentation: &[u8],
) -> LabelledPoints {
    project(frame, motion, cfg, |_, pixel| segmentation[pixel])
}

/// Labels a frame's points with their exact classes (the same points as `label_points`):
/// the input of the exact aggregated truth.
pub fn label_points_exact(frame: &Frame, cfg: &PseudoConfig) -> LabelledPoints {
    project(frame, None, cfg, |k, _| frame.scan.points[k].class)
}

/// [`label_points_exact`] with each return moved into the world at its own time.
pub fn label_points_exact_deskewed(frame: &Frame, motion: Option<&SweepMotion>, cfg: &PseudoConfig) -> LabelledPoints {
    project(frame, motion, cfg, |k, _| frame.scan.points[k].class)
}

/// Eq. 2-4 for reference frame `t` from every frame's labelled points and SLAM poses.
pub fn aggregate(cfg: &PseudoConfig, points: &[LabelledPoints], poses: &[Pose], t: usize) -> PseudoLabels {
    let k = Class::COUNT;
    let cells = cfg.grid.len();
    let mut scores = vec![0u16; cells * k];
    // The world-to-reference transform as a matrix and the grid as offsets and scales, once.
    let lidar_from_world = poses[t].inverse();
    let m = Mat3::from_quat(lidar_from_world.rotation);
    let tr = lidar_from_world.translation;
    let g = &cfg.grid;
    let inv_cell = 1.0 / g.cell_size_m;
    let (rows, cols) = (g.rows() as f32, g.cols() as f32);
    let (lo, hi) = (t.saturating_sub(cfg.past), (t + cfg.future).min(points.len() - 1));
    let dynamic = Class::Dynamic.index();
    // The terrain crop's ground: one pass over the window's points in the reference frame.
    let mut ground = GroundBuilder::new(cfg.crop, g);
    if cfg.crop != HeightCrop::Fixed {
        for frame_points in points.iter().take(hi + 1).skip(lo) {
            for w in &frame_points.world {
                let p = m * *w + tr;
                ground.add([p.x, p.y, p.z]);
            }
        }
    }
    let heights = ground.finish();
    for (tp, frame_points) in points.iter().enumerate().take(hi + 1).skip(lo) {
        let near = tp.abs_diff(t) <= cfg.dynamic_half_window;
        for (w, &c) in frame_points.world.iter().zip(&frame_points.class) {
            if c == dynamic && !near {
                continue;
            }
            let p = m * *w + tr;
            let z = heights.height([p.x, p.y, p.z]);
            if z < cfg.z_range_m.0 || z > cfg.z_range_m.1 {
                continue;
            }
            let (r, col) = ((p.x - g.x_min_m) * inv_cell, (p.y - g.y_min_m) * inv_cell);
            if !(r >= 0.0 && col >= 0.0 && r < rows && col < cols) {
                continue;
            }
            let cell = r as usize * g.cols() + col as usize;
            let slot = &mut scores[cell * k + c as usize];
            *slot = slot.saturating_add(1);
        }
    }
    finish(&scores, cells, cfg.dynamic_weight)
}

/// Votes to labels and uncertainties (Eq. 2-4); the dynamic class's votes count
/// `dynamic_weight` times in the argmax only.
fn finish(scores: &[u16], cells: usize, dynamic_weight: u16) -> PseudoLabels {
    let dynamic = Class::Dynamic.index() as usize;
    let weighted = |s: &[u16], c: usize| {
        if c == dynamic {
            s[c] as u32 * dynamic_weight as u32
        } else {
            s[c] as u32
        }
    };
    let k = Class::COUNT;
    let log_k = (k as f32).ln();
    let mut labels = vec![UNKNOWN_LABEL; cells];
    let mut uncertainty = vec![1.0f32; cells];
    let mut points = vec![0u32; cells];
    for cell in 0..cells {
        let s = &scores[cell * k..(cell + 1) * k];
        let total: f32 = s.iter().map(|&v| v as f32).sum();
        if total <= 0.0 {
            continue;
        }
        let mut best = 0;
        for c in 1..k {
            if weighted(s, c) > weighted(s, best) {
                best = c;
            }
        }
        labels[cell] = best as u8;
        let h: f32 = s.iter().map(|&v| v as f32 / total).map(|c| c * (c + 1e-6).ln()).sum();
        uncertainty[cell] = (-h / log_k).clamp(0.0, 1.0);
        points[cell] = s.iter().map(|&v| v as u32).sum();
    }
    PseudoLabels {
        labels,
        uncertainty,
        points,
    }
}

/// Pseudo-labels of every frame of a sequence (reference frames in parallel).
pub fn aggregate_all(cfg: &PseudoConfig, points: &[LabelledPoints], poses: &[Pose]) -> Vec<PseudoLabels> {
    (0..points.len())
        .into_par_iter()
        .map(|t| aggregate(cfg, points, poses, t))
        .collect()
}

/// The method as written: for reference `t`, every frame of the window is projected into its
/// segmentation again. Slow; the reference the fast path is tested against.
pub fn aggregate_naive(cfg: &PseudoConfig, frames: &[Frame], segmentations: &[Vec<u8>], t: usize) -> PseudoLabels {
    let (lo, hi) = (t.saturating_sub(cfg.past), (t + cfg.future).min(frames.len() - 1));
    let mut points = vec![LabelledPoints::default(); frames.len()];
    for tp in lo..=hi {
        points[tp] = label_points(&frames[tp], cfg, &segmentations[tp]);
    }
    let poses: Vec<Pose> = frames.iter().map(|f| f.slam_world_from_lidar).collect();
    aggregate(cfg, &points, &poses, t)
}

#[cfg(test)]
mod tests {
    use parry3d::math::Rot3;

    use super::*;

    /// A LiDAR moving 0.5 m forward and turning 0.1 rad left in 0.1 s: half-way through the sweep
    /// it is at x = 0.25 m, turned 0.05 rad, so a return 10 m straight ahead of it then is at
    /// (0.25 + 10 cos 0.05, 10 sin 0.05) in the world; at the start and the end, the two poses.
    #[test]
    fn the_pose_within_a_sweep_interpolates_the_motion() {
        let from = Pose::from_parts(Vector::new(2.0, 1.0, 0.0), Rot3::IDENTITY);
        let to = Pose::from_parts(Vector::new(2.5, 1.0, 0.0), Rot3::from_rotation_z(0.1));
        assert_eq!(SweepMotion::new(Pose::IDENTITY, from, to, 0.0), None);
        let m = SweepMotion::new(Pose::IDENTITY, from, to, 0.1).expect("motion");
        let p = m.pose_at(0.05) * Vector::new(10.0, 0.0, 0.0);
        let expect = Vector::new(0.25 + 10.0 * 0.05f32.cos(), 10.0 * 0.05f32.sin(), 0.0);
        assert!((p - expect).length() < 1e-4, "{p:?} vs {expect:?}");
        assert!((m.pose_at(0.0).translation - Vector::ZERO).length() < 1e-6);
        let end = m.pose_at(0.1);
        assert!((end.translation - Vector::new(0.5, 0.0, 0.0)).length() < 1e-5);
        let turned = end.rotation * Vector::X - Vector::new(0.1f32.cos(), 0.1f32.sin(), 0.0);
        assert!(turned.length() < 1e-5, "{turned:?}");
    }
}
