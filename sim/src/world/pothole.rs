//! Potholes: shallow elliptic bowls pressed into the driven surface of a road, where rain
//! stands. Off-road puddles are mostly on the track, in ruts and holes a vehicle drives
//! through (RELLIS-3D's puddles are), while the puddles of [`crate::world::puddle`] lie in the
//! relief's depressions, off the road, which a drive on the road rarely sees.
//!
//! Each hole is placed at a random point of a road's centreline, offset across the road,
//! aligned with it; [`carve`] lowers the surface by `depth * (1 - s^2)^2` (`s` the elliptic
//! radius, 1 on the rim, so the bowl meets the road without a step), and [`water`] fills each
//! bowl from its lowest sample up to a fraction of its depth, never beyond the bowl: the same
//! invariants as the relief's puddles (a flat surface, every dry neighbour at or above it).

use std::collections::VecDeque;
use std::ops::Range;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::grid::GridSpec;
use crate::scenario::spec::RoadSpec;
use crate::world::puddle::{Puddles, neighbours};
use crate::world::road::Road;

/// How high water stands in a hole, as a fraction of its depth (below the spill level).
pub const WATER_FRACTION: f32 = 0.7;

/// One pothole.
#[derive(Clone, Debug, PartialEq)]
pub struct Pothole {
    /// Centre, world metres.
    pub centre: [f32; 2],
    /// Unit direction of the road at the hole.
    pub along: [f32; 2],
    /// Semi-axis along the road, metres.
    pub half_length_m: f32,
    /// Semi-axis across the road, metres.
    pub half_width_m: f32,
    /// Depth at the centre, metres.
    pub depth_m: f32,
}

impl Pothole {
    /// The bowl's depth below the road surface at `p` (0 outside the ellipse).
    pub fn depth_at(&self, p: [f32; 2]) -> f32 {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1]];
        let u = d[0] * self.along[0] + d[1] * self.along[1];
        let v = -d[0] * self.along[1] + d[1] * self.along[0];
        let s2 = (u / self.half_length_m).powi(2) + (v / self.half_width_m).powi(2);
        if s2 >= 1.0 {
            0.0
        } else {
            self.depth_m * (1.0 - s2) * (1.0 - s2)
        }
    }

    /// The samples of `grid` whose square around the centre holds the ellipse (`None` where
    /// it lies outside the grid): every sample [`Pothole::depth_at`] can lower.
    pub fn footprint(&self, grid: &GridSpec) -> Option<(Range<usize>, Range<usize>)> {
        let r = self.half_length_m.max(self.half_width_m);
        let c = self.centre;
        grid.sample_range([c[0] - r, c[1] - r], [c[0] + r, c[1] + r])
    }

    /// The footprint's samples as grid indices with their positions.
    fn samples(&self, grid: &GridSpec) -> impl Iterator<Item = (usize, [f32; 2])> + '_ {
        let (xs, ys) = self.footprint(grid).unwrap_or((0..0, 0..0));
        let grid = *grid;
        ys.flat_map(move |iy| xs.clone().map(move |ix| (grid.index(ix, iy), grid.position(ix, iy))))
    }
}

/// Places `spec.potholes_per_km` holes per kilometre of every road (rounded per road), the
/// centres within the driven surface and half the shoulder.
pub fn place(roads: &[Road], spec: &RoadSpec, rng: &mut ChaCha8Rng) -> Vec<Pothole> {
    let mut holes = Vec::new();
    if spec.potholes_per_km <= 0.0 {
        return holes;
    }
    let hw = spec.width_m * 0.5;
    let lateral = hw + 0.5 * spec.shoulder_m;
    for road in roads {
        let n = road.centreline.len();
        if n < 2 {
            continue;
        }
        let count = (road.length_m() / 1000.0 * spec.potholes_per_km).round() as usize;
        for _ in 0..count {
            let k = rng.random_range(0..n);
            let (a, b) = if road.closed {
                ((k + n - 1) % n, (k + 1) % n)
            } else {
                (k.saturating_sub(1), (k + 1).min(n - 1))
            };
            let (pa, pb) = (road.centreline[a], road.centreline[b]);
            let len = ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt().max(1e-6);
            let along = [(pb[0] - pa[0]) / len, (pb[1] - pa[1]) / len];
            let offset: f32 = rng.random_range(-lateral..=lateral);
            let c = road.centreline[k];
            holes.push(Pothole {
                centre: [c[0] - along[1] * offset, c[1] + along[0] * offset],
                along,
                half_length_m: rng.random_range(1.0..3.5),
                half_width_m: rng.random_range(0.6f32..1.8).min(hw.max(0.6)),
                depth_m: rng.random_range(0.10..0.25),
            });
        }
    }
    holes
}

/// Lowers `heights` by the holes (the deepest where two overlap); returns, per sample, the
/// index of the hole that set its depth (`u32::MAX` where none did).
pub fn carve(heights: &mut [f32], grid: &GridSpec, holes: &[Pothole]) -> Vec<u32> {
    let mut owner = vec![u32::MAX; grid.len()];
    let mut depth = vec![0.0f32; grid.len()];
    for (k, hole) in holes.iter().enumerate() {
        for (i, p) in hole.samples(grid) {
            let d = hole.depth_at(p);
            if d > depth[i] {
                depth[i] = d;
                owner[i] = k as u32;
            }
        }
    }
    for (h, d) in heights.iter_mut().zip(&depth) {
        *h -= d;
    }
    owner
}

/// The water in the holes: from each hole's lowest sample, the 4-connected samples below its
/// level, `bottom + WATER_FRACTION * depth`, or, where water that high would leave the hole's
/// own samples (`owner`, from [`carve`]: a hole on a grade, or cut into an embankment's
/// side), the highest level that stays inside, found by bisection. The water is thus
/// enclosed by the hole's own dry samples, at one flat level (the holes own disjoint samples,
/// so no two waters meet).
pub fn water(heights: &[f32], grid: &GridSpec, holes: &[Pothole], owner: &[u32]) -> Puddles {
    let n = grid.len();
    let mut mask = vec![false; n];
    let mut level_m = vec![0.0f32; n];
    let mut scratch = Flood {
        seen: vec![false; n],
        queue: VecDeque::new(),
        component: Vec::new(),
    };
    for (k, hole) in holes.iter().enumerate() {
        let inside = |i: usize| owner[i] == k as u32;
        // The hole's lowest own sample (the first in grid order among equals).
        let Some(b) = hole
            .samples(grid)
            .map(|(i, _)| i)
            .filter(|&i| inside(i))
            .reduce(|j, i| if heights[i] < heights[j] { i } else { j })
        else {
            continue;
        };
        let mut level = heights[b] + WATER_FRACTION * hole.depth_m;
        if !scratch.run(heights, grid, b, level, &inside) {
            // Bisect between the bottom (nothing) and the wanted level (escapes).
            let (mut lo, mut hi) = (heights[b], level);
            for _ in 0..20 {
                let mid = 0.5 * (lo + hi);
                if scratch.run(heights, grid, b, mid, &inside) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            level = lo;
            if level <= heights[b] || !scratch.run(heights, grid, b, level, &inside) {
                continue;
            }
        }
        for &c in &scratch.component {
            mask[c] = true;
            level_m[c] = level;
        }
    }
    Puddles { mask, level_m }
}

/// A breadth-first flood's buffers.
struct Flood {
    seen: Vec<bool>,
    queue: VecDeque<usize>,
    component: Vec<usize>,
}

impl Flood {
    /// Floods from `start` over the 4-connected samples below `level`; true when every one of
    /// them is `inside` (the component is then in `self.component`).
    fn run(
        &mut self,
        heights: &[f32],
        grid: &GridSpec,
        start: usize,
        level: f32,
        inside: &impl Fn(usize) -> bool,
    ) -> bool {
        self.component.clear();
        self.queue.clear();
        self.queue.push_back(start);
        self.seen[start] = true;
        let mut enclosed = true;
        while let Some(c) = self.queue.pop_front() {
            self.component.push(c);
            if !inside(c) {
                enclosed = false;
                break;
            }
            for nb in neighbours(grid, c) {
                if !self.seen[nb] && heights[nb] < level {
                    self.seen[nb] = true;
                    self.queue.push_back(nb);
                }
            }
        }
        for &c in self.component.iter().chain(self.queue.iter()) {
            self.seen[c] = false;
        }
        enclosed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hole(centre: [f32; 2], depth_m: f32) -> Pothole {
        Pothole {
            centre,
            along: [1.0, 0.0],
            half_length_m: 2.0,
            half_width_m: 1.0,
            depth_m,
        }
    }

    #[test]
    fn the_bowl_is_elliptic_and_meets_the_road() {
        let h = hole([0.0, 0.0], 0.1);
        assert_eq!(h.depth_at([0.0, 0.0]), 0.1);
        // On the rim and beyond: no step.
        assert_eq!(h.depth_at([2.0, 0.0]), 0.0);
        assert_eq!(h.depth_at([0.0, 1.0]), 0.0);
        assert_eq!(h.depth_at([0.0, 1.5]), 0.0);
        // Half-way along the long axis: s^2 = 0.25, depth 0.1 * 0.75^2.
        assert!((h.depth_at([1.0, 0.0]) - 0.1 * 0.5625).abs() < 1e-7);
        // The same elliptic radius across: the same depth.
        assert!((h.depth_at([0.0, 0.5]) - h.depth_at([1.0, 0.0])).abs() < 1e-7);
    }

    #[test]
    fn a_hole_in_a_flat_road_holds_flat_water_at_its_fraction() {
        let g = GridSpec::centred(10.0, 10.0, 0.1);
        let mut heights = vec![1.0f32; g.len()];
        let holes = [hole([0.0, 0.0], 0.1)];
        let owner = carve(&mut heights, &g, &holes);
        let w = water(&heights, &g, &holes, &owner);
        let wet: Vec<usize> = (0..g.len()).filter(|&i| w.mask[i]).collect();
        assert!(!wet.is_empty());
        let bottom = heights.iter().cloned().fold(f32::INFINITY, f32::min);
        let level = bottom + WATER_FRACTION * 0.1;
        for &i in &wet {
            assert_eq!(w.level_m[i], level);
            assert!(heights[i] < level);
            assert_ne!(owner[i], u32::MAX, "water stays in the hole");
        }
        // Every dry neighbour of a wet sample is at or above the level.
        for &i in &wet {
            for nb in [i - 1, i + 1, i - g.nx, i + g.nx] {
                assert!(w.mask[nb] || heights[nb] >= level);
            }
        }
        // The wet area: where the bowl is deeper than 30% of its depth, (1 - s^2)^2 > 0.3,
        // an ellipse of area pi a b (1 - sqrt(0.3)) = 2.84 m^2, about 284 samples.
        let area = wet.len() as f32 * 0.01;
        assert!((area - 2.84).abs() < 0.15, "{area} m^2");
    }

    #[test]
    fn a_hole_on_a_steep_road_drains() {
        // A 30% grade: the bowl's downhill rim is far below its centre, so no water stands.
        let g = GridSpec::centred(10.0, 10.0, 0.1);
        let mut heights: Vec<f32> = (0..g.len()).map(|i| 0.3 * g.position(i % g.nx, i / g.nx)[0]).collect();
        let holes = [hole([0.0, 0.0], 0.1)];
        let owner = carve(&mut heights, &g, &holes);
        let w = water(&heights, &g, &holes, &owner);
        assert!(w.mask.iter().all(|&m| !m));
    }

    #[test]
    fn placement_is_on_the_road_and_seeded() {
        let spec = RoadSpec {
            potholes_per_km: 100.0,
            ..RoadSpec::default()
        };
        let road = Road {
            kind: spec.kind,
            centreline: (0..401).map(|k| [k as f32 * 0.5 - 100.0, 3.0]).collect(),
            profile_m: vec![0.0; 401],
            closed: false,
            width_m: spec.width_m,
        };
        let roads = [road];
        let a = place(&roads, &spec, &mut crate::rng::stream(1, crate::rng::Stream::Potholes));
        let b = place(&roads, &spec, &mut crate::rng::stream(1, crate::rng::Stream::Potholes));
        assert_eq!(a, b);
        // 200 m of road at 100 per km.
        assert_eq!(a.len(), 20);
        let reach = spec.width_m * 0.5 + 0.5 * spec.shoulder_m;
        for h in &a {
            assert!((h.centre[1] - 3.0).abs() <= reach + 1e-4, "{h:?}");
            assert_eq!(h.along, [1.0, 0.0]);
        }
        let none = RoadSpec::default();
        assert!(place(&roads, &none, &mut crate::rng::stream(1, crate::rng::Stream::Potholes)).is_empty());
    }
}
