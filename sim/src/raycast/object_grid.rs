//! A 2D bucket grid over the objects' primitives, for the LiDAR's per-column candidate lists:
//! the rays of one column share an origin and (nearly) one azimuth, so the primitives they can
//! hit are gathered once per column along that line, sorted by distance, and each ray then
//! tests them in order until the nearest hit so far is closer than the next candidate.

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
