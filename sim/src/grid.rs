//! The world's sample grid: heights and materials live on its vertices.

/// A regular grid of samples centred on the world origin. Sample `(ix, iy)` sits at
/// `origin + (ix, iy) * cell_size_m`; arrays over the grid are row-major (`iy * nx + ix`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// Samples along world x.
    pub nx: usize,
    /// Samples along world y.
    pub ny: usize,
    /// Spacing between samples, metres.
    pub cell_size_m: f32,
    /// World position of sample (0, 0), metres.
    pub origin_m: [f32; 2],
}

impl GridSpec {
    /// The grid covering `size_x_m` x `size_y_m` (rounded to whole cells) centred on the origin.
    pub fn centred(size_x_m: f32, size_y_m: f32, cell_size_m: f32) -> GridSpec {
        let nx = (size_x_m / cell_size_m).round() as usize + 1;
        let ny = (size_y_m / cell_size_m).round() as usize + 1;
        let origin_m = [
            -((nx - 1) as f32) * cell_size_m * 0.5,
            -((ny - 1) as f32) * cell_size_m * 0.5,
        ];
        GridSpec {
            nx,
            ny,
            cell_size_m,
            origin_m,
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.nx * self.ny
    }

    /// True when the grid has no sample (never, for a checked scenario).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Flat index of sample (ix, iy).
    #[inline]
    pub fn index(&self, ix: usize, iy: usize) -> usize {
        iy * self.nx + ix
    }

    /// World position of sample (ix, iy), metres.
    #[inline]
    pub fn position(&self, ix: usize, iy: usize) -> [f32; 2] {
        [
            self.origin_m[0] + ix as f32 * self.cell_size_m,
            self.origin_m[1] + iy as f32 * self.cell_size_m,
        ]
    }

    /// World extent: (min corner, max corner), metres.
    pub fn bounds(&self) -> ([f32; 2], [f32; 2]) {
        (self.origin_m, self.position(self.nx - 1, self.ny - 1))
    }

    /// Continuous grid coordinates of a world point (sample units).
    #[inline]
    pub fn to_grid(&self, x: f32, y: f32) -> (f32, f32) {
        (
            (x - self.origin_m[0]) / self.cell_size_m,
            (y - self.origin_m[1]) / self.cell_size_m,
        )
    }

    /// The sample nearest to a world point, or `None` outside the grid (the cell of a sample
    /// is the square of side `cell_size_m` centred on it).
    #[inline]
    pub fn nearest(&self, x: f32, y: f32) -> Option<(usize, usize)> {
        let (gx, gy) = self.to_grid(x, y);
        let (ix, iy) = ((gx + 0.5).floor(), (gy + 0.5).floor());
        if ix < 0.0 || iy < 0.0 || ix >= self.nx as f32 || iy >= self.ny as f32 {
            return None;
        }
        Some((ix as usize, iy as usize))
    }

    /// Sample index range along x and y covering a world rectangle, clamped to the grid.
    pub fn sample_range(
        &self,
        min: [f32; 2],
        max: [f32; 2],
    ) -> Option<(std::ops::Range<usize>, std::ops::Range<usize>)> {
        let (gx0, gy0) = self.to_grid(min[0], min[1]);
        let (gx1, gy1) = self.to_grid(max[0], max[1]);
        let x0 = gx0.ceil().max(0.0) as usize;
        let y0 = gy0.ceil().max(0.0) as usize;
        let x1 = (gx1.floor() + 1.0).clamp(0.0, self.nx as f32) as usize;
        let y1 = (gy1.floor() + 1.0).clamp(0.0, self.ny as f32) as usize;
        (x0 < x1 && y0 < y1).then_some((x0..x1, y0..y1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centred_grid_is_symmetric() {
        let g = GridSpec::centred(10.0, 4.0, 0.5);
        assert_eq!((g.nx, g.ny), (21, 9));
        assert_eq!(g.position(0, 0), [-5.0, -2.0]);
        assert_eq!(g.position(20, 8), [5.0, 2.0]);
        assert_eq!(g.nearest(0.2, 0.26), Some((10, 5)));
        assert_eq!(g.nearest(5.3, 0.0), None);
        assert_eq!(g.nearest(-5.24, 0.0), Some((0, 4)));
    }

    #[test]
    fn sample_range_covers_rectangle() {
        let g = GridSpec::centred(10.0, 10.0, 1.0);
        let (xs, ys) = g.sample_range([-0.5, 1.0], [1.5, 2.0]).expect("inside");
        assert_eq!(xs, 5..7);
        assert_eq!(ys, 6..8);
        assert!(g.sample_range([20.0, 20.0], [30.0, 30.0]).is_none());
    }
}
