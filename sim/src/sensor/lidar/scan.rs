//! Casting a scan: every column from the pose interpolated at its own time (so a moving
//! vehicle's scan is skewed as a real one is), range noise along the ray, intensity from
//! reflectance and incidence, intensity-dependent dropout as in CARLA's model.

use parry3d::math::{Pose, Vector};
use parry3d::query::Ray;
use rayon::prelude::*;

use crate::class::Class;
use crate::raycast::object_grid::{CandidateRay, ColumnScratch, box_may_meet_wedge};
use crate::rng::mix;
use crate::sensor::lidar::model::{LidarModel, LidarPoint, Scan};
use crate::world::generate::{World, WorldHit};

/// Two-way atmospheric attenuation of intensity, per metre.
const ATTENUATION_PER_M: f32 = 0.004;

/// A uniform in [0, 1) from a 64-bit hash (counter-based: every ray draws its own numbers from
/// (seed, ray index), so the scan is the same whatever the thread count).
#[inline]
fn uniform(h: u64) -> f32 {
    ((h >> 40) as f32 + 0.5) / (1u64 << 24) as f32
}

/// Casts one scan. `world_from_lidar_at(t)` gives the LiDAR's pose at simulated time `t`
/// (seconds); the scan starts at `stamp_s`. `seed` draws the noise.
pub fn cast_scan(
    world: &World,
    model: &LidarModel,
    world_from_lidar_at: &(dyn Fn(f64) -> Pose + Sync),
    stamp_s: f64,
    seed: u64,
) -> Scan {
    let beams = model.beams;
    let time_of = |column: usize| stamp_s + model.column_time_s(column) as f64;
    let points = cast_columns(
        world,
        model,
        world_from_lidar_at,
        &time_of,
        |hit, ray, dir_l, ring, column, dt| {
            to_point(
                model,
                hit,
                ray,
                dir_l,
                ring,
                column,
                dt,
                mix(seed, (column * beams + ring) as u64),
            )
        },
    );
    Scan {
        beams,
        columns: model.columns,
        stamp_s,
        points,
    }
}

/// The geometric hit of every ray of a scan from a still pose with the world frozen at `t_s`
/// (actors where they are then): no noise, no dropout, no range limit but the maximum, in scan
/// order (index = column * beams + ring). What `cast_scan` measures before the sensor model,
/// for comparing the casting with another ray tracer on a mesh of the world at `t_s`.
pub fn cast_hits(world: &World, model: &LidarModel, pose: &Pose, t_s: f64) -> Vec<Option<WorldHit>> {
    cast_columns(world, model, &|_| *pose, &|_| t_s, |hit, _, _, _, _, _| hit)
}

/// Consecutive columns that share one gathering of object candidates.
const CHUNK_COLUMNS: usize = 8;

/// Casts every column, chunks of `CHUNK_COLUMNS` in parallel, each column from the pose and
/// with the actors at its time `time_of(column)`, and maps each ray's hit through `emit(hit,
/// ray, local direction, ring, column, dt)`.
fn cast_columns<T: Clone + Default + Send>(
    world: &World,
    model: &LidarModel,
    world_from_lidar_at: &(dyn Fn(f64) -> Pose + Sync),
    time_of: &(dyn Fn(usize) -> f64 + Sync),
    emit: impl Fn(Option<WorldHit>, &Ray, Vector, usize, usize, f32) -> T + Sync,
) -> Vec<T> {
    let beams = model.beams;
    let mut out = vec![T::default(); model.rays()];
    out.par_chunks_mut(beams * CHUNK_COLUMNS).enumerate().for_each_init(
        || (ColumnScratch::default(), ChunkRays::default(), Vec::new()),
        |(scratch, rays, column_actors), (chunk, out)| {
            let first = chunk * CHUNK_COLUMNS;
            let columns = out.len() / beams;
            rays.prepare(world, model, first, columns, world_from_lidar_at, time_of, scratch);
            for c in 0..columns {
                let column = first + c;
                let dt = model.column_time_s(column);
                let actors = world.actors_at(rays.times[c]);
                let origin = rays.poses[c].translation;
                // The actors this column's rays may meet.
                if let Some(u) = rays.u {
                    column_actors.clear();
                    column_actors.extend(
                        actors
                            .iter()
                            .enumerate()
                            .filter(|(_, at)| box_may_meet_wedge(&at.aabb, origin, u, rays.lateral))
                            .map(|(k, at)| (k as u32, *at)),
                    );
                }
                // Lowest ring first: each ray's terrain walk may start where the ring below it
                // met the terrain (see `ChunkRays::terrain_start`).
                let mut below: Option<f32> = None;
                for ring in (0..beams).rev() {
                    let k = c * beams + ring;
                    let ray = Ray::new(origin, rays.world[k]);
                    let hit = match rays.u {
                        Some(u) => {
                            let t_min = rays.terrain_start(c, k, below);
                            let along = CandidateRay {
                                u,
                                h: rays.h[k],
                                s_offset_m: rays.s_offset[c],
                                origin_above_terrain: rays.above[c],
                            };
                            let (hit, clear_m) = world.cast_ray_candidates(
                                &ray,
                                model.max_range_m,
                                column_actors,
                                along,
                                &scratch.candidates,
                                t_min,
                            );
                            below = Some(clear_m * rays.h[k]);
                            hit
                        }
                        None => world.cast_ray_with(&ray, model.max_range_m, &actors),
                    };
                    out[k] = emit(hit, &ray, rays.local[k], ring, column, dt);
                }
            }
        },
    );
    out
}

/// The rays of a chunk of columns: their poses and directions, and the horizontal line they
/// all follow when they follow one (every ray within about 87 degrees of the vertical), with
/// the object candidates gathered once along it for the whole chunk.
#[derive(Default)]
struct ChunkRays {
    u: Option<[f32; 2]>,
    /// Per column: time, pose, distance of its origin along `u` from the first column's, and
    /// whether its origin lies in the terrain's grid above the surface (chaining needs it).
    times: Vec<f64>,
    poses: Vec<Pose>,
    s_offset: Vec<f32>,
    above: Vec<bool>,
    /// Per ray (column in the chunk * beams + ring): direction in the LiDAR frame and in the
    /// world; horizontal run along `u` per metre of ray, rise per metre along `u`, sideways run
    /// per metre along `u`.
    local: Vec<Vector>,
    world: Vec<Vector>,
    h: Vec<f32>,
    k: Vec<f32>,
    w: Vec<f32>,
    /// The terrain's steepest gradient.
    slope: f32,
    /// The largest `w` of the chunk's rays (their sideways spread per metre along `u`).
    lateral: f32,
    /// Cosine and sine of each ring's elevation (the same for every chunk).
    elevation_cos_sin: Vec<(f32, f32)>,
}

impl ChunkRays {
    #[allow(clippy::too_many_arguments)]
    fn prepare(
        &mut self,
        world: &World,
        model: &LidarModel,
        first: usize,
        columns: usize,
        world_from_lidar_at: &(dyn Fn(f64) -> Pose + Sync),
        time_of: &(dyn Fn(usize) -> f64 + Sync),
        scratch: &mut ColumnScratch,
    ) {
        let beams = model.beams;
        self.times.clear();
        self.times.extend((first..first + columns).map(time_of));
        self.poses.clear();
        self.poses.extend(self.times.iter().map(|&t| world_from_lidar_at(t)));
        if self.elevation_cos_sin.len() != beams {
            self.elevation_cos_sin = model.elevation_cos_sin();
        }
        self.local.clear();
        self.world.clear();
        for (c, pose) in self.poses.iter().enumerate() {
            model.column_dirs(first + c, &self.elevation_cos_sin, &mut self.local);
            self.world
                .extend(self.local[c * beams..].iter().map(|&d| pose.rotation * d));
        }
        self.u = None;
        let (sx, sy) = self.world.iter().fold((0.0f32, 0.0f32), |(a, b), d| (a + d.x, b + d.y));
        let len = sx.hypot(sy);
        if len < 1e-6 {
            return;
        }
        let u = [sx / len, sy / len];
        let (mut lateral, mut max_h) = (0.0f32, 0.0f32);
        self.h.clear();
        self.k.clear();
        self.w.clear();
        for d in &self.world {
            let h = d.x * u[0] + d.y * u[1];
            if h < 0.05 {
                return;
            }
            let side = d.x * u[1] - d.y * u[0];
            lateral = lateral.max(side.abs() / h);
            max_h = max_h.max(h);
            self.h.push(h);
            self.k.push(d.z / h);
            self.w.push(side / h);
        }
        // Candidates along the first column's line, widened by how far the later columns'
        // origins stray from it (a moving vehicle).
        let o0 = self.poses[0].translation;
        let spread = self
            .poses
            .iter()
            .map(|p| (p.translation.x - o0.x).hypot(p.translation.y - o0.y))
            .fold(0.0f32, f32::max);
        world.gather_column(
            o0,
            u,
            lateral,
            model.max_range_m * max_h + spread,
            spread * (1.0 + lateral),
            scratch,
        );
        self.u = Some(u);
        self.lateral = lateral;
        self.slope = world.terrain_caster.max_slope();
        self.s_offset.clear();
        self.s_offset.extend(
            self.poses
                .iter()
                .map(|p| (p.translation.x - o0.x) * u[0] + (p.translation.y - o0.y) * u[1]),
        );
        self.above.clear();
        self.above.extend(
            self.poses
                .iter()
                .map(|p| world.terrain_caster.above_surface(p.translation)),
        );
    }

    /// Where ray `k` (of column `c` in the chunk) may start its terrain walk, given how far
    /// along `u` the ring below is known to stay above the terrain (to its hit, or as far as it
    /// was followed; `None`: not known).
    ///
    /// Why it is exact: write a ray at distance s along `u` as the point o + s (u + w u_perp)
    /// at height o_z + k s. The ring below (L) is above the terrain T for every s before its
    /// hit s_L (or its reach). At the same s this ray (C) is higher than L by (k_C - k_L) s, and
    /// the ground under it is higher than the ground under L by at most G |w_C - w_L| s (G:
    /// the steepest gradient of the terrain). When k_C - k_L >= G |w_C - w_L|, C stays above
    /// the terrain for every s < s_L, so its first hit is at s >= s_L. (Both points lie in the
    /// grid: the origin does, and so does L's hit, and the grid is convex.) The start is
    /// backed off by 5 cm.
    fn terrain_start(&self, c: usize, k: usize, below_s: Option<f32>) -> f32 {
        let beams = self.world.len() / self.poses.len();
        let (Some(s), true) = (below_s, self.above[c]) else {
            return 0.0;
        };
        let lower = k + 1;
        if lower >= (c + 1) * beams {
            return 0.0;
        }
        if self.k[k] - self.k[lower] >= self.slope * (self.w[k] - self.w[lower]).abs() + 1e-4 {
            ((s - 0.05) / self.h[k]).max(0.0)
        } else {
            0.0
        }
    }
}

/// The sensor model on one ray's hit: intensity, dropout, range noise, range limits.
#[allow(clippy::too_many_arguments)]
#[inline]
fn to_point(
    model: &LidarModel,
    hit: Option<WorldHit>,
    ray: &Ray,
    dir_l: Vector,
    ring: usize,
    column: usize,
    dt: f32,
    h: u64,
) -> LidarPoint {
    let Some(hit) = hit else {
        return LidarPoint::no_return(ring, column, dt);
    };
    // Natural surfaces are rough: the return falls with incidence, but far less than a
    // Lambertian cosine would have it.
    let cos_inc = hit.normal.dot(-ray.dir).abs().clamp(0.0, 1.0);
    let intensity =
        (model.reflectance(hit.class) * (0.35 + 0.65 * cos_inc) * (-ATTENUATION_PER_M * hit.distance_m).exp())
            .clamp(0.0, 1.0);
    let (h1, h2, h3) = (mix(h, 1), mix(h, 2), mix(h, 3));
    let p_drop = model.dropout_general
        + (1.0 - model.dropout_general)
            * model.dropout_zero_intensity
            * (1.0 - intensity / model.dropout_intensity_limit).max(0.0);
    if uniform(h1) < p_drop {
        return LidarPoint::no_return(ring, column, dt);
    }
    let range = if model.range_noise_std_m > 0.0 {
        // Box-Muller.
        let (u1, u2) = (uniform(h2), uniform(h3));
        let n = (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos();
        hit.distance_m + model.range_noise_std_m * n
    } else {
        hit.distance_m
    };
    if range < model.min_range_m || range > model.max_range_m {
        return LidarPoint::no_return(ring, column, dt);
    }
    let p = dir_l * range;
    LidarPoint {
        x: p.x,
        y: p.y,
        z: p.z,
        intensity,
        range_m: range,
        ring: ring as u16,
        column: column as u16,
        time_offset_s: dt,
        class: hit.class.index(),
        instance_id: hit.instance_id,
    }
}

/// Counts returns per class (a quick summary for reports).
pub fn class_histogram(scan: &Scan) -> [usize; Class::COUNT] {
    let mut h = [0; Class::COUNT];
    for p in scan.returns() {
        h[p.class as usize] += 1;
    }
    h
}
