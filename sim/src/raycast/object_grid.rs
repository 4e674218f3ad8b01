//! A 2D bucket grid over the objects' primitives, for the LiDAR's per-column candidate lists:
//! the rays of one column share an origin and (nearly) one azimuth, so the primitives they can
//! hit are gathered once per column along that line, sorted by distance, and each ray then
//! tests them in order until the nearest hit so far is closer than the next candidate.
//!
//! Tried and not kept (2026-12-23, forest bench, Zen 3): testing a ray's candidates eight at
//! a time, their boxes laid out one array per field so that the slab tests and the stopping
//! rules vectorise (only the flagged ones then taking the step one by one; the same hits):
//! 27.1-31.6 ms against 26.6-36.1 ms for the step-by-step walk, alternated; the per-ray lists
//! are short (about 9 slab tests a ray) and the batches did not pay for themselves.

use parry3d::bounding_volume::Aabb;
use parry3d::math::Vector;

/// Bucket side, metres.
const CELL_M: f32 = 2.0;

/// Primitives bucketed by the cells their bounding boxes overlap.
#[derive(Clone, Debug, Default)]
pub struct PrimitiveGrid {
    origin: [f32; 2],
    nx: usize,
    ny: usize,
    /// Bucket b holds `leaves[starts[b]..starts[b + 1]]` (one allocation for all buckets).
    starts: Vec<u32>,
    leaves: Vec<u32>,
}

/// A primitive a column's rays may hit: its box and its distance along the column's azimuth.
#[derive(Clone, Copy, Debug)]
pub struct Candidate {
    /// Where the box starts along the azimuth line, metres from the origin.
    pub s0: f32,
    pub aabb: Aabb,
    pub leaf: u32,
    /// Highest box top of this and every later candidate: a rising ray above it is done.
    pub zmax_from_here: f32,
}

/// A ray as the candidates of its column see it: the column's unit horizontal line `u`, the
/// ray's run along it per metre of ray (`h`, above 0), and how far along it the ray's origin
/// lies from the origin the candidates were gathered from.
#[derive(Clone, Copy, Debug)]
pub struct CandidateRay {
    pub u: [f32; 2],
    pub h: f32,
    pub s_offset_m: f32,
    /// Whether the ray's origin lies inside the terrain's grid above its surface
    /// (`TerrainRaycaster::above_surface`).
    pub origin_above_terrain: bool,
}

/// Per-thread scratch of candidate gathering.
#[derive(Debug, Default)]
pub struct ColumnScratch {
    stamps: Vec<u32>,
    generation: u32,
    pub candidates: Vec<Candidate>,
}

impl PrimitiveGrid {
    /// Buckets the given boxes over the world rectangle.
    pub fn build(aabbs: &[Aabb], min: [f32; 2], max: [f32; 2]) -> PrimitiveGrid {
        let nx = (((max[0] - min[0]) / CELL_M).ceil() as usize).max(1);
        let ny = (((max[1] - min[1]) / CELL_M).ceil() as usize).max(1);
        let mut buckets = vec![Vec::new(); nx * ny];
        let cell = |v: f32, o: f32, n: usize| (((v - o) / CELL_M).max(0.0) as usize).min(n - 1);
        for (k, a) in aabbs.iter().enumerate() {
            for by in cell(a.mins.y, min[1], ny)..=cell(a.maxs.y, min[1], ny) {
                for bx in cell(a.mins.x, min[0], nx)..=cell(a.maxs.x, min[0], nx) {
                    buckets[by * nx + bx].push(k as u32);
                }
            }
        }
        let mut starts = Vec::with_capacity(buckets.len() + 1);
        starts.push(0u32);
        for b in &buckets {
            starts.push(starts.last().copied().unwrap_or(0) + b.len() as u32);
        }
        PrimitiveGrid {
            origin: min,
            nx,
            ny,
            starts,
            leaves: buckets.concat(),
        }
    }

    /// Gathers, sorted by `s0`, every primitive whose box may meet a ray from within `pad_m`
    /// (horizontally) of `origin` whose horizontal part runs along the unit `u` and strays from
    /// it by at most `lateral_per_m` metres per metre, up to `max_s_m` along `u`.
    #[allow(clippy::too_many_arguments)]
    pub fn gather(
        &self,
        aabbs: &[Aabb],
        origin: Vector,
        u: [f32; 2],
        lateral_per_m: f32,
        max_s_m: f32,
        pad_m: f32,
        scratch: &mut ColumnScratch,
    ) {
        if scratch.stamps.len() != aabbs.len() {
            scratch.stamps = vec![0; aabbs.len()];
            scratch.generation = 0;
        }
        scratch.generation = scratch.generation.wrapping_add(1);
        if scratch.generation == 0 {
            scratch.stamps.iter_mut().for_each(|s| *s = 0);
            scratch.generation = 1;
        }
        let generation = scratch.generation;
        scratch.candidates.clear();
        let step = CELL_M * 0.5;
        let steps = (max_s_m / step).ceil() as usize + 1;
        // [x0, x1, y0, y1] of the previous step's window (none yet).
        let mut window_done = [1, 0, 1, 0];
        for k in 0..=steps {
            let s = (k as f32 * step).min(max_s_m);
            let (px, py) = (origin.x + u[0] * s, origin.y + u[1] * s);
            // Half a step along the line either way, plus the lateral spread.
            let r = step * 0.5 + lateral_per_m * s + pad_m + 1e-3;
            // Truncation after the clamp at 0 is the floor here (and no libm call).
            let x0 = ((px - r - self.origin[0]) / CELL_M).max(0.0) as usize;
            let y0 = ((py - r - self.origin[1]) / CELL_M).max(0.0) as usize;
            let x1 = (((px + r - self.origin[0]) / CELL_M).max(0.0) as usize).min(self.nx - 1);
            let y1 = (((py + r - self.origin[1]) / CELL_M).max(0.0) as usize).min(self.ny - 1);
            if x0 > x1 || y0 > y1 {
                continue;
            }
            let window = [x0, x1, y0, y1];
            for by in y0..=y1 {
                for bx in x0..=x1 {
                    // The previous window's buckets are done (the stamps would skip their
                    // entries one by one).
                    if (window_done[0]..=window_done[1]).contains(&bx)
                        && (window_done[2]..=window_done[3]).contains(&by)
                    {
                        continue;
                    }
                    let bucket = by * self.nx + bx;
                    for &leaf in &self.leaves[self.starts[bucket] as usize..self.starts[bucket + 1] as usize] {
                        let stamp = &mut scratch.stamps[leaf as usize];
                        if *stamp == generation {
                            continue;
                        }
                        *stamp = generation;
                        let a = aabbs[leaf as usize];
                        // Nearest point of the box along u.
                        let s0 = [a.mins.x, a.maxs.x]
                            .iter()
                            .flat_map(|&x| [a.mins.y, a.maxs.y].map(|y| (x - origin.x) * u[0] + (y - origin.y) * u[1]))
                            .fold(f32::INFINITY, f32::min);
                        scratch.candidates.push(Candidate {
                            s0,
                            aabb: a,
                            leaf,
                            zmax_from_here: a.maxs.z,
                        });
                    }
                }
            }
            window_done = window;
        }
        scratch
            .candidates
            .sort_by(|a, b| a.s0.total_cmp(&b.s0).then(a.leaf.cmp(&b.leaf)));
        let mut zmax = f32::NEG_INFINITY;
        for c in scratch.candidates.iter_mut().rev() {
            zmax = zmax.max(c.aabb.maxs.z);
            c.zmax_from_here = zmax;
        }
    }
}

/// Whether a ray from `origin` whose horizontal part runs along the unit `u` and strays from
/// it by at most `lateral_per_m` metres per metre (forwards only) may meet `aabb`: false only
/// when a vertical plane separates the box from every such ray (all four corners of its
/// footprint behind the origin, or beyond one edge of the wedge by more than a centimetre).
/// Lets a LiDAR column skip the actors on the other sides of the vehicle. (Narrowing a
/// chunk's object candidates to each column's own wedge the same way halved the slab tests of
/// the forest bench's scan, 1.19 M to 0.60 M, and saved no time: not done.)
pub fn box_may_meet_wedge(aabb: &Aabb, origin: Vector, u: [f32; 2], lateral_per_m: f32) -> bool {
    const MARGIN_M: f32 = 0.01;
    let (mut behind, mut left, mut right) = (true, true, true);
    for x in [aabb.mins.x, aabb.maxs.x] {
        for y in [aabb.mins.y, aabb.maxs.y] {
            let (dx, dy) = (x - origin.x, y - origin.y);
            let s = dx * u[0] + dy * u[1];
            let d = dx * u[1] - dy * u[0];
            behind &= s < -MARGIN_M;
            left &= d > lateral_per_m * s.max(0.0) + MARGIN_M;
            right &= d < -lateral_per_m * s.max(0.0) - MARGIN_M;
        }
    }
    !(behind || left || right)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn unit_box(cx: f32, cy: f32) -> Aabb {
        Aabb::new(
            Vector::new(cx - 0.5, cy - 0.5, 0.0),
            Vector::new(cx + 0.5, cy + 0.5, 2.0),
        )
    }

    #[test]
    fn a_box_is_left_out_only_beside_or_behind_the_wedge() {
        let o = Vector::new(0.0, 0.0, 1.0);
        let along_x = [1.0, 0.0];
        // Ahead on the line, and ahead within the spread (10 m out, 1 m aside: 0.05 per metre
        // reaches 0.5 m, the box's near edge).
        assert!(box_may_meet_wedge(&unit_box(10.0, 0.0), o, along_x, 0.0));
        assert!(box_may_meet_wedge(&unit_box(10.0, 1.0), o, along_x, 0.05));
        // Beside the wedge on either side: 10 m out, 2 m aside, spread 0.1 reaches 1 m < 1.5 m.
        assert!(!box_may_meet_wedge(&unit_box(10.0, 2.0), o, along_x, 0.1));
        assert!(!box_may_meet_wedge(&unit_box(10.0, -2.0), o, along_x, 0.1));
        // A spread of 0.2 reaches 2 m there: the box's near edge is inside.
        assert!(box_may_meet_wedge(&unit_box(10.0, 2.0), o, along_x, 0.2));
        // Behind, and a box around the origin (which every ray starts in).
        assert!(!box_may_meet_wedge(&unit_box(-3.0, 0.0), o, along_x, 0.5));
        assert!(box_may_meet_wedge(&unit_box(0.0, 0.0), o, along_x, 0.0));
        // The same box seen along the other diagonal.
        let diagonal = [std::f32::consts::FRAC_1_SQRT_2, std::f32::consts::FRAC_1_SQRT_2];
        assert!(box_may_meet_wedge(&unit_box(7.0, 7.0), o, diagonal, 0.0));
        assert!(!box_may_meet_wedge(&unit_box(7.0, -7.0), o, diagonal, 0.5));
    }

    #[test]
    fn no_ray_of_the_wedge_enters_a_box_it_leaves_out() {
        // Random boxes and random rays inside random wedges: whenever a ray's horizontal path
        // crosses a box's footprint, the box was kept.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut crossed = 0;
        for _ in 0..20_000 {
            let o = Vector::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), 0.0);
            let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            let u = [a.cos(), a.sin()];
            let lateral: f32 = rng.random_range(0.0..0.3);
            let w = rng.random_range(-lateral..=lateral);
            let dir = [u[0] - w * u[1], u[1] + w * u[0]];
            let (cx, cy) = (rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
            let half = rng.random_range(0.1..3.0);
            let b = Aabb::new(
                Vector::new(cx - half, cy - half, 0.0),
                Vector::new(cx + half, cy + half, 1.0),
            );
            // The 2D slab test of the ray (forwards) against the footprint.
            let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
            for (k, (lo, hi)) in [(b.mins.x, b.maxs.x), (b.mins.y, b.maxs.y)].into_iter().enumerate() {
                let (p, d) = ([o.x, o.y][k], dir[k]);
                if d.abs() < 1e-9 {
                    if p < lo || p > hi {
                        t1 = -1.0;
                    }
                    continue;
                }
                let (x, y) = ((lo - p) / d, (hi - p) / d);
                t0 = t0.max(x.min(y));
                t1 = t1.min(x.max(y));
            }
            if t0 <= t1 {
                crossed += 1;
                assert!(box_may_meet_wedge(&b, o, u, lateral), "{b:?} {o:?} {u:?} {lateral} {w}");
            }
        }
        assert!(crossed > 500, "{crossed} crossings");
    }
}
