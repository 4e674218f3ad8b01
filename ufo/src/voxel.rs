//! Crop and voxelise a scan, map points to image features (Eq. 1), and the training
//! augmentations (flip, translation, rotation about z), applied to points and labels together.
//!
//! The point-to-pixel mapping is computed on the scan as recorded, before any augmentation, and
//! travels with each point: an augmented point keeps the image feature it was seen with, and
//! the label grid is resampled with the same transform, so all three stay aligned.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sim::{BevGrid, Frame, UNKNOWN_LABEL};

use crate::crop::{HeightCrop, Heights};
use crate::nn::sparse::Coord;
use crate::pseudo::aggregate::SweepMotion;

/// The voxel grid of a preset, in the LiDAR frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VoxelConfig {
    /// The BEV crop (x rows, y columns) and its cell size, which is the voxel's x and y size.
    pub grid: BevGrid,
    /// Height crop, metres. Paper: (-3, 5).
    pub z_range_m: (f32, f32),
    /// What the heights of the crop and the voxels are measured from (the paper's: z in the
    /// LiDAR frame; configurations written before it load as that).
    #[serde(default)]
    pub crop: HeightCrop,
    /// Voxel height, metres. Paper: 0.2.
    pub voxel_height_m: f32,
    /// Points kept per voxel (N). Paper: 10.
    pub max_points: usize,
}

impl VoxelConfig {
    /// (H, W, D): rows along x, columns along y, height levels.
    pub fn dims(&self) -> [usize; 3] {
        let d = ((self.z_range_m.1 - self.z_range_m.0) / self.voxel_height_m).round() as usize;
        [self.grid.rows(), self.grid.cols(), d]
    }

    /// The voxel of a point, if inside the crop.
    pub fn voxel_of(&self, p: [f32; 3]) -> Option<[i32; 3]> {
        let [h, w, d] = self.dims();
        let g = &self.grid;
        let x = ((p[0] - g.x_min_m) / g.cell_size_m).floor();
        let y = ((p[1] - g.y_min_m) / g.cell_size_m).floor();
        let z = ((p[2] - self.z_range_m.0) / self.voxel_height_m).floor();
        let inside = |v: f32, n: usize| v >= 0.0 && v < n as f32;
        (inside(x, h) && inside(y, w) && inside(z, d)).then_some([x as i32, y as i32, z as i32])
    }

    /// A point's offset from its voxel's centre, in voxel sizes (each in [-0.5, 0.5)).
    fn offset(&self, p: [f32; 3], v: [i32; 3]) -> [f32; 3] {
        let g = &self.grid;
        [
            (p[0] - g.x_min_m) / g.cell_size_m - v[0] as f32 - 0.5,
            (p[1] - g.y_min_m) / g.cell_size_m - v[1] as f32 - 0.5,
            (p[2] - self.z_range_m.0) / self.voxel_height_m - v[2] as f32 - 0.5,
        ]
    }
}

/// An image feature map, `[h, w, channels]` row-major (the segmentation network's penultimate
/// features, or one-hot labels of an oracle segmenter).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FeatureMap {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

/// One scan with its point-to-pixel mapping: what the network sees of a frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ScanInput {
    /// Returns in the LiDAR frame.
    pub points: Vec<[f32; 3]>,
    /// Per point, its row of `features` (the pixel it projects to), or `u32::MAX`.
    pub pixel: Vec<u32>,
    pub features: FeatureMap,
}

impl ScanInput {
    /// Eq. 1 for every return of the frame: project into the image and look up the feature
    /// map's pixel (the map may be smaller than the image). The nearest pixel: sampled
    /// bilinearly instead, as the segmentation network's logits are for its labels, UFO scored
    /// the same (seed 7: 30.7 / 27.0 against 30.5 / 27.4; README, "Results").
    pub fn from_frame(frame: &Frame, features: FeatureMap) -> ScanInput {
        ScanInput::from_frame_deskewed(frame, None, features)
    }

    /// [`ScanInput::from_frame`] with each return moved into the LiDAR frame of the scan's start
    /// by `motion` ([`SweepMotion::past`]), as the pseudo-labels place it; the pixel is still
    /// the one the return projects to where it was measured.
    pub fn from_frame_deskewed(frame: &Frame, motion: Option<&SweepMotion>, features: FeatureMap) -> ScanInput {
        let (iw, ih) = (frame.image.width as usize, frame.image.height as usize);
        let mut out = ScanInput {
            features,
            ..Default::default()
        };
        for p in frame.scan.points.iter().filter(|p| p.is_return()) {
            let v = p.position();
            let d = motion.map_or(v, |m| m.pose_at(p.time_offset_s) * v);
            out.points.push([d.x, d.y, d.z]);
            let pixel = frame.camera.project(v).map_or(u32::MAX, |(u, v, _)| {
                let fx = (u as usize * out.features.width / iw.max(1)).min(out.features.width.saturating_sub(1));
                let fy = (v as usize * out.features.height / ih.max(1)).min(out.features.height.saturating_sub(1));
                (fy * out.features.width + fx) as u32
            });
            out.pixel.push(pixel);
        }
        out
    }
}

/// A rigid augmentation in the LiDAR frame: mirror y (the paper's "vertical flip" of the BEV
/// image), then rotate about z, then translate.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Augment {
    pub flip: bool,
    pub yaw_rad: f32,
    pub dx_m: f32,
    pub dy_m: f32,
}

impl Augment {
    /// The paper's ranges: flip with probability 1/2, translation +-5 m in x and y, rotation
    /// +-pi/4, drawn from a seeded stream. On the default scenario they are worth 4 points on
    /// the unseen world (UFO seed 7, 2026-12-24: 30.5 / 27.4 pseudo / exact observed mIoU, 25.8
    /// / 23.4 without); tried beside them and not kept: a random scale of 0.9-1.1 (29.6 / 26.9)
    /// and the image features of 30% of the voxels dropped (29.8 / 27.2).
    pub fn random(seed: u64) -> Augment {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Augment {
            flip: rng.random_bool(0.5),
            yaw_rad: rng.random_range(-std::f32::consts::FRAC_PI_4..std::f32::consts::FRAC_PI_4),
            dx_m: rng.random_range(-5.0..5.0),
            dy_m: rng.random_range(-5.0..5.0),
        }
    }

    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let y = if self.flip { -p[1] } else { p[1] };
        let (s, c) = self.yaw_rad.sin_cos();
        [c * p[0] - s * y + self.dx_m, s * p[0] + c * y + self.dy_m, p[2]]
    }

    pub fn invert(&self, p: [f32; 3]) -> [f32; 3] {
        let (x, y) = (p[0] - self.dx_m, p[1] - self.dy_m);
        let (s, c) = self.yaw_rad.sin_cos();
        let (x, y) = (c * x + s * y, -s * x + c * y);
        [x, if self.flip { -y } else { y }, p[2]]
    }

    /// Resamples per-cell labels and uncertainties into the augmented frame (nearest cell;
    /// cells whose source lies outside the grid become unknown with u = 1).
    pub fn labels(&self, grid: &BevGrid, labels: &[u8], uncertainty: &[f32]) -> (Vec<u8>, Vec<f32>) {
        let (rows, cols) = (grid.rows(), grid.cols());
        let mut l = vec![UNKNOWN_LABEL; rows * cols];
        let mut u = vec![1.0f32; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                let x = grid.x_min_m + (r as f32 + 0.5) * grid.cell_size_m;
                let y = grid.y_min_m + (c as f32 + 0.5) * grid.cell_size_m;
                let s = self.invert([x, y, 0.0]);
                let (sr, sc) = (
                    (s[0] - grid.x_min_m) / grid.cell_size_m,
                    (s[1] - grid.y_min_m) / grid.cell_size_m,
                );
                if sr >= 0.0 && sc >= 0.0 && (sr as usize) < rows && (sc as usize) < cols {
                    let i = sr as usize * cols + sc as usize;
                    l[r * cols + c] = labels[i];
                    u[r * cols + c] = uncertainty[i];
                }
            }
        }
        (l, u)
    }
}

/// Voxelised scans of a batch, ready for the network.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Voxels {
    pub batch: usize,
    /// Active voxels: (batch, x, y, z).
    pub coords: Vec<Coord>,
    /// Per kept point, its offset from the voxel centre (3 values, in voxel sizes).
    pub offsets: Vec<f32>,
    /// `max_points` point rows per voxel (a voxel with fewer points repeats them, so a max
    /// over the rows is the max over its points).
    pub gather: Vec<u32>,
    /// Mean image feature of the voxel's points that project into the image (zero if none),
    /// `[voxels, image_channels]`.
    pub image: Vec<f32>,
    pub image_channels: usize,
}

/// Crops and voxelises scans (each with its augmentation), keeping at most N points per voxel,
/// voxels in order of their first point; the scans of a batch in parallel, merged in order.
pub fn voxelise(cfg: &VoxelConfig, scans: &[(&ScanInput, Augment)]) -> Voxels {
    let channels = scans.first().map_or(0, |s| s.0.features.channels);
    for (scan, _) in scans {
        assert_eq!(
            scan.features.channels, channels,
            "every scan of a batch has the same feature channels"
        );
    }
    let parts: Vec<Voxels> = scans
        .par_iter()
        .enumerate()
        .map(|(b, &(scan, aug))| voxelise_one(cfg, b, scan, aug, channels))
        .collect();
    let mut out = Voxels {
        batch: scans.len(),
        image_channels: channels,
        ..Default::default()
    };
    for p in parts {
        let base = (out.offsets.len() / 3) as u32;
        out.coords.extend_from_slice(&p.coords);
        out.offsets.extend_from_slice(&p.offsets);
        out.gather.extend(p.gather.iter().map(|g| g + base));
        out.image.extend_from_slice(&p.image);
    }
    out
}

/// One scan of [`voxelise`]'s batch, as batch element `b` (point rows counted from 0).
fn voxelise_one(cfg: &VoxelConfig, b: usize, scan: &ScanInput, aug: Augment, channels: usize) -> Voxels {
    let mut out = Voxels {
        batch: 1,
        image_channels: channels,
        ..Default::default()
    };
    let n = cfg.max_points.max(1);
    let mut index: std::collections::HashMap<[i32; 3], usize> = std::collections::HashMap::new();
    let mut members: Vec<Vec<u32>> = Vec::new();
    let mut feature_sum: Vec<(Vec<f32>, u32)> = Vec::new();
    let moved: Vec<[f32; 3]> = scan.points.iter().map(|&p| aug.apply(p)).collect();
    let heights = Heights::of_points(cfg.crop, &cfg.grid, &moved);
    for (k, &q) in moved.iter().enumerate() {
        let q = [q[0], q[1], heights.height(q)];
        let Some(v) = cfg.voxel_of(q) else { continue };
        let slot = *index.entry(v).or_insert_with(|| {
            out.coords.push([b as i32, v[0], v[1], v[2]]);
            members.push(Vec::new());
            feature_sum.push((vec![0.0; channels], 0));
            members.len() - 1
        });
        if members[slot].len() >= n {
            continue;
        }
        let o = cfg.offset(q, v);
        members[slot].push((out.offsets.len() / 3) as u32);
        out.offsets.extend_from_slice(&o);
        let px = scan.pixel[k];
        if px != u32::MAX {
            let f = &scan.features.data[px as usize * channels..(px as usize + 1) * channels];
            let (sum, count) = &mut feature_sum[slot];
            for (s, v) in sum.iter_mut().zip(f) {
                *s += v;
            }
            *count += 1;
        }
    }
    for (m, (sum, count)) in members.iter().zip(&feature_sum) {
        out.gather.extend((0..n).map(|i| m[i % m.len()]));
        let scale = if *count > 0 { 1.0 / *count as f32 } else { 0.0 };
        out.image.extend(sum.iter().map(|s| s * scale));
    }
    out
}
