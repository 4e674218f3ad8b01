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
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    (0..n)
        .map(|_| {
            let (x, y) = (
                lo[0] + 5.0 + (hi[0] - lo[0] - 10.0) * next(),
                lo[1] + 5.0 + (hi[1] - lo[1] - 10.0) * next(),
            );
            let z = world.height_at(x, y).expect("inside") + 0.5 + 2.5 * next();
            let (az, el) = (std::f32::consts::TAU * next(), (-35.0 + 45.0 * next()).to_radians());
            Ray::new(
                Vector::new(x, y, z),
                Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()),
            )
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
        assert!(
            mismatch.is_empty(),
            "{}: {} of 20000 rays differ, first: {:?}",
            scenario.name,
            mismatch.len(),
            &mismatch[..mismatch.len().min(3)]
        );
    }
}

mod model {
    use super::*;
    use parry3d::shape::SharedShape;
    use sim::scenario::spec::{LidarPreset, LidarSpec};
    use sim::sensor::lidar::scan::cast_scan;
    use sim::{Class, LidarModel, Object, ObjectKind};

    fn flat_world() -> World {
        World::generate(&tests::flat_empty_spec(120.0, 0.1).world)
    }

    fn os1() -> LidarModel {
        LidarModel::from_spec(&LidarSpec::default(), 10.0)
    }

    /// Wet grass returns 30% less light at wetness 0.5: on flat grass the intensity of every
    /// return falls by that factor and the intensity-dependent dropout takes more returns.
    #[test]
    fn wet_ground_returns_less_light_and_drops_more() {
        let world = flat_world();
        let pose = parry3d::math::Pose::from_translation(parry3d::math::Vector::new(0.0, 0.0, 1.9));
        let dry = os1();
        let wet = os1().with_wetness(0.5);
        let (a, b) = (
            cast_scan(&world, &dry.clone().noiseless(), &|_| pose, 0.0, 5),
            cast_scan(&world, &wet.clone().noiseless(), &|_| pose, 0.0, 5),
        );
        for (p, q) in a.points.iter().zip(&b.points) {
            assert_eq!(p.range_m, q.range_m);
            assert!(
                (q.intensity - 0.7 * p.intensity).abs() < 1e-5,
                "{} vs {}",
                q.intensity,
                p.intensity
            );
        }
        let count = |m: &LidarModel| cast_scan(&world, m, &|_| pose, 0.0, 5).returns().count();
        let (n_dry, n_wet) = (count(&dry), count(&wet));
        eprintln!("returns: dry {n_dry}, wet {n_wet}");
        assert!(n_wet < n_dry, "wet ground drops more returns: {n_wet} vs {n_dry}");
    }

    #[test]
    fn presets_follow_the_datasheets() {
        let m = os1();
        assert_eq!((m.beams, m.columns, m.rays()), (64, 2048, 131_072));
        assert!(
            (m.elevations_rad[0].to_degrees() - 17.0).abs() < 1e-4,
            "ring 0 is the top beam"
        );
        assert!((m.elevations_rad[63].to_degrees() + 16.4).abs() < 1e-4);
        for (preset, beams) in [
            (LidarPreset::Beams16, 16),
            (LidarPreset::Beams32, 32),
            (LidarPreset::Beams128, 128),
        ] {
            let m = LidarModel::from_spec(
                &LidarSpec {
                    preset,
                    ..LidarSpec::default()
                },
                10.0,
            );
            assert_eq!(m.beams, beams);
        }
        // Overrides win over the preset.
        let m = LidarModel::from_spec(
            &LidarSpec {
                beams: Some(8),
                columns: Some(360),
                elevation_max_deg: Some(2.0),
                elevation_min_deg: Some(-12.0),
                ..LidarSpec::default()
            },
            20.0,
        );
        assert_eq!((m.beams, m.columns), (8, 360));
        assert!((m.elevations_rad[7].to_degrees() + 12.0).abs() < 1e-4);
        assert!((m.column_time_s(180) - 0.025).abs() < 1e-6, "half a turn at 20 Hz");
        // Column columns/2 looks straight ahead.
        assert!((os1().ray_dir(31, 1024).y).abs() < 1e-5 && os1().ray_dir(31, 1024).x > 0.99);
    }

    #[test]
    fn ground_at_a_known_distance_without_noise() {
        let world = flat_world();
        let model = os1().noiseless();
        let pose = Pose::from_translation(Vector::new(0.013, 0.027, 2.0));
        let scan = cast_scan(&world, &model, &|_| pose, 0.0, 5);
        for ring in [40, 50, 63] {
            let el = -model.elevations_rad[ring];
            let want = 2.0 / el.sin();
            for column in [0, 333, 1024, 2047] {
                let p = scan.point(ring, column);
                assert!(p.is_return(), "ring {ring} column {column}");
                assert!((p.range_m - want).abs() < 1e-4, "ring {ring}: {} vs {want}", p.range_m);
                assert!((p.z + 2.0).abs() < 1e-4);
                assert_eq!(p.class, Class::Grass.index());
            }
        }
        // Beams above the horizon see nothing in an empty flat world: reported as no return.
        let up = scan.point(0, 100);
        assert!(!up.is_return() && up.x == 0.0 && up.intensity == 0.0 && up.class == sim::UNKNOWN_LABEL);
    }

    #[test]
    fn a_wall_at_a_known_distance_carries_its_label() {
        let mut world = flat_world();
        // A 0.2 m thick wall whose near face is at x = 10, 4 m tall.
        world.insert_objects(vec![Object {
            instance_id: 9,
            kind: ObjectKind::Building,
            world_from_object: Pose::from_translation(Vector::new(10.1, 0.0, 2.0)),
            shape: SharedShape::cuboid(0.1, 5.0, 2.0),
            footprint_radius_m: 5.0,
        }]);
        let model = os1().noiseless();
        let pose = Pose::from_translation(Vector::new(0.013, 0.027, 1.0));
        let scan = cast_scan(&world, &model, &|_| pose, 0.0, 5);
        // The ring nearest the horizon, straight ahead: range = (10 - 0.013) / cos(elevation).
        let ring = (0..model.beams)
            .min_by(|&a, &b| model.elevations_rad[a].abs().total_cmp(&model.elevations_rad[b].abs()))
            .expect("rings");
        let p = scan.point(ring, 1024);
        let want = (10.0 - 0.013) / model.elevations_rad[ring].cos();
        assert!((p.range_m - want).abs() < 1e-4, "{} vs {want}", p.range_m);
        assert_eq!((p.class, p.instance_id), (Class::Static.index(), 9));
    }

    #[test]
    fn range_noise_has_the_configured_spread() {
        let world = flat_world();
        let mut model = os1();
        model.dropout_zero_intensity = 0.0;
        model.range_noise_std_m = 0.05;
        let pose = Pose::from_translation(Vector::new(0.013, 0.027, 2.0));
        let scan = cast_scan(&world, &model, &|_| pose, 0.0, 11);
        let ring = 50;
        let want = 2.0 / (-model.elevations_rad[ring]).sin();
        let errors: Vec<f64> = (0..model.columns)
            .map(|c| (scan.point(ring, c).range_m - want) as f64)
            .collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / errors.len() as f64).sqrt();
        assert!(mean.abs() < 0.005, "mean error {mean}");
        assert!((std - 0.05).abs() < 0.005, "std {std}");
    }

    #[test]
    fn dropout_follows_intensity() {
        // Water (reflectance 0.03) drops far more returns than grass (0.5).
        let scenario = Scenario::embedded_default();
        let world = World::generate(&scenario.spec.world);
        let model = os1();
        let (mut by_class_rays, mut by_class_returns) = ([0usize; 10], [0usize; 10]);
        let noiseless = os1().noiseless();
        for k in 0..6 {
            let road = &world.roads[0];
            let a = road.centreline[k * 150];
            let pose = Pose::from_translation(Vector::new(
                a[0] + 0.003,
                a[1] + 0.002,
                world.height_at_clamped(a[0], a[1]) + 1.9,
            ));
            let exact = cast_scan(&world, &noiseless, &|_| pose, 0.0, 3);
            let real = cast_scan(&world, &model, &|_| pose, 0.0, 3);
            for (e, r) in exact.points.iter().zip(&real.points) {
                if e.is_return() {
                    by_class_rays[e.class as usize] += 1;
                    by_class_returns[e.class as usize] += r.is_return() as usize;
                }
            }
        }
        let rate =
            |c: Class| by_class_returns[c.index() as usize] as f64 / by_class_rays[c.index() as usize].max(1) as f64;
        assert!(
            by_class_rays[Class::Puddle.index() as usize] > 100,
            "puddles seen: {by_class_rays:?}"
        );
        assert!(rate(Class::Puddle) < 0.7, "puddle return rate {}", rate(Class::Puddle));
        assert!(rate(Class::Grass) > 0.8, "grass return rate {}", rate(Class::Grass));
        assert!(rate(Class::Static) > 0.9, "static return rate {}", rate(Class::Static));
    }

    #[test]
    fn a_moving_scan_is_skewed_like_a_real_one() {
        // Driving at 10 m/s along +x past a wall at y = 5: each column is cast from its own pose,
        // so in the frame of the scan's start the last columns are displaced by v * t.
        let mut world = flat_world();
        world.insert_objects(vec![Object {
            instance_id: 3,
            kind: ObjectKind::Building,
            world_from_object: Pose::from_translation(Vector::new(0.0, 5.1, 2.0)),
            shape: SharedShape::cuboid(50.0, 0.1, 2.0),
            footprint_radius_m: 50.0,
        }]);
        let model = os1().noiseless();
        let start = Vector::new(0.013, 0.027, 1.0);
        let moving = move |t: f64| Pose::from_translation(start + Vector::new(10.0 * t as f32, 0.0, 0.0));
        let scan = cast_scan(&world, &model, &moving, 0.0, 1);
        let ring = 31;
        let mut checked = 0;
        for column in 0..model.columns {
            let p = scan.point(ring, column);
            if p.instance_id != 3 {
                continue;
            }
            // In the world, via the pose at the point's own time: exactly on the wall face.
            let at_own_time = moving(p.time_offset_s as f64) * p.position();
            assert!((at_own_time.y - 5.0).abs() < 1e-3, "{at_own_time:?}");
            // Via the scan-start pose: shifted back by v * t along x.
            let at_start = moving(0.0) * p.position();
            assert!((at_own_time.x - at_start.x - 10.0 * p.time_offset_s).abs() < 1e-3);
            checked += 1;
        }
        assert!(checked > 500, "{checked} wall returns");
        assert!((scan.point(ring, 2047).time_offset_s - 0.09995).abs() < 1e-4);
    }

    #[test]
    fn column_candidates_hit_what_the_bvh_hits() {
        // A tilted and an upright LiDAR, moving among many objects: the per-column candidate
        // lists and the terrain walks chained from ring to ring must give exactly the hits of
        // the plain per-ray cast through parry's BVH (upright, every ring's walk is chained).
        let world = World::generate(&Scenario::embedded_default().spec.world);
        let model = os1().noiseless();
        let road = &world.roads[0];
        for (k, tilt) in [
            (
                200,
                Rot3::from_rotation_z(0.8) * Rot3::from_rotation_y(0.1) * Rot3::from_rotation_x(-0.07),
            ),
            (600, Rot3::from_rotation_z(-2.1)),
        ] {
            let a = road.centreline[k];
            let base = Vector::new(a[0] + 0.003, a[1] + 0.002, world.height_at_clamped(a[0], a[1]) + 1.9);
            let at = move |t: f64| Pose::from_parts(base + Vector::new(5.0 * t as f32, 2.0 * t as f32, 0.0), tilt);
            scan_equals_per_ray_casts(&world, &model, &at);
        }
    }

    fn scan_equals_per_ray_casts(world: &World, model: &LidarModel, at: &(dyn Fn(f64) -> Pose + Sync)) {
        let scan = cast_scan(world, model, at, 0.0, 1);
        let mut objects = 0;
        for p in &scan.points {
            let pose = at(p.time_offset_s as f64);
            let ray = Ray::new(
                pose.translation,
                pose.rotation * model.ray_dir(p.ring as usize, p.column as usize),
            );
            let want = world.cast_ray_with(&ray, model.max_range_m, &world.actors_at(p.time_offset_s as f64));
            match want {
                Some(h) if h.distance_m >= model.min_range_m => {
                    assert_eq!(
                        (p.range_m, p.class, p.instance_id),
                        (h.distance_m, h.class.index(), h.instance_id),
                        "ring {} column {}",
                        p.ring,
                        p.column
                    );
                    objects += (h.instance_id != 0) as usize;
                }
                _ => assert!(!p.is_return(), "ring {} column {}", p.ring, p.column),
            }
        }
        assert!(objects > 1000, "{objects} object hits");
    }

    #[test]
    fn same_seed_same_scan_bit_for_bit_whatever_the_threads() {
        let world = World::generate(&Scenario::embedded_ci().spec.world);
        let model = LidarModel::from_spec(&LidarSpec::default(), 10.0);
        let pose = Pose::from_parts(
            Vector::new(1.234, -2.345, world.height_at_clamped(1.234, -2.345) + 1.9),
            Rot3::from_rotation_z(0.7),
        );
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool")
            .install(|| cast_scan(&world, &model, &|_| pose, 4.0, 77));
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool")
            .install(|| cast_scan(&world, &model, &|_| pose, 4.0, 77));
        assert_eq!(one, two);
        let other = cast_scan(&world, &model, &|_| pose, 4.0, 78);
        assert_ne!(one, other, "another seed draws other noise");
    }
}
