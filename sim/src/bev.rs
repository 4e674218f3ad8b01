//! The BEV grid of the paper and the rasteriser of exact BEV world truth for any pose.

use parry3d::bounding_volume::Aabb;
use parry3d::math::{Pose, Vector};
use parry3d::query::Ray;
use rayon::prelude::*;

use crate::class::{Class, UNKNOWN_LABEL};
use crate::scenario::spec::PipelinePreset;
use crate::world::generate::World;

/// A BEV grid in the LiDAR frame. Cell (row, col) covers
/// x in [x_min + row * cell, x_min + (row + 1) * cell) and y likewise with col: rows run
/// forward (x), columns to the left (y). Arrays over it are row-major (`row * cols + col`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BevGrid {
    pub x_min_m: f32,
    pub x_max_m: f32,
    pub y_min_m: f32,
    pub y_max_m: f32,
    pub cell_size_m: f32,
}

impl BevGrid {
    /// The paper's crop, x in (0, 51.2) and y in (-25.6, 25.6) m, at the given cell size.
    pub fn paper_crop(cell_size_m: f32) -> BevGrid {
        BevGrid {
            x_min_m: 0.0,
            x_max_m: 51.2,
            y_min_m: -25.6,
            y_max_m: 25.6,
            cell_size_m,
        }
    }

    /// The grid of a pipeline preset: paper 0.1 m (512 x 512), lean 0.2 m (256 x 256),
    /// ci 0.4 m (128 x 128).
    pub fn for_preset(preset: PipelinePreset) -> BevGrid {
        BevGrid::paper_crop(match preset {
            PipelinePreset::Paper => 0.1,
            PipelinePreset::Lean => 0.2,
            PipelinePreset::Ci => 0.4,
        })
    }

    /// Cells along x (H).
    pub fn rows(&self) -> usize {
        ((self.x_max_m - self.x_min_m) / self.cell_size_m).round() as usize
    }

    /// Checks what a grid read from a file must satisfy: finite bounds, a positive cell size,
    /// at least one cell and at most 2^26 of them.
    pub fn check(&self) -> Result<(), String> {
        let finite = [self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m, self.cell_size_m]
            .iter()
            .all(|v| v.is_finite());
        if !finite || self.cell_size_m <= 0.0 {
            return Err(format!(
                "grid {self:?}: bounds and cell size must be finite, the cell size positive"
            ));
        }
        let (rows, cols) = (
            (self.x_max_m - self.x_min_m) / self.cell_size_m,
            (self.y_max_m - self.y_min_m) / self.cell_size_m,
        );
        if rows.round() < 1.0 || cols.round() < 1.0 || rows as f64 * cols as f64 > (1u64 << 26) as f64 {
            return Err(format!(
                "grid {self:?}: {rows:.0} x {cols:.0} cells, expected 1 to 2^26"
            ));
        }
        Ok(())
    }

    /// Cells along y (W).
    pub fn cols(&self) -> usize {
        ((self.y_max_m - self.y_min_m) / self.cell_size_m).round() as usize
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.rows() * self.cols()
    }

    /// True for a grid without cells.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Centre of a cell in the LiDAR frame, metres.
    pub fn cell_centre(&self, row: usize, col: usize) -> (f32, f32) {
        (
            self.x_min_m + (row as f32 + 0.5) * self.cell_size_m,
            self.y_min_m + (col as f32 + 0.5) * self.cell_size_m,
        )
    }

    /// The cell holding a LiDAR-frame point, or `None` outside the crop.
    pub fn cell_of(&self, x: f32, y: f32) -> Option<(usize, usize)> {
        // Truncation is the floor on non-negative values (and NaN fails the test): the same
        // cells as `floor()`, without the libm call it compiles to on baseline x86-64.
        let r = (x - self.x_min_m) / self.cell_size_m;
        let c = (y - self.y_min_m) / self.cell_size_m;
        (r >= 0.0 && c >= 0.0 && (r as usize) < self.rows() && (c as usize) < self.cols())
            .then_some((r as usize, c as usize))
    }
}

/// Exact BEV world truth for a LiDAR pose at time `t_s`: for each cell, the class of the top
/// surface of the column through the cell centre along the LiDAR's z axis, where it meets the
/// ground (moving actors included at their pose at `t_s`). Cells outside the world are
/// `UNKNOWN_LABEL`. Returns class indices, row-major.
pub fn rasterize_truth(world: &World, world_from_lidar: &Pose, t_s: f64, grid: &BevGrid) -> Vec<u8> {
    let (rows, cols) = (grid.rows(), grid.cols());
    let axis = world_from_lidar.rotation * Vector::Z;
    // Actors at this time, with their world boxes.
    let actors: Vec<(Pose, Aabb, usize)> = (0..world.actors.len())
        .map(|k| {
            let pose = world.actor_pose(k, t_s);
            (pose, world.actors[k].object.shape.compute_aabb(&pose), k)
        })
        .collect();
    let mut out = vec![UNKNOWN_LABEL; rows * cols];
    out.par_chunks_mut(cols).enumerate().for_each(|(row, line)| {
        for (col, label) in line.iter_mut().enumerate() {
            let (x, y) = grid.cell_centre(row, col);
            let mut p = *world_from_lidar * Vector::new(x, y, 0.0);
            // Slide along the LiDAR's z axis to the ground (a few fixed-point steps; exact for
            // an upright LiDAR, within millimetres for the tilts of a vehicle).
            if axis.z.abs() > 1e-3 {
                for _ in 0..4 {
                    let ground = world.height_at_clamped(p.x, p.y);
                    p += axis * ((ground - p.z) / axis.z);
                }
            }
            let Some((ix, iy)) = world.grid.nearest(p.x, p.y) else {
                continue;
            };
            let i = world.grid.index(ix, iy);
            let mut class = world.class_map[i];
            let top = world.top_m[i];
            for (pose, aabb, k) in &actors {
                if p.x < aabb.mins.x || p.x > aabb.maxs.x || p.y < aabb.mins.y || p.y > aabb.maxs.y {
                    continue;
                }
                let ray = Ray::new(Vector::new(p.x, p.y, aabb.maxs.z + 1.0), Vector::NEG_Z);
                if let Some(t) = world.actors[*k].object.shape.cast_ray(pose, &ray, f32::MAX, true)
                    && aabb.maxs.z + 1.0 - t > top
                {
                    class = Class::Dynamic;
                }
            }
            *label = class.index();
        }
    });
    out
}
