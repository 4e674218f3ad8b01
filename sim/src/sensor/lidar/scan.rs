//! Casting a scan: every column from the pose interpolated at its own time (so a moving
//! vehicle's scan is skewed as a real one is), range noise along the ray, intensity from
//! reflectance and incidence, intensity-dependent dropout as in CARLA's model.

use parry3d::math::Pose;
use parry3d::query::Ray;
use rayon::prelude::*;

use crate::class::Class;
use crate::raycast::object_grid::ColumnScratch;
use crate::rng::mix;
use crate::sensor::lidar::model::{LidarModel, LidarPoint, Scan, reflectance};
use crate::world::generate::{ActorAt, World};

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
    let mut points = vec![LidarPoint::default(); model.rays()];
    points
        .par_chunks_mut(beams)
        .enumerate()
        .for_each_init(ColumnScratch::default, |scratch, (column, out)| {
            let dt = model.column_time_s(column);
            let t = stamp_s + dt as f64;
            let pose = world_from_lidar_at(t);
            let actors = world.actors_at(t);
            let column_rays = ColumnRays::new(world, model, &pose, column, scratch);
            for (ring, point) in out.iter_mut().enumerate() {
                *point = cast_ray(
                    world,
                    model,
                    &pose,
                    &actors,
                    &column_rays,
                    scratch,
                    ring,
                    column,
                    dt,
                    mix(seed, (column * beams + ring) as u64),
                );
            }
        });
    Scan {
        beams,
        columns: model.columns,
        stamp_s,
        points,
    }
}

/// The horizontal line a column's rays follow, when they follow one (rays within about 87
/// degrees of the vertical); candidates gathered along it.
struct ColumnRays {
    u: Option<[f32; 2]>,
}

impl ColumnRays {
    fn new(world: &World, model: &LidarModel, pose: &Pose, column: usize, scratch: &mut ColumnScratch) -> ColumnRays {
        let dirs: Vec<_> = (0..model.beams)
            .map(|r| pose.rotation * model.ray_dir(r, column))
            .collect();
        let (sx, sy) = dirs.iter().fold((0.0f32, 0.0f32), |(a, b), d| (a + d.x, b + d.y));
        let len = sx.hypot(sy);
        if len < 1e-6 {
            return ColumnRays { u: None };
        }
        let u = [sx / len, sy / len];
        let (mut lateral, mut max_h) = (0.0f32, 0.0f32);
        for d in &dirs {
            let h = d.x * u[0] + d.y * u[1];
            if h < 0.05 {
                return ColumnRays { u: None };
            }
            lateral = lateral.max((d.x * u[1] - d.y * u[0]).abs() / h);
            max_h = max_h.max(h);
        }
        world.gather_column(pose.translation, u, lateral, model.max_range_m * max_h, scratch);
        ColumnRays { u: Some(u) }
    }
}

#[allow(clippy::too_many_arguments)]
#[inline]
fn cast_ray(
    world: &World,
    model: &LidarModel,
    pose: &Pose,
    actors: &[ActorAt],
    column_rays: &ColumnRays,
    scratch: &ColumnScratch,
    ring: usize,
    column: usize,
    dt: f32,
    h: u64,
) -> LidarPoint {
    let dir_l = model.ray_dir(ring, column);
    let ray = Ray::new(pose.translation, pose.rotation * dir_l);
    let hit = match column_rays.u {
        Some(u) => world.cast_ray_candidates(&ray, model.max_range_m, actors, u, &scratch.candidates),
        None => world.cast_ray_with(&ray, model.max_range_m, actors),
    };
    let Some(hit) = hit else {
        return LidarPoint::no_return(ring, column, dt);
    };
    // Natural surfaces are rough: the return falls with incidence, but far less than a
    // Lambertian cosine would have it.
    let cos_inc = hit.normal.dot(-ray.dir).abs().clamp(0.0, 1.0);
    let intensity = (reflectance(hit.class) * (0.35 + 0.65 * cos_inc) * (-ATTENUATION_PER_M * hit.distance_m).exp())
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
