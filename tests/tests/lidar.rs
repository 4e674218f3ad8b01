//! End-to-end tests of the LiDAR: the fast terrain caster against parry's, ranges at known
//! distances, noise, dropout, motion skew, labels, determinism.

use parry3d::math::{Pose, Rot3, Vector};
use parry3d::query::Ray;
use sim::{Scenario, World};

/// Random rays from 0.5-3 m above the ground, elevation -35..+10 deg.
fn random_rays(world: &World, n: usize, seed: u64) -> Vec<Ray> {
    let (lo, hi) = world.grid.bounds();
    let mut state = seed;
    let mut next = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    (0..n)
        .map(|_| {
            let (x, y) = (lo[0] + 5.0 + (hi[0] - lo[0] - 10.0) * next(), lo[1] + 5.0 + (hi[1] - lo[1] - 10.0) * next());
            let z = world.height_at(x, y).expect("inside") + 0.5 + 2.5 * next();
            let (az, el) = (std::f32::consts::TAU * next(), (-35.0 + 45.0 * next()).to_radians());
            Ray::new(Vector::new(x, y, z), Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()))
        })
        .collect()
}

#[test]
fn fast_terrain_caster_hits_what_parry_hits() {
    for scenario in [Scenario::embedded_ci(), Scenario::embedded_default()] {
        let world = World::generate(&scenario.spec.world);
        let (mut both, mut mismatch) = (0, Vec::new());
        for ray in random_rays(&world, 20_000, 99) {
            let fast = world.cast_ray_terrain(&ray, 120.0);
            let parry = world.cast_ray_terrain_parry(&ray, 120.0);
            match (fast, parry) {
                (Some(a), Some(b)) => {
                    both += 1;
                    if (ray.point_at(a) - ray.point_at(b)).length() > 1e-3 {
                        mismatch.push((ray, fast, parry));
                    }
                }
                (None, None) => {}
                _ => mismatch.push((ray, fast, parry)),
            }
        }
        assert!(both > 5_000, "{}: only {both} hits", scenario.name);
        assert!(mismatch.is_empty(), "{}: {} of 20000 rays differ, first: {:?}", scenario.name, mismatch.len(), &mismatch[..mismatch.len().min(3)]);
    }
}
