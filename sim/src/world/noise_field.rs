//! Seeded fractal noise fields over the world grid.
//!
//! Perlin noise comes from the `noise` crate; this file only sums octaves, normalises and
//! evaluates over the grid in parallel (rows are independent, so the result does not depend on
//! the thread count).

use noise::{NoiseFn, Perlin};
use rayon::prelude::*;

use crate::grid::GridSpec;

/// Fractal Brownian motion: octaves of Perlin noise, each half the wavelength of the last.
#[derive(Clone, Debug)]
pub struct Fbm {
    octaves: Vec<(Perlin, f64, f64)>, // (noise, frequency 1/m, amplitude)
    offset: [f64; 2],
}

impl Fbm {
    /// `wavelength_m` is that of the first octave; `persistence` the amplitude ratio.
    pub fn new(seed: u64, wavelength_m: f32, octaves: u32, persistence: f32) -> Fbm {
        let mut amplitude = 1.0;
        let mut frequency = 1.0 / wavelength_m as f64;
        let mut list = Vec::new();
        for k in 0..octaves.max(1) {
            let octave_seed = (crate::rng::mix(seed, k as u64) & 0xffff_ffff) as u32;
            list.push((Perlin::new(octave_seed), frequency, amplitude));
            amplitude *= persistence as f64;
            frequency *= 2.0;
        }
        // An offset keeps lattice points (where Perlin is 0) away from the world origin.
        let offset = [
            (crate::rng::mix(seed, 1001) % 10_000) as f64 + 0.37,
            (crate::rng::mix(seed, 1002) % 10_000) as f64 + 0.61,
        ];
        Fbm { octaves: list, offset }
    }

    /// The raw (unnormalised) value at a world point.
    #[inline]
    pub fn get(&self, x: f32, y: f32) -> f32 {
        let mut sum = 0.0;
        for (perlin, f, a) in &self.octaves {
            sum += a * perlin.get([x as f64 * f + self.offset[0], y as f64 * f + self.offset[1]]);
        }
        sum as f32
    }

    /// Wavelength of the finest octave, metres.
    pub fn finest_wavelength_m(&self) -> f32 {
        self.octaves.last().map_or(f32::INFINITY, |o| (1.0 / o.1) as f32)
    }

    /// The field over `grid`, evaluated on a coarser lattice (at least `per_wavelength`
    /// lattice points per wavelength of the finest octave) and interpolated bilinearly:
    /// the same field for a fraction of the noise evaluations. Material patches use it; the
    /// relief, whose slopes the sensors see, uses [`Fbm::sample_grid`].
    pub fn sample_grid_smooth(&self, grid: &GridSpec, per_wavelength: f32) -> Vec<f32> {
        let step = ((self.finest_wavelength_m() / per_wavelength / grid.cell_size_m).floor() as usize).max(1);
        if step == 1 {
            return self.sample_grid(grid);
        }
        let coarse = GridSpec {
            nx: (grid.nx - 1).div_ceil(step) + 1,
            ny: (grid.ny - 1).div_ceil(step) + 1,
            cell_size_m: grid.cell_size_m * step as f32,
            origin_m: grid.origin_m,
        };
        let lattice = self.sample_grid(&coarse);
        let mut out = vec![0.0f32; grid.len()];
        out.par_chunks_mut(grid.nx).enumerate().for_each(|(iy, row)| {
            let (cy, fy) = (iy / step, (iy % step) as f32 / step as f32);
            let cy1 = (cy + 1).min(coarse.ny - 1);
            for (ix, v) in row.iter_mut().enumerate() {
                let (cx, fx) = (ix / step, (ix % step) as f32 / step as f32);
                let cx1 = (cx + 1).min(coarse.nx - 1);
                let l = |x, y| lattice[coarse.index(x, y)];
                let a = l(cx, cy) * (1.0 - fx) + l(cx1, cy) * fx;
                let b = l(cx, cy1) * (1.0 - fx) + l(cx1, cy1) * fx;
                *v = a * (1.0 - fy) + b * fy;
            }
        });
        out
    }

    /// The field over every sample of `grid`, row-major.
    pub fn sample_grid(&self, grid: &GridSpec) -> Vec<f32> {
        let mut out = vec![0.0f32; grid.len()];
        out.par_chunks_mut(grid.nx).enumerate().for_each(|(iy, row)| {
            for (ix, v) in row.iter_mut().enumerate() {
                let [x, y] = grid.position(ix, iy);
                *v = self.get(x, y);
            }
        });
        out
    }
}

/// Rescales `values` in place to zero mean and the given standard deviation.
pub fn normalise(values: &mut [f32], std_dev: f32) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = values.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let scale = if var > 0.0 { std_dev as f64 / var.sqrt() } else { 0.0 };
    values
        .par_iter_mut()
        .for_each(|v| *v = ((*v as f64 - mean) * scale) as f32);
}

/// The value `v` such that exactly `count` of `values` are strictly above it (ties broken by
/// taking fewer), or `None` when `count` is 0. Used to hit coverage fractions exactly.
pub fn threshold_for_top(values: &[f32], count: usize) -> Option<f32> {
    if count == 0 || values.is_empty() {
        return None;
    }
    if count >= values.len() {
        return Some(f32::NEG_INFINITY);
    }
    let mut copy = values.to_vec();
    let k = values.len() - count - 1;
    let (_, kth, _) = copy.select_nth_unstable_by(k, f32::total_cmp);
    Some(*kth)
}
