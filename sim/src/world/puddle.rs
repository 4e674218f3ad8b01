//! Puddles: flat water in local depressions.
//!
//! The depressions come from a priority flood (Barnes et al. 2014, with a FIFO queue for pit
//! cells); no crate on the registry does this on our grid layout, so it is written here. The
//! filled surface `fill` is unique, and two facts about it make puddles correct by
//! construction: 4-adjacent samples that are both below `fill` share the same `fill`, and a
//! sample at `fill` next to one below it is at least as high as that `fill`. Each depression
//! holds water up to `min(fill, bottom + w)`, one depth `w` for the whole world chosen so that
//! the puddle area matches the scenario's coverage; the water surface is flat and every dry
//! neighbour is at or above it.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

use crate::grid::GridSpec;
use crate::world::noise_field::threshold_for_top;

/// The result: which samples are under water and the water level of each.
#[derive(Clone, Debug)]
pub struct Puddles {
    /// True for samples under water.
    pub mask: Vec<bool>,
    /// Water level of each wet sample, metres (0 for dry samples).
    pub level_m: Vec<f32>,
}

/// Orders f32 values as u32 keys (total order, negative values first).
#[inline]
fn key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 { !b } else { b | 0x8000_0000 }
}

/// The 4-neighbours of sample `i` inside the grid.
pub(crate) fn neighbours(grid: &GridSpec, i: usize) -> impl Iterator<Item = usize> {
    let (nx, ny) = (grid.nx, grid.ny);
    let (ix, iy) = (i % nx, i / nx);
    [
        (ix > 0).then(|| i - 1),
        (ix + 1 < nx).then(|| i + 1),
        (iy > 0).then(|| i - nx),
        (iy + 1 < ny).then(|| i + nx),
    ]
    .into_iter()
    .flatten()
}

/// The depression-filled surface: water drains off the world's edge.
pub fn priority_flood(heights: &[f32], grid: &GridSpec) -> Vec<f32> {
    let n = grid.len();
    let mut fill = heights.to_vec();
    let mut closed = vec![false; n];
    let mut open: BinaryHeap<Reverse<(u32, u32)>> = BinaryHeap::new();
    let mut pit: VecDeque<u32> = VecDeque::new();
    for iy in 0..grid.ny {
        for ix in 0..grid.nx {
            if ix == 0 || iy == 0 || ix + 1 == grid.nx || iy + 1 == grid.ny {
                let i = grid.index(ix, iy);
                closed[i] = true;
                open.push(Reverse((key(heights[i]), i as u32)));
            }
        }
    }
    loop {
        let c = if let Some(c) = pit.pop_front() {
            c as usize
        } else if let Some(Reverse((_, c))) = open.pop() {
            c as usize
        } else {
            break;
        };
        for nb in neighbours(grid, c) {
            if closed[nb] {
                continue;
            }
            closed[nb] = true;
            if heights[nb] <= fill[c] {
                fill[nb] = fill[c];
                pit.push_back(nb as u32);
            } else {
                open.push(Reverse((key(heights[nb]), nb as u32)));
            }
        }
    }
    fill
}

/// Chooses puddles covering `target_fraction` of the grid (or every depression, if they are
/// fewer); `fill` is [`priority_flood`] of `heights`.
///
/// Depressions whose bottom is a sample where `dry` is true (the graded road surface) hold no
/// water: a shallow dip along a road profile would otherwise fill as a one-sample line.
pub fn find_puddles(
    heights: &[f32],
    fill: &[f32],
    grid: &GridSpec,
    target_fraction: f32,
    dry: impl Fn(usize) -> bool,
) -> Puddles {
    let n = grid.len();
    // Label depressions (4-connected samples below `fill`) and find each one's bottom.
    let mut comp = vec![u32::MAX; n];
    let mut bottoms: Vec<f32> = Vec::new();
    let mut queue = VecDeque::new();
    for start in 0..n {
        if comp[start] != u32::MAX || fill[start] <= heights[start] {
            continue;
        }
        let id = bottoms.len() as u32;
        let (mut bottom, mut bottom_at) = (heights[start], start);
        comp[start] = id;
        queue.push_back(start);
        while let Some(c) = queue.pop_front() {
            if heights[c] < bottom {
                (bottom, bottom_at) = (heights[c], c);
            }
            for nb in neighbours(grid, c) {
                if comp[nb] == u32::MAX && fill[nb] > heights[nb] {
                    comp[nb] = id;
                    queue.push_back(nb);
                }
            }
        }
        bottoms.push(if dry(bottom_at) { f32::NAN } else { bottom });
    }
    // Depth above the bottom of one's own depression; the shallowest `target` samples get wet.
    let wet_candidates: Vec<usize> = (0..n)
        .filter(|&i| comp[i] != u32::MAX && !bottoms[comp[i] as usize].is_nan())
        .collect();
    let neg_elevation: Vec<f32> = wet_candidates
        .iter()
        .map(|&i| -(heights[i] - bottoms[comp[i] as usize]))
        .collect();
    let target = (target_fraction as f64 * n as f64).round() as usize;
    let mut mask = vec![false; n];
    let mut level_m = vec![0.0f32; n];
    let Some(threshold) = threshold_for_top(&neg_elevation, target) else {
        return Puddles { mask, level_m };
    };
    // Water depth w: samples less than w above their depression's bottom are wet (w is
    // infinite when every depression sample is wanted: then water stands at `fill`).
    let w = -threshold;
    for (k, &i) in wet_candidates.iter().enumerate() {
        if neg_elevation[k] > threshold {
            mask[i] = true;
            level_m[i] = fill[i].min(bottoms[comp[i] as usize] + w);
        }
    }
    Puddles { mask, level_m }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_order_like_floats() {
        let vals = [-3.5f32, -0.0, 0.0, 1e-9, 2.0, 100.0];
        for w in vals.windows(2) {
            assert!(key(w[0]) <= key(w[1]), "{w:?}");
        }
    }

    #[test]
    fn a_bowl_fills_to_its_rim() {
        // 5x5 grid: rim at height 1, one pit sample at 0 inside a ring at 0.5.
        let g = GridSpec::centred(4.0, 4.0, 1.0);
        let mut h = vec![1.0f32; g.len()];
        for iy in 1..4 {
            for ix in 1..4 {
                h[g.index(ix, iy)] = 0.5;
            }
        }
        h[g.index(2, 2)] = 0.0;
        let fill = priority_flood(&h, &g);
        assert!(fill.iter().all(|&f| f == 1.0));
        // A tiny target wets the bottom only, at a flat level below the ring.
        let p = find_puddles(&h, &fill, &g, 1.0 / 25.0, |_| false);
        assert_eq!(p.mask.iter().filter(|&&m| m).count(), 1);
        assert!(p.mask[g.index(2, 2)]);
        assert!(p.level_m[g.index(2, 2)] <= 0.5);
    }
}
