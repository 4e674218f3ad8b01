//! The height crop, shared by the voxeliser (what the network sees) and the pseudo-labels (what
//! it learns from), so that both keep the same points.
//!
//! The paper crops z in (-3, 5) m in the LiDAR frame: right on its nearly flat campus, wrong on
//! hilly ground, where a road running downhill ahead leaves most of the returns below -3 m (on
//! the default scenario up to 99% of a frame's in-view returns). [`HeightCrop::Terrain`] measures
//! heights from the local ground instead.

use sim::BevGrid;
/// Which points are kept by height (the scenario's `[pipeline] height_crop`). With `Terrain`,
/// the local ground is the lowest point within [`GROUND_WINDOW_M`] of a cell, and heights are
/// referred to [`NOMINAL_GROUND_Z_M`].
pub use sim::scenario::spec::HeightCrop;

/// Side of the square whose lowest point is a cell's local ground, metres.
pub const GROUND_WINDOW_M: f32 = 2.0;
/// The ground's z in the LiDAR frame on flat terrain that the terrain crop's heights are
/// referred to: the default 1.9 m mount, on which the paper's (-3, 5) m keeps points from
/// 1.1 m below to 6.9 m above the ground.
pub const NOMINAL_GROUND_Z_M: f32 = -1.9;

/// Collects the points that define the ground (one pass), then gives [`Heights`].
pub struct GroundBuilder {
    crop: HeightCrop,
    grid: BevGrid,
    lowest: Vec<f32>,
}

impl GroundBuilder {
    pub fn new(crop: HeightCrop, grid: &BevGrid) -> GroundBuilder {
        let cells = if crop == HeightCrop::Terrain { grid.len() } else { 0 };
        GroundBuilder {
            crop,
            grid: *grid,
            lowest: vec![f32::INFINITY; cells],
        }
    }

    #[inline]
    pub fn add(&mut self, p: [f32; 3]) {
        if self.crop == HeightCrop::Fixed {
            return;
        }
        if let Some((r, c)) = self.grid.cell_of(p[0], p[1]) {
            let v = &mut self.lowest[r * self.grid.cols() + c];
            *v = v.min(p[2]);
        }
    }

    pub fn finish(self) -> Heights {
        if self.crop == HeightCrop::Fixed {
            return Heights {
                grid: self.grid,
                ground: Vec::new(),
            };
        }
        let radius = ((GROUND_WINDOW_M / self.grid.cell_size_m / 2.0).round() as usize).max(1);
        Heights {
            grid: self.grid,
            ground: min_filter(&self.lowest, self.grid.rows(), self.grid.cols(), radius),
        }
    }
}

/// The height a point is cropped and voxelised by.
pub struct Heights {
    grid: BevGrid,
    /// Per cell, the local ground (empty for the fixed crop; infinite where no point is near).
    ground: Vec<f32>,
}

impl Heights {
    /// The paper's crop: heights are z.
    pub fn fixed(grid: &BevGrid) -> Heights {
        GroundBuilder::new(HeightCrop::Fixed, grid).finish()
    }

    /// Heights from `points` (their own ground).
    pub fn of_points(crop: HeightCrop, grid: &BevGrid, points: &[[f32; 3]]) -> Heights {
        let mut b = GroundBuilder::new(crop, grid);
        for &p in points {
            b.add(p);
        }
        b.finish()
    }

    /// z for the fixed crop; above the terrain: z - ground(cell) + [`NOMINAL_GROUND_Z_M`] (z
    /// itself outside the grid or where no point defined a ground). A point is never below its
    /// own cell's ground, so the terrain crop never drops the ground.
    #[inline]
    pub fn height(&self, p: [f32; 3]) -> f32 {
        if self.ground.is_empty() {
            return p[2];
        }
        match self.grid.cell_of(p[0], p[1]) {
            Some((r, c)) => {
                let g = self.ground[r * self.grid.cols() + c];
                if g.is_finite() {
                    p[2] - g + NOMINAL_GROUND_Z_M
                } else {
                    p[2]
                }
            }
            None => p[2],
        }
    }
}

/// The minimum over a (2 radius + 1)^2 square around every cell, rows then columns.
fn min_filter(v: &[f32], rows: usize, cols: usize, radius: usize) -> Vec<f32> {
    let mut along_cols = vec![f32::INFINITY; v.len()];
    for r in 0..rows {
        let row = &v[r * cols..(r + 1) * cols];
        for c in 0..cols {
            let (lo, hi) = (c.saturating_sub(radius), (c + radius).min(cols - 1));
            along_cols[r * cols + c] = row[lo..=hi].iter().copied().fold(f32::INFINITY, f32::min);
        }
    }
    let mut out = vec![f32::INFINITY; v.len()];
    for c in 0..cols {
        for r in 0..rows {
            let (lo, hi) = (r.saturating_sub(radius), (r + radius).min(rows - 1));
            out[r * cols + c] = (lo..=hi)
                .map(|k| along_cols[k * cols + c])
                .fold(f32::INFINITY, f32::min);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> BevGrid {
        BevGrid {
            x_min_m: 0.0,
            x_max_m: 20.0,
            y_min_m: -10.0,
            y_max_m: 10.0,
            cell_size_m: 0.5,
        }
    }

    /// Ground on a slope z = -1.9 - 0.2 x (20% downhill ahead, from 10 m behind), a post 3 m
    /// tall at x = 15.
    fn slope() -> Vec<[f32; 3]> {
        let mut pts = Vec::new();
        for i in -40..80 {
            for j in -40..40 {
                let (x, y) = (i as f32 * 0.25, j as f32 * 0.25);
                pts.push([x, y, -1.9 - 0.2 * x]);
            }
        }
        for k in 0..30 {
            pts.push([15.1, 0.1, -1.9 - 0.2 * 15.1 + 0.1 * k as f32]);
        }
        pts
    }

    #[test]
    fn the_terrain_crop_measures_heights_from_the_local_ground() {
        let pts = slope();
        let h = Heights::of_points(HeightCrop::Terrain, &grid(), &pts);
        // Ground points 4.9 m below the LiDAR at x = 15 sit at the nominal ground height, give
        // or take the slope across the 2 m window (0.2 x 1.25 m at most).
        let g = h.height([15.1, 0.1, -1.9 - 0.2 * 15.1]);
        assert!((g - NOMINAL_GROUND_Z_M).abs() <= 0.26, "ground at x = 15: {g}");
        // The post's top is 2.9 m above its ground.
        let top = h.height([15.1, 0.1, -1.9 - 0.2 * 15.1 + 2.9]);
        assert!((top - g - 2.9).abs() < 1e-5, "post top {top} vs ground {g}");
        // The fixed crop drops the far ground (below -3 m) that the terrain crop keeps.
        let ahead: Vec<[f32; 3]> = pts.iter().copied().filter(|p| p[0] >= 0.0).collect();
        let kept = |h: &Heights| ahead.iter().filter(|p| (-3.0..=5.0).contains(&h.height(**p))).count();
        let fixed = Heights::fixed(&grid());
        assert!(
            kept(&fixed) < ahead.len() / 2,
            "fixed keeps {} of {}",
            kept(&fixed),
            ahead.len()
        );
        assert_eq!(kept(&h), ahead.len(), "terrain keeps every point");
    }

    #[test]
    fn on_flat_ground_both_crops_give_the_same_heights() {
        let pts: Vec<[f32; 3]> = (0..400)
            .map(|i| {
                [
                    (i % 40) as f32 * 0.5,
                    (i / 40) as f32 - 5.0,
                    if i % 7 == 0 { 0.5 } else { -1.9 },
                ]
            })
            .collect();
        let t = Heights::of_points(HeightCrop::Terrain, &grid(), &pts);
        for p in &pts {
            assert!((t.height(*p) - p[2]).abs() < 1e-6, "{p:?}: {}", t.height(*p));
        }
    }

    #[test]
    fn the_min_filter_takes_the_lowest_of_the_square() {
        let inf = f32::INFINITY;
        let v = vec![5.0, inf, inf, inf, inf, inf, inf, inf, 1.0];
        let m = min_filter(&v, 3, 3, 1);
        assert_eq!(m, vec![5.0, 5.0, inf, 5.0, 1.0, 1.0, inf, 1.0, 1.0]);
    }
}
