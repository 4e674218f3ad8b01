//! End-to-end tests of scenario loading and world generation.

use std::collections::VecDeque;
use std::f32::consts::FRAC_PI_3;

use parry3d::math::{Pose, Rot3, Vector};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::SharedShape;
use sim::bev::rasterize_truth;
use sim::{BevGrid, Class, Object, ObjectKind, Scenario, World};

fn ci_world() -> World {
    World::generate(&Scenario::embedded_ci().spec.world)
}

#[test]
fn shipped_scenarios_all_load() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("scenarios folder") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
            names.push(s.name);
        }
    }
    names.sort();
    for required in ["ci", "default", "forest", "meadow", "quarry", "wetland"] {
        assert!(
            names.iter().any(|n| n == required),
            "missing scenario {required}: {names:?}"
        );
    }
}

#[test]
fn same_seed_same_world_bit_for_bit_whatever_the_threads() {
    let spec = Scenario::embedded_ci().spec.world;
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool")
        .install(|| World::generate(&spec));
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("pool")
        .install(|| World::generate(&spec));
    assert_eq!(one.fingerprint(), two.fingerprint());
    assert!(
        one.heights
            .iter()
            .zip(&two.heights)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    assert_eq!(one.class_map, two.class_map);
    assert_eq!(one.objects.len(), two.objects.len());
    // A different seed gives a different world.
    let mut other = spec.clone();
    other.seed += 1;
    assert_ne!(World::generate(&other).fingerprint(), one.fingerprint());
}

#[test]
fn ground_coverage_matches_the_scenario() {
    // Tolerance: 0.5 percentage points of the world's area (quantile thresholds hit the
    // target to a few samples; the rest is the road's own dirt shoulders and ties).
    for scenario in [Scenario::embedded_ci(), Scenario::embedded_default()] {
        let world = World::generate(&scenario.spec.world);
        let got = world.ground_coverage();
        let c = &scenario.spec.world.coverage;
        for (class, want) in [
            (Class::Dirt, c.dirt),
            (Class::Rubble, c.rubble),
            (Class::Puddle, c.puddle),
            (Class::Void, c.void),
        ] {
            let have = got[class.index() as usize];
            assert!(
                (have - want as f64).abs() <= 0.005,
                "{}: {class} covers {have:.4}, scenario asks {want}",
                scenario.name
            );
        }
        assert!(
            got[Class::Road.index() as usize] > 0.01,
            "{}: road missing",
            scenario.name
        );
        assert!(
            got[Class::Grass.index() as usize] > 0.3,
            "{}: grass fills the rest",
            scenario.name
        );
    }
}

#[test]
fn puddles_are_flat_and_lie_in_depressions() {
    for scenario in [Scenario::embedded_ci(), Scenario::embedded_default()] {
        let world = World::generate(&scenario.spec.world);
        let g = world.grid;
        let wet = |i: usize| world.ground[i] == Class::Puddle;
        let mut seen = vec![false; g.len()];
        let mut components = 0;
        for start in 0..g.len() {
            if !wet(start) || seen[start] {
                continue;
            }
            components += 1;
            let level = world.heights[start];
            assert_eq!(level, world.water_level_m[start]);
            let mut queue = VecDeque::from([start]);
            seen[start] = true;
            while let Some(c) = queue.pop_front() {
                let (ix, iy) = (c % g.nx, c / g.nx);
                assert_eq!(
                    world.heights[c].to_bits(),
                    level.to_bits(),
                    "{}: puddle not flat at ({ix}, {iy})",
                    scenario.name
                );
                let nbs = [
                    (ix > 0).then(|| c - 1),
                    (ix + 1 < g.nx).then(|| c + 1),
                    (iy > 0).then(|| c - g.nx),
                    (iy + 1 < g.ny).then(|| c + g.nx),
                ];
                for nb in nbs.into_iter().flatten() {
                    if wet(nb) {
                        if !seen[nb] {
                            seen[nb] = true;
                            queue.push_back(nb);
                        }
                    } else {
                        assert!(
                            world.heights[nb] >= level,
                            "{}: dry neighbour of a puddle at ({ix}, {iy}) is below the water ({} < {level})",
                            scenario.name,
                            world.heights[nb]
                        );
                    }
                }
            }
        }
        assert!(components > 3, "{}: only {components} puddles", scenario.name);
    }
}

/// Puddle samples of `world` within the driven surface of its first road (the loop the drives
/// follow).
fn puddle_samples_on_the_loop(world: &World) -> usize {
    let road = &world.roads[0];
    let hw = road.width_m * 0.5;
    let g = world.grid;
    (0..g.len())
        .filter(|&i| world.ground[i] == Class::Puddle)
        .filter(|&i| {
            let p = g.position(i % g.nx, i / g.nx);
            road.centreline
                .iter()
                .any(|c| (c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2) <= hw * hw)
        })
        .count()
}

#[test]
fn the_default_worlds_potholes_put_water_where_the_drives_go() {
    let spec = Scenario::embedded_default().spec.world;
    assert!(spec.roads.potholes_per_km > 0.0);
    let with = World::generate(&spec);
    let without = World::generate(&sim::scenario::spec::WorldSpec {
        roads: sim::scenario::spec::RoadSpec {
            potholes_per_km: 0.0,
            ..spec.roads.clone()
        },
        ..spec.clone()
    });
    // The relief's puddles keep off the road (depressions with their bottom on it stay dry),
    // so on the loop's surface there is (nearly) no water without potholes; with them, at
    // least 10 m^2 (0.1 m samples). The total puddle area is the scenario's either way.
    let (on, off) = (puddle_samples_on_the_loop(&with), puddle_samples_on_the_loop(&without));
    assert!(
        on >= 1000 && on > 20 * off.max(1),
        "{on} puddle samples on the loop with potholes, {off} without"
    );
    let share = |w: &World| w.ground_coverage()[Class::Puddle.index() as usize];
    assert!((share(&with) - share(&without)).abs() < 0.001);
}

#[test]
fn road_grade_is_bounded() {
    for scenario in [Scenario::embedded_ci(), Scenario::embedded_default()] {
        let world = World::generate(&scenario.spec.world);
        let max_grade = scenario.spec.world.roads.max_grade;
        // The profile's grade: a baseline with an end in a pothole (up to 25 cm deep) is not.
        let in_hole = |p: [f32; 2]| world.potholes.iter().any(|h| h.depth_at(p) > 0.0);
        for road in &world.roads {
            // Over 2 m baselines; micro-relief (1 cm on roads) may add 0.01 m / 2 m = 0.005.
            let step = 4;
            for i in (0..road.centreline.len().saturating_sub(step)).step_by(step) {
                let (a, b) = (road.centreline[i], road.centreline[i + step]);
                if in_hole(a) || in_hole(b) {
                    continue;
                }
                let ds = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                let (ha, hb) = (
                    world.height_at(a[0], a[1]).expect("inside"),
                    world.height_at(b[0], b[1]).expect("inside"),
                );
                let grade = (hb - ha).abs() / ds;
                assert!(
                    grade <= max_grade + 0.01,
                    "{}: grade {grade:.3} at sample {i} exceeds {max_grade}",
                    scenario.name
                );
            }
        }
    }
}

#[test]
fn every_class_appears_in_the_default_scenario() {
    let world = World::generate(&Scenario::embedded_default().spec.world);
    let mut present = [false; Class::COUNT];
    for c in &world.class_map {
        present[c.index() as usize] = true;
    }
    // Dynamic: the actors, in the BEV truth of a LiDAR placed 8 m behind each.
    let grid = BevGrid::paper_crop(0.2);
    for k in 0..world.actors.len() {
        let ([x, y], yaw) = world.actors[k].planar_pose_at(0.0);
        let pose = Pose::from_parts(
            Vector::new(
                x - 8.0 * yaw.cos(),
                y - 8.0 * yaw.sin(),
                world.height_at_clamped(x, y) + 1.9,
            ),
            Rot3::from_rotation_z(yaw),
        );
        if rasterize_truth(&world, &pose, 0.0, &grid).contains(&Class::Dynamic.index()) {
            present[Class::Dynamic.index() as usize] = true;
        }
    }
    for class in Class::ALL {
        assert!(
            present[class.index() as usize],
            "class {class} missing from the default world"
        );
    }
}

#[test]
fn heightfield_convention_matches_height_at() {
    // parry's heightfield is Y-up; the world is Z-up. A vertical ray must land on height_at.
    let world = ci_world();
    let (lo, hi) = world.grid.bounds();
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    for _ in 0..500 {
        let (x, y) = (lo[0] + (hi[0] - lo[0]) * next(), lo[1] + (hi[1] - lo[1]) * next());
        let ray = Ray::new(Vector::new(x, y, 100.0), Vector::NEG_Z);
        let hit = world
            .terrain
            .cast_ray_and_get_normal(&world.world_from_terrain, &ray, 200.0, true)
            .expect("terrain below");
        let z = 100.0 - hit.time_of_impact;
        let want = world.height_at(x, y).expect("inside");
        assert!(
            (z - want).abs() < 1e-3,
            "at ({x}, {y}) parry hits {z}, height_at {want}"
        );
        assert!(hit.normal.z > 0.0, "normal points up");
    }
}

#[test]
fn a_ray_hit_carries_the_object_label() {
    let mut world = World::generate(&flat_spec());
    world.insert_objects(vec![Object {
        instance_id: 42,
        kind: ObjectKind::Rock,
        world_from_object: Pose::from_translation(Vector::new(5.0, 0.0, 0.0)),
        shape: SharedShape::cuboid(0.5, 0.5, 0.5),
        footprint_radius_m: 0.7,
    }]);
    // Horizontal ray from the origin at 0.25 m height along +x: hits the cube face at 4.5 m.
    let hit = world
        .cast_ray(&Ray::new(Vector::new(0.0, 0.0, 0.25), Vector::X), 50.0, 0.0)
        .expect("hit");
    assert!((hit.distance_m - 4.5).abs() < 1e-4, "{}", hit.distance_m);
    assert_eq!((hit.class, hit.instance_id), (Class::Static, 42));
    // Straight down elsewhere: the flat ground at z = 0, grass, terrain instance.
    let hit = world
        .cast_ray(&Ray::new(Vector::new(-3.013, 2.027, 1.5), Vector::NEG_Z), 50.0, 0.0)
        .expect("hit");
    assert!((hit.distance_m - 1.5).abs() < 1e-4);
    assert_eq!((hit.class, hit.instance_id), (Class::Grass, 0));
}

#[test]
fn the_world_truth_is_the_top_surface_within_reach() {
    use sim::world::generate::TRUTH_REACH_M;
    let mut world = World::generate(&flat_spec());
    let ball = |id: u32, x: f32, z: f32, r: f32| Object {
        instance_id: id,
        kind: ObjectKind::Tree,
        world_from_object: Pose::from_translation(Vector::new(x, 0.0, z)),
        shape: SharedShape::ball(r),
        footprint_radius_m: r,
    };
    // On flat ground at z = 0: a crown wholly above the reach (6.9 m), one through it, one
    // below it.
    world.insert_objects(vec![
        ball(1, -10.0, 10.0, 2.0),
        ball(2, 0.0, 7.5, 1.0),
        ball(3, 10.0, 3.0, 1.0),
    ]);
    let at = |x: f32, y: f32| {
        let (ix, iy) = world.grid.nearest(x, y).expect("inside");
        let i = world.grid.index(ix, iy);
        (world.class_map[i], world.top_m[i])
    };
    // Under the high crown: the ground.
    assert_eq!(at(-10.0, 0.0), (Class::Grass, 0.0));
    // Through the ceiling: the crown, at the ceiling (its top is 8.5 m up).
    let (class, top) = at(0.0, 0.0);
    assert_eq!(class, Class::Tree);
    assert!((top - TRUTH_REACH_M).abs() < 1e-4, "{top}");
    // 0.75 m off the axis the ball's underside is 6.84 m up: in reach; 0.95 m off, 7.19 m: out
    // of it.
    assert_eq!(at(0.0, 0.75).0, Class::Tree);
    assert_eq!(at(0.0, 0.95).0, Class::Grass);
    // Below the ceiling: its top surface, 4 m up.
    let (class, top) = at(10.0, 0.0);
    assert_eq!(class, Class::Tree);
    assert!((top - 4.0).abs() < 1e-3, "{top}");
}

fn flat_spec() -> sim::scenario::spec::WorldSpec {
    tests::flat_empty_spec(40.0, 0.05).world
}

#[test]
fn bev_truth_of_a_placed_box_lands_in_the_right_cells_for_a_rotated_pose() {
    let mut world = World::generate(&flat_spec());
    // A box 2 m along x by 1 m along y, 1 m tall, centred at world (10, 5), turned 30 degrees.
    let box_pose = Pose::from_parts(Vector::new(10.0, 5.0, 0.5), Rot3::from_rotation_z(FRAC_PI_3 / 2.0));
    world.insert_objects(vec![Object {
        instance_id: 7,
        kind: ObjectKind::Building,
        world_from_object: box_pose,
        shape: SharedShape::cuboid(1.0, 0.5, 0.5),
        footprint_radius_m: 1.2,
    }]);
    // The LiDAR at (4, -3), 1.8 m up, heading 60 degrees.
    let lidar = Pose::from_parts(Vector::new(4.0, -3.0, 1.8), Rot3::from_rotation_z(FRAC_PI_3));
    let grid = BevGrid::paper_crop(0.2);
    let truth = rasterize_truth(&world, &lidar, 0.0, &grid);
    let (mut inside, mut static_cells) = (0, 0);
    for row in 0..grid.rows() {
        for col in 0..grid.cols() {
            let (x, y) = grid.cell_centre(row, col);
            let in_world = lidar * Vector::new(x, y, 0.0);
            let in_box = box_pose.inverse() * Vector::new(in_world.x, in_world.y, 0.5);
            let label = truth[row * grid.cols() + col];
            // Margin: half a world sample (the class map is sampled at 0.05 m).
            let (mx, my) = (in_box.x.abs(), in_box.y.abs());
            if mx < 1.0 - 0.05 && my < 0.5 - 0.05 {
                assert_eq!(label, Class::Static.index(), "cell ({row}, {col}) inside the box");
                inside += 1;
            } else if mx > 1.0 + 0.05 || my > 0.5 + 0.05 {
                let expected = if world.grid.nearest(in_world.x, in_world.y).is_some() {
                    Class::Grass.index()
                } else {
                    sim::UNKNOWN_LABEL
                };
                assert_eq!(label, expected, "cell ({row}, {col}) outside the box");
            }
            if label == Class::Static.index() {
                static_cells += 1;
            }
        }
    }
    // The box covers 2 m^2 = 50 cells of 0.04 m^2.
    assert!((40..=60).contains(&static_cells), "{static_cells} static cells");
    assert!(inside > 30);
    // Where the box is, in the LiDAR frame: in front (x > 0) and to the left or right as
    // computed by hand: p_lidar = R(-60deg) (p_world - t) = R(-60)(6, 8) = (6 cos60 + 8 sin60, -6 sin60 + 8 cos60).
    let expect = (6.0 * 0.5 + 8.0 * 0.866_025_4, -6.0 * 0.866_025_4 + 8.0 * 0.5);
    let (row, col) = grid.cell_of(expect.0, expect.1).expect("in crop");
    assert_eq!(truth[row * grid.cols() + col], Class::Static.index());
}

#[test]
fn an_actor_moves_and_is_dynamic() {
    let world = ci_world();
    assert!(!world.actors.is_empty());
    let a = &world.actors[0];
    let (p0, _) = a.planar_pose_at(0.0);
    let (p1, _) = a.planar_pose_at(1.0);
    let moved = ((p0[0] - p1[0]).powi(2) + (p0[1] - p1[1]).powi(2)).sqrt();
    assert!(
        moved > 0.5 * a.speed_mps && moved <= a.speed_mps * 1.001 + 1e-3,
        "moved {moved} m in 1 s at {} m/s",
        a.speed_mps
    );
    let pose = world.actor_pose(0, 1.0);
    let hit = world
        .cast_ray(
            &Ray::new(pose.translation + Vector::new(0.0, 0.0, 5.0), Vector::NEG_Z),
            10.0,
            1.0,
        )
        .expect("hit");
    assert_eq!(hit.class, Class::Dynamic);
    assert_eq!(hit.instance_id, a.object.instance_id);
}

/// Nearest hit of a ray on a triangle soup (Moller-Trumbore, both faces), brute force.
fn mesh_hit(mesh: &sim::WorldMesh, ray: &Ray, max_t: f32) -> Option<(f32, usize)> {
    let v = |i: u32| Vector::from_array(mesh.positions[i as usize]);
    let mut best: Option<(f32, usize)> = None;
    for (k, t) in mesh.triangles.iter().enumerate() {
        let (a, b, c) = (v(t[0]), v(t[1]), v(t[2]));
        let (e1, e2) = (b - a, c - a);
        let p = ray.dir.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-12 {
            continue;
        }
        let s = ray.origin - a;
        let u = s.dot(p) / det;
        let q = s.cross(e1);
        let w = ray.dir.dot(q) / det;
        if u < 0.0 || w < 0.0 || u + w > 1.0 {
            continue;
        }
        let d = e2.dot(q) / det;
        if d >= 0.0 && d <= max_t && best.is_none_or(|b| d < b.0) {
            best = Some((d, k));
        }
    }
    best
}

#[test]
fn the_world_mesh_is_what_the_lidar_sees() {
    // The CI world as triangles (terrain exact, curved primitives within 2 mm), and rays of a
    // scan from the road: a brute-force cast through the mesh meets what the project's caster
    // meets, within the tessellation's allowance, with the class of the face hit.
    use sim::sensor::lidar::scan::cast_hits;
    let world = ci_world();
    let mesh = world.triangle_mesh(0.0, sim::world::mesh::DEFAULT_TOLERANCE_M);
    assert_eq!(mesh.triangles.len(), mesh.class.len());
    let g = world.grid;
    assert!(
        mesh.triangles.len() > 2 * (g.nx - 1) * (g.ny - 1),
        "objects beside the terrain"
    );
    let model = sim::LidarModel::from_spec(&Scenario::embedded_ci().spec.sensors.lidar, 10.0).noiseless();
    let pose = world.pose_on_road(3, 1.9).expect("a road");
    let hits = cast_hits(&world, &model, &pose, 0.0);
    let (mut same, mut close, mut both, mut same_class, mut compared) = (0, 0, 0, 0, 0);
    for column in (0..model.columns).step_by(16) {
        for ring in (0..model.beams).step_by(3) {
            let ray = Ray::new(pose.translation, pose.rotation * model.ray_dir(ring, column));
            let ours = hits[column * model.beams + ring];
            let theirs = mesh_hit(&mesh, &ray, model.max_range_m);
            compared += 1;
            same += (ours.is_some() == theirs.is_some()) as usize;
            if let (Some(a), Some((t, k))) = (ours, theirs) {
                both += 1;
                close += ((a.distance_m - t).abs() <= 0.01) as usize;
                same_class += (a.class.index() == mesh.class[k]) as usize;
            }
        }
    }
    assert!(both > compared / 3, "{both} of {compared} rays hit");
    assert!(
        same * 1000 >= compared * 998,
        "hit or miss agrees on {same} of {compared}"
    );
    assert!(close * 100 >= both * 98, "range within 1 cm on {close} of {both}");
    assert!(same_class * 100 >= both * 95, "class agrees on {same_class} of {both}");
}
