//! Terrain heights: fractal relief, the road corridor cut into it, micro-relief by material.

use rayon::prelude::*;

use crate::class::Class;
use crate::grid::GridSpec;
use crate::rng::{Stream, field_seed};
use crate::scenario::spec::{MicroReliefSpec, ReliefSpec};
use crate::world::noise_field::{Fbm, normalise};
use crate::world::road::RoadField;

/// Width over which the terrain blends from the road's edge back to natural relief, metres.
pub const ROAD_BLEND_M: f32 = 6.0;

/// Large-scale relief over the grid, metres (zero mean, the scenario's standard deviation).
pub fn base_relief(spec: &ReliefSpec, grid: &GridSpec, seed: u64) -> Vec<f32> {
    if spec.amplitude_m == 0.0 {
        return vec![0.0; grid.len()];
    }
    let fbm = Fbm::new(
        field_seed(seed, Stream::Relief, 0),
        spec.wavelength_m,
        spec.octaves,
        spec.persistence,
    );
    let mut h = fbm.sample_grid(grid);
    normalise(&mut h, spec.amplitude_m);
    h
}

/// Bilinear height on the raw grid (used before the collider exists).
pub fn bilinear(heights: &[f32], grid: &GridSpec, x: f32, y: f32) -> f32 {
    let (gx, gy) = grid.to_grid(x, y);
    let gx = gx.clamp(0.0, (grid.nx - 1) as f32);
    let gy = gy.clamp(0.0, (grid.ny - 1) as f32);
    let (ix, iy) = (
        (gx.floor() as usize).min(grid.nx - 2),
        (gy.floor() as usize).min(grid.ny - 2),
    );
    let (u, v) = (gx - ix as f32, gy - iy as f32);
    let h = |i, j| heights[grid.index(i, j)];
    let a = h(ix, iy) * (1.0 - u) + h(ix + 1, iy) * u;
    let b = h(ix, iy + 1) * (1.0 - u) + h(ix + 1, iy + 1) * u;
    a * (1.0 - v) + b * v
}

/// Cuts and fills the corridor of every road: flat across the driven width and shoulders,
/// blending back to the natural relief over `ROAD_BLEND_M`.
pub fn stamp_roads(heights: &mut [f32], field: &RoadField, half_width_m: f32, shoulder_m: f32) {
    let flat = half_width_m + shoulder_m;
    heights.par_iter_mut().enumerate().for_each(|(i, h)| {
        let d = field.distance_m[i];
        if !d.is_finite() {
            return;
        }
        let road_h = field.height_m[i];
        if d <= flat {
            *h = road_h;
        } else if d < flat + ROAD_BLEND_M {
            let t = (d - flat) / ROAD_BLEND_M;
            let w = t * t * (3.0 - 2.0 * t);
            *h = road_h * (1.0 - w) + *h * w;
        }
    });
}

/// Peak micro-relief of a ground material, metres, and its wavelength, metres.
fn micro_of(spec: &MicroReliefSpec, class: Class) -> (f32, f32) {
    match class {
        Class::Road => (spec.road_m, 2.0),
        Class::Grass => (spec.grass_m, 0.9),
        Class::Dirt => (spec.dirt_m, 1.2),
        Class::Rubble => (spec.rubble_m, 0.45),
        Class::Void => (spec.void_m, 1.0),
        _ => (0.0, 1.0),
    }
}

/// Adds micro-relief by material. It is never negative, so no sample drops below a puddle's
/// water level, and puddles themselves stay flat. The amplitude is blurred across material
/// boundaries so that a patch edge is a slope rather than a step.
pub fn add_micro_relief(heights: &mut [f32], ground: &[Class], grid: &GridSpec, spec: &MicroReliefSpec, seed: u64) {
    let fine = Fbm::new(field_seed(seed, Stream::Micro, 0), 1.0, 3, 0.5);
    let mut amplitude: Vec<f32> = ground.par_iter().map(|&c| micro_of(spec, c).0).collect();
    let mut wavelength: Vec<f32> = ground.par_iter().map(|&c| micro_of(spec, c).1).collect();
    let radius = ((0.6 / grid.cell_size_m).round() as usize).max(1);
    box_blur(&mut amplitude, grid, radius);
    box_blur(&mut wavelength, grid, radius);
    heights.par_chunks_mut(grid.nx).enumerate().for_each(|(iy, row)| {
        for (ix, h) in row.iter_mut().enumerate() {
            let i = grid.index(ix, iy);
            if ground[i] == Class::Puddle {
                continue;
            }
            let [x, y] = grid.position(ix, iy);
            let s = 1.0 / wavelength[i];
            let n = fine.get(x * s, y * s); // roughly in [-1, 1]
            *h += amplitude[i] * (0.5 + 0.5 * n).clamp(0.0, 1.0);
        }
    });
}

/// Separable box blur of radius `r` samples (two passes of running sums, O(n)).
pub fn box_blur(values: &mut [f32], grid: &GridSpec, r: usize) {
    let (nx, ny) = (grid.nx, grid.ny);
    values.par_chunks_mut(nx).for_each(|row| blur_line(row, r));
    let mut transposed = vec![0.0f32; values.len()];
    for iy in 0..ny {
        for ix in 0..nx {
            transposed[ix * ny + iy] = values[iy * nx + ix];
        }
    }
    transposed.par_chunks_mut(ny).for_each(|col| blur_line(col, r));
    for iy in 0..ny {
        for ix in 0..nx {
            values[iy * nx + ix] = transposed[ix * ny + iy];
        }
    }
}

fn blur_line(line: &mut [f32], r: usize) {
    let n = line.len();
    let mut prefix = vec![0.0f64; n + 1];
    for (i, &v) in line.iter().enumerate() {
        prefix[i + 1] = prefix[i] + v as f64;
    }
    for (i, v) in line.iter_mut().enumerate() {
        let (a, b) = (i.saturating_sub(r), (i + r + 1).min(n));
        *v = ((prefix[b] - prefix[a]) / (b - a) as f64) as f32;
    }
}
