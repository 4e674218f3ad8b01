//! A fast ray caster for the terrain heightfield: a min-max height pyramid walked front to
//! back with a DDA per level, exact triangle tests only in the leaf cells that the ray's
//! height range reaches.
//!
//! parry's own `HeightField` cast walks every cell under the ray (0.13 Mrays/s per thread on a
//! 0.1 m world). No crate on the registry offers a hierarchical heightfield cast, so this is
//! ours. It hits the same triangles as parry's (the cell split along the diagonal from
//! (ix+1, iy) to (ix, iy+1)) and implements parry's [`RayCast`], so it answers like any other
//! shape. Its local frame is the world frame (z up): no Y-up conversion.
//!
//! Where the two differ, parry is the one that misses: its cell walk loses rays whose origin
//! lies exactly on a grid line and that head towards lower indices (about half the rays of a
//! scan from such a point), and a vertical ray exactly through a vertex. Both cases are tested
//! here; the random-ray comparison in `tests/lidar.rs` avoids them.

use parry3d::bounding_volume::Aabb;
use parry3d::math::{Real, Vector};
use parry3d::query::{Ray, RayCast, RayIntersection};
use parry3d::shape::FeatureId;

use crate::grid::GridSpec;

/// Children per side of a pyramid block.
const FANOUT: usize = 8;
/// Height tolerance of the block test, metres: keeps rounding from culling a grazing hit.
const Z_EPS: f32 = 1e-4;

/// Height added above and below the terrain's bounding box, metres.
const AABB_MARGIN_M: f32 = 0.01;
/// Tolerance of the in-triangle test, in cell units.
const UV_EPS: f32 = 1e-5;

/// One pyramid level: min and max height of each block.
#[derive(Clone, Debug)]
struct Level {
    nbx: usize,
    nby: usize,
    /// Block side, in cells.
    cells: usize,
    /// Block side in metres, and its inverse.
    size_m: f32,
    inv_size: f32,
    min_max: Vec<[f32; 2]>,
}

/// Leaf cells per side of a tile of the corner-height store (one level-1 block).
const TILE: usize = FANOUT;

/// The terrain, ready for fast ray casts.
#[derive(Clone, Debug)]
pub struct TerrainRaycaster {
    grid: GridSpec,
    heights: Vec<f32>,
    levels: Vec<Level>,
    /// The four corner heights of every leaf cell, `[h00, h10, h01, h11]`, stored by tiles of
    /// `TILE` x `TILE` cells (row-major inside a tile and across tiles): a walk through a
    /// level-1 block reads 1 KiB, and a cell's test one cache line. The leaf level's min and
    /// max are taken from these rather than stored.
    corners: Vec<[f32; 4]>,
    tiles_x: usize,
    aabb: Aabb,
    /// Steepest gradient of any triangle, metres per metre: the surface's Lipschitz constant.
    max_slope: f32,
}

/// A ray in grid-relative coordinates (origin at sample (0, 0)), for precision.
struct LocalRay {
    o: [f32; 3],
    d: [f32; 3],
    /// The whole ray's interval: leaf tests accept any hit in it, not only in the block's
    /// own interval, so that rounding at a block boundary never loses a hit.
    t_max: f32,
    /// 1 / d per axis (infinite along an axis the ray does not move along).
    inv_d: [f32; 2],
    /// Direction of the DDA steps along x and y.
    step: [isize; 2],
    /// Origin and direction in double precision, for the triangle tests.
    o64: [f64; 3],
    d64: [f64; 3],
}

impl LocalRay {
    fn new(o: [f32; 3], d: [f32; 3], t_max: f32) -> LocalRay {
        let inv = |v: f32| if v != 0.0 { 1.0 / v } else { f32::INFINITY };
        let step = |v: f32| if v > 0.0 { 1 } else { -1 };
        LocalRay {
            o,
            d,
            t_max,
            inv_d: [inv(d[0]), inv(d[1])],
            step: [step(d[0]), step(d[1])],
            o64: o.map(f64::from),
            d64: d.map(f64::from),
        }
    }
}

impl LocalRay {
    #[inline]
    fn at(&self, t: f32, axis: usize) -> f32 {
        self.o[axis] + self.d[axis] * t
    }
}

impl TerrainRaycaster {
    /// Builds the pyramid over the grid's heights.
    pub fn new(grid: GridSpec, heights: &[f32]) -> TerrainRaycaster {
        assert_eq!(heights.len(), grid.len());
        assert!(grid.nx >= 2 && grid.ny >= 2);
        let (cx, cy) = (grid.nx - 1, grid.ny - 1);
        let mut leaf = vec![[0.0f32; 2]; cx * cy];
        let tiles_x = cx.div_ceil(TILE);
        let mut corners = vec![[f32::NAN; 4]; tiles_x * cy.div_ceil(TILE) * TILE * TILE];
        let mut max_slope = 0.0f32;
        for iy in 0..cy {
            for ix in 0..cx {
                let h = [
                    heights[grid.index(ix, iy)],
                    heights[grid.index(ix + 1, iy)],
                    heights[grid.index(ix, iy + 1)],
                    heights[grid.index(ix + 1, iy + 1)],
                ];
                // Triangle A's gradient is (h10 - h00, h01 - h00) / c, B's (h11 - h01, h11 - h10) / c.
                let ga = (h[1] - h[0]).hypot(h[2] - h[0]);
                let gb = (h[3] - h[2]).hypot(h[3] - h[1]);
                max_slope = max_slope.max(ga.max(gb) / grid.cell_size_m);
                leaf[iy * cx + ix] = min_max(&h);
                corners[tiled(tiles_x, ix, iy)] = h;
            }
        }
        let mut levels = vec![Level {
            nbx: cx,
            nby: cy,
            cells: 1,
            size_m: grid.cell_size_m,
            inv_size: 1.0 / grid.cell_size_m,
            min_max: leaf,
        }];
        while levels.last().is_some_and(|l| l.nbx > FANOUT || l.nby > FANOUT) {
            let prev = levels.last().expect("non-empty");
            let (nbx, nby) = (prev.nbx.div_ceil(FANOUT), prev.nby.div_ceil(FANOUT));
            let mut mm = vec![[f32::INFINITY, f32::NEG_INFINITY]; nbx * nby];
            for by in 0..prev.nby {
                for bx in 0..prev.nbx {
                    let src = prev.min_max[by * prev.nbx + bx];
                    let dst = &mut mm[(by / FANOUT) * nbx + bx / FANOUT];
                    dst[0] = dst[0].min(src[0]);
                    dst[1] = dst[1].max(src[1]);
                }
            }
            let cells = prev.cells * FANOUT;
            levels.push(Level {
                nbx,
                nby,
                cells,
                size_m: cells as f32 * grid.cell_size_m,
                inv_size: 1.0 / (cells as f32 * grid.cell_size_m),
                min_max: mm,
            });
        }
        // The leaf level's bounds come from `corners`.
        levels[0].min_max = Vec::new();
        let top = levels.last().expect("non-empty");
        let (lo, hi) = top
            .min_max
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), m| {
                (a.min(m[0]), b.max(m[1]))
            });
        let (b0, b1) = grid.bounds();
        // A centimetre of height to spare: a walk clipped to a box exactly as high as the
        // terrain (a flat world) starts on the hit itself, where rounding can put the start one
        // cell past it; with the margin the hit lies a clear step after the start.
        let aabb = Aabb::new(
            Vector::new(b0[0], b0[1], lo - AABB_MARGIN_M),
            Vector::new(b1[0], b1[1], hi + AABB_MARGIN_M),
        );
        TerrainRaycaster {
            grid,
            heights: heights.to_vec(),
            levels,
            corners,
            tiles_x,
            aabb,
            max_slope,
        }
    }

    /// Steepest gradient of the surface, metres per metre: heights of two points of the terrain
    /// differ by at most this times their horizontal distance.
    pub fn max_slope(&self) -> f32 {
        self.max_slope
    }

    /// Whether a walk's answer for a ray from above the ground inside the grid (with its range
    /// `limit`) cannot be its first crossing: a hit from below (the ray was under the ground
    /// before it), or no hit although the ray ends under the ground. A ray passing within
    /// about 1e-4 cells of a grid vertex can slip through the walk (its edge parameters are
    /// single precision); such an answer must not bound the ring above it.
    pub fn implausible(&self, ray: &Ray, hit: Option<(f32, Vector, u32)>, limit: f32) -> bool {
        self.implausible_from(self.above_surface(ray.origin), ray, hit, limit)
    }

    /// Whether `p` lies inside the grid's rectangle and above the surface.
    pub fn above_surface(&self, p: Vector) -> bool {
        self.height_at(p.x, p.y).is_some_and(|z| p.z > z)
    }

    /// As [`TerrainRaycaster::implausible`], told [`TerrainRaycaster::above_surface`] of the
    /// ray's origin (the rays of a LiDAR column share it: one lookup a column).
    pub fn implausible_from(&self, origin_above: bool, ray: &Ray, hit: Option<(f32, Vector, u32)>, limit: f32) -> bool {
        if !origin_above {
            return false;
        }
        match hit {
            Some((_, normal, _)) => normal.z < 0.0,
            None => {
                // A centimetre short of the end, inside the grid.
                let end = (limit.min(self.grid_exit(ray)) - 0.01).max(0.0);
                let p = ray.point_at(end);
                end.is_finite() && self.height_at(p.x, p.y).is_some_and(|z| p.z < z - 1e-3)
            }
        }
    }

    /// Distance along a ray from inside the grid's rectangle to where it leaves it (infinite
    /// for a vertical ray).
    pub fn grid_exit(&self, ray: &Ray) -> f32 {
        let mut t = f32::INFINITY;
        for axis in 0..2 {
            let (o, d) = (ray.origin[axis], ray.dir[axis]);
            if d > 0.0 {
                t = t.min((self.aabb.maxs[axis] - o) / d);
            } else if d < 0.0 {
                t = t.min((self.aabb.mins[axis] - o) / d);
            }
        }
        t.max(0.0)
    }

    /// Height of the surface at a world point inside the grid (the triangle's plane), `None`
    /// outside.
    pub fn height_at(&self, x: f32, y: f32) -> Option<f32> {
        let g = &self.grid;
        let (u, v) = ((x - g.origin_m[0]) / g.cell_size_m, (y - g.origin_m[1]) / g.cell_size_m);
        if !(u >= 0.0 && v >= 0.0 && u <= (g.nx - 1) as f32 && v <= (g.ny - 1) as f32) {
            return None;
        }
        let (ix, iy) = ((u as usize).min(g.nx - 2), (v as usize).min(g.ny - 2));
        let (fu, fv) = (u - ix as f32, v - iy as f32);
        let h = |i, j| self.heights[g.index(i, j)];
        Some(if fu + fv <= 1.0 {
            h(ix, iy) + fu * (h(ix + 1, iy) - h(ix, iy)) + fv * (h(ix, iy + 1) - h(ix, iy))
        } else {
            h(ix + 1, iy + 1)
                + (1.0 - fu) * (h(ix, iy + 1) - h(ix + 1, iy + 1))
                + (1.0 - fv) * (h(ix + 1, iy) - h(ix + 1, iy + 1))
        })
    }

    /// The terrain's bounding box.
    pub fn aabb(&self) -> Aabb {
        self.aabb
    }

    /// Distance to the first terrain hit along a world ray within `[0, max_toi]`, with the
    /// face normal (oriented against the ray) and the hit cell's triangle id.
    pub fn cast(&self, ray: &Ray, max_toi: f32) -> Option<(f32, Vector, u32)> {
        self.cast_from(ray, 0.0, max_toi)
    }

    /// As [`TerrainRaycaster::cast`] for a ray known not to meet the terrain before `t_min`:
    /// the walk starts there. The hit is the same as `cast`'s when that holds.
    pub fn cast_from(&self, ray: &Ray, t_min: f32, max_toi: f32) -> Option<(f32, Vector, u32)> {
        let (t0, t1) = clip(&self.aabb, ray, max_toi)?;
        let t0 = t0.max(t_min);
        if t0 > t1 {
            return None;
        }
        let o = ray.origin;
        let lr = LocalRay::new(
            [o.x - self.grid.origin_m[0], o.y - self.grid.origin_m[1], o.z],
            [ray.dir.x, ray.dir.y, ray.dir.z],
            t1,
        );
        let top = self.levels.len() - 1;
        let (nbx, nby) = (self.levels[top].nbx, self.levels[top].nby);
        let range = [0, nbx, 0, nby];
        if top == 0 {
            self.walk::<true>(top, &lr, t0, t1, range)
        } else {
            self.walk::<false>(top, &lr, t0, t1, range)
        }
    }

    /// Front-to-back DDA over the blocks of `level` inside `range` (block indices
    /// [x0, x1) x [y0, y1)) for t in [t0, t1]. `LEAF`: whether `level` is the leaf level (0),
    /// so that each level's loop is compiled without the other's branches.
    fn walk<const LEAF: bool>(
        &self,
        level: usize,
        ray: &LocalRay,
        t0: f32,
        t1: f32,
        range: [usize; 4],
    ) -> Option<(f32, Vector, u32)> {
        let lv = &self.levels[level];
        let (size, inv_size) = (lv.size_m, lv.inv_size);
        // Truncation is floor for p >= 0 and lands on the range's start for p < 0 after the
        // clamp (floorf is a libm call on baseline x86-64).
        let px = ray.at(t0, 0) * inv_size;
        let py = ray.at(t0, 1) * inv_size;
        let mut bx = ((px.max(0.0) as usize).max(range[0])).min(range[1] - 1);
        let mut by = ((py.max(0.0) as usize).max(range[2])).min(range[3] - 1);
        let (sx, sy) = (ray.step[0], ray.step[1]);
        // Parameter of the next block edge along x and y, and the step between edges.
        let edge = |b: usize, axis: usize| -> f32 {
            if ray.d[axis] == 0.0 {
                return f32::INFINITY;
            }
            let e = (b + (ray.step[axis] > 0) as usize) as f32 * size;
            (e - ray.o[axis]) * ray.inv_d[axis]
        };
        let (mut tx, mut ty) = (edge(bx, 0), edge(by, 1));
        let (dtx, dty) = (size * ray.inv_d[0].abs(), size * ray.inv_d[1].abs());
        let mut ta = t0;
        loop {
            let tb = tx.min(ty).min(t1);
            let leaf = LEAF.then(|| &self.corners[tiled(self.tiles_x, bx, by)]);
            let mm = match leaf {
                Some(h) => min_max(h),
                None => lv.min_max[by * lv.nbx + bx],
            };
            let (za, zb) = (ray.o[2] + ray.d[2] * ta, ray.o[2] + ray.d[2] * tb);
            if za.min(zb) - Z_EPS <= mm[1] && za.max(zb) + Z_EPS >= mm[0] {
                let hit = if let Some(h) = leaf {
                    self.cell_hit(ray, bx, by, h, 0.0, ray.t_max)
                } else {
                    let below = &self.levels[level - 1];
                    let child = [
                        bx * FANOUT,
                        ((bx + 1) * FANOUT).min(below.nbx),
                        by * FANOUT,
                        ((by + 1) * FANOUT).min(below.nby),
                    ];
                    if level == 1 {
                        self.walk::<true>(0, ray, ta, tb, child)
                    } else {
                        self.walk::<false>(level - 1, ray, ta, tb, child)
                    }
                };
                if hit.is_some() {
                    return hit;
                }
            }
            if tb >= t1 {
                return None;
            }
            ta = tb;
            if tx < ty {
                let nb = bx as isize + sx;
                if nb < range[0] as isize || nb >= range[1] as isize {
                    return None;
                }
                bx = nb as usize;
                tx += dtx;
            } else {
                let nb = by as isize + sy;
                if nb < range[2] as isize || nb >= range[3] as isize {
                    return None;
                }
                by = nb as usize;
                ty += dty;
            }
        }
    }

    /// Exact test against the two triangles of cell (ix, iy) with corner heights `h`; the
    /// nearest hit in [tmin, tmax].
    #[inline]
    fn cell_hit(
        &self,
        ray: &LocalRay,
        ix: usize,
        iy: usize,
        h: &[f32; 4],
        tmin: f32,
        tmax: f32,
    ) -> Option<(f32, Vector, u32)> {
        let g = &self.grid;
        let c = g.cell_size_m;
        let [h00, h10, h01, h11] = *h;
        // In double precision: in single, u0 (hundreds of cells from the origin) and t du cancel
        // to a few 1e-5 cells of error, more than the tolerance, and a ray that crosses the
        // ground near a shared edge could slip between the two cells (seen: one ring of a scan
        // 17 m out). Edges sit at whole u and v, so neighbouring cells now agree.
        let cd = c as f64;
        let (u0, v0) = (ray.o64[0] / cd - ix as f64, ray.o64[1] / cd - iy as f64);
        let (du, dv) = (ray.d64[0] / cd, ray.d64[1] / cd);
        let (oz, dz) = (ray.o64[2], ray.d64[2]);
        let (tmin, tmax) = (tmin as f64, tmax as f64);
        let eps = UV_EPS as f64;
        let mut best: Option<(f64, Vector, usize)> = None;
        // Triangle A (u + v <= 1): z = h00 + u a + v b.
        let (a, b) = (h10 - h00, h01 - h00);
        let (a64, b64) = (a as f64, b as f64);
        let den = dz - du * a64 - dv * b64;
        if den != 0.0 {
            let t = (h00 as f64 + u0 * a64 + v0 * b64 - oz) / den;
            let (u, v) = (u0 + t * du, v0 + t * dv);
            if t >= tmin && t <= tmax && u >= -eps && v >= -eps && u + v <= 1.0 + eps {
                best = Some((t, Vector::new(-a / c, -b / c, 1.0), 0));
            }
        }
        // Triangle B (u + v >= 1): z = h11 + (1 - u) p + (1 - v) q.
        let (p, q) = (h01 - h11, h10 - h11);
        let (p64, q64) = (p as f64, q as f64);
        let den = dz + du * p64 + dv * q64;
        if den != 0.0 {
            let t = (h11 as f64 + (1.0 - u0) * p64 + (1.0 - v0) * q64 - oz) / den;
            let (u, v) = (u0 + t * du, v0 + t * dv);
            if t >= tmin
                && t <= tmax
                && u <= 1.0 + eps
                && v <= 1.0 + eps
                && u + v >= 1.0 - eps
                && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, Vector::new(p / c, q / c, 1.0), 1));
            }
        }
        best.map(|(t, n, k)| {
            let t = t as f32;
            let mut n = n.normalize();
            if n.dot(Vector::new(ray.d[0], ray.d[1], ray.d[2])) > 0.0 {
                n = -n;
            }
            (t, n, ((iy * (g.nx - 1) + ix) * 2 + k) as u32)
        })
    }
}

/// Index of leaf cell (ix, iy) in the tiled corner store.
#[inline]
fn tiled(tiles_x: usize, ix: usize, iy: usize) -> usize {
    (((iy / TILE) * tiles_x + ix / TILE) * TILE + iy % TILE) * TILE + ix % TILE
}

/// Lowest and highest of a cell's corner heights.
#[inline]
fn min_max(h: &[f32; 4]) -> [f32; 2] {
    [
        h.iter().copied().fold(f32::INFINITY, f32::min),
        h.iter().copied().fold(f32::NEG_INFINITY, f32::max),
    ]
}

/// Clips a ray to a box and to [0, max_toi].
fn clip(aabb: &Aabb, ray: &Ray, max_toi: f32) -> Option<(f32, f32)> {
    let (mut t0, mut t1) = (0.0f32, max_toi);
    for axis in 0..3 {
        let (o, d) = (ray.origin[axis], ray.dir[axis]);
        let (lo, hi) = (aabb.mins[axis], aabb.maxs[axis]);
        if d == 0.0 {
            if o < lo || o > hi {
                return None;
            }
        } else {
            let (a, b) = ((lo - o) / d, (hi - o) / d);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

impl RayCast for TerrainRaycaster {
    fn cast_local_ray_and_get_normal(
        &self,
        ray: &Ray,
        max_time_of_impact: Real,
        _solid: bool,
    ) -> Option<RayIntersection> {
        self.cast(ray, max_time_of_impact)
            .map(|(t, n, id)| RayIntersection::new(t, n, FeatureId::Face(id)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_against_a_plane_at_a_known_distance() {
        // A plane tilted along x: z = 0.2 x + 1.
        let g = GridSpec::centred(20.0, 20.0, 0.5);
        let h: Vec<f32> = (0..g.len())
            .map(|i| 0.2 * g.position(i % g.nx, i / g.nx)[0] + 1.0)
            .collect();
        let caster = TerrainRaycaster::new(g, &h);
        // Straight down from (3, 2, 10): the plane is at z = 1.6, distance 8.4.
        let (t, n, _) = caster
            .cast(&Ray::new(Vector::new(3.0, 2.0, 10.0), Vector::NEG_Z), 100.0)
            .expect("hit");
        assert!((t - 8.4).abs() < 1e-4, "{t}");
        let want = Vector::new(-0.2, 0.0, 1.0).normalize();
        assert!((n - want).length() < 1e-5, "{n:?}");
        // Exactly through a vertex, where parry's own cast misses.
        let (t, _, _) = caster
            .cast(&Ray::new(Vector::new(2.0, 2.0, 10.0), Vector::NEG_Z), 100.0)
            .expect("hit");
        assert!((t - 8.6).abs() < 1e-4, "{t}");
        // A slanted ray from (0, 0, 3) along +x, down 45 deg: 3 - s = 0.2 s + 1 -> s = 5/3.
        let dir = Vector::new(1.0, 0.0, -1.0).normalize();
        let (t, _, _) = caster
            .cast(&Ray::new(Vector::new(0.0, 0.0, 3.0), dir), 100.0)
            .expect("hit");
        assert!((t - (5.0f32 / 3.0) * 2f32.sqrt()).abs() < 1e-4, "{t}");
        // Upward and beyond range: no hit.
        assert!(
            caster
                .cast(&Ray::new(Vector::new(0.0, 0.0, 3.0), Vector::Z), 100.0)
                .is_none()
        );
        assert!(caster.cast(&Ray::new(Vector::new(0.0, 0.0, 3.0), dir), 2.0).is_none());
    }

    #[test]
    fn no_ray_slips_between_cells() {
        // Hilly ground 200 m wide at 0.1 m; rays from 10 to 90 m away aimed at points on cell
        // edges of the surface: every one must hit there (in single precision the triangle
        // test let about one in a thousand through). Rays aimed exactly at grid vertices may
        // still slip through the walk's corner steps (under 2% of them); `implausible` flags
        // most of those (the rest pass under the ground and out again unseen).
        let g = GridSpec::centred(200.0, 200.0, 0.1);
        let h: Vec<f32> = (0..g.len())
            .map(|i| {
                let [x, y] = g.position(i % g.nx, i / g.nx);
                1.5 * (x * 0.07).sin() * (y * 0.05).cos() + 0.3 * (x * 0.9 + y * 0.4).sin()
            })
            .collect();
        let caster = TerrainRaycaster::new(g, &h);
        let mut s = 12345u64;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            crate::rng::unit_f32(s)
        };
        let (mut missed, mut crossing, mut corner_slips, mut flagged) = (0, 0, 0, 0);
        for k in 0..4000 {
            let (ix, iy) = (200 + (next() * 1500.0) as usize, 200 + (next() * 1500.0) as usize);
            // On a vertical edge, a horizontal edge or a corner.
            let (fx, fy) = match k % 3 {
                0 => (0.0, next()),
                1 => (next(), 0.0),
                _ => (0.0, 0.0),
            };
            let [x0, y0] = g.position(ix, iy);
            let target = Vector::new(x0 + fx * g.cell_size_m, y0 + fy * g.cell_size_m, 0.0);
            let surface = |p: Vector| caster.height_at(p.x, p.y).expect("inside");
            let target = Vector::new(target.x, target.y, surface(target));
            let angle = next() * std::f32::consts::TAU;
            let dist = 10.0 + 80.0 * next();
            let origin = target + Vector::new(angle.cos() * dist, angle.sin() * dist, 2.0 + 3.0 * next());
            let ray = Ray::new(origin, (target - origin).normalize());
            let want = (target - origin).length();
            // Only rays that cross the ground there (not those that touch it where it falls
            // away faster than they do).
            let (before, after) = (ray.point_at(want - 0.05), ray.point_at(want + 0.05));
            if !(before.z > surface(before) + 1e-3 && after.z < surface(after) - 1e-3) {
                continue;
            }
            crossing += 1;
            let hit = caster.cast(&ray, 200.0);
            match hit {
                // Nearer is fine (the ray met the hills before); farther by more than a hair is not.
                Some((t, _, _)) if t <= want + 1e-3 => {}
                _ if k % 3 == 2 => {
                    corner_slips += 1;
                    flagged += caster.implausible(&ray, hit, 200.0) as usize;
                }
                _ => missed += 1,
            }
        }
        assert!(crossing > 2000, "{crossing} crossing rays");
        assert_eq!(missed, 0, "{missed} of {crossing} rays slipped through");
        assert!(corner_slips * 50 < crossing, "{corner_slips} slips at vertices");
        assert!(flagged * 2 >= corner_slips, "{flagged} of {corner_slips} slips flagged");
    }

    #[test]
    fn flat_ground_met_on_a_cell_edge() {
        // A flat world's box is as high as the ground: this ray of an OS1-64 scan met the
        // ground at x = 1.1 m, on a cell edge, where the walk's first cell was rounded one
        // past the hit and the ray went missing (the chained walks of a column then lost every
        // ring above it).
        let g = GridSpec::centred(120.0, 120.0, 0.1);
        let caster = TerrainRaycaster::new(g, &vec![0.0; g.len()]);
        let dir = Vector::new(0.13892162, 0.95674765, -0.25560647);
        let ray = Ray::new(Vector::new(0.013, 0.027, 2.0), dir);
        let (t, _, _) = caster.cast(&ray, 120.0).expect("hit");
        assert!((t - 2.0 / 0.25560647).abs() < 1e-3, "{t}");
        // Started later on the same ray (as a chained ring's walk is), the hit is the same.
        assert_eq!(caster.cast_from(&ray, 5.0, 120.0).map(|h| h.0), Some(t));
        assert_eq!(caster.cast_from(&ray, 7.9, 120.0), None);
        assert_eq!(caster.max_slope(), 0.0);
        assert_eq!(caster.grid_exit(&Ray::new(Vector::new(0.0, 0.0, 2.0), Vector::X)), 60.0);
    }
}
