//! End-to-end tests of the drive: rapier's ray-cast vehicle on the terrain.

use sim::drive::{drive, routes};
use sim::{LidarModel, Scenario, World};

#[test]
fn the_vehicle_follows_the_road_on_its_wheels() {
    let mut scenario = Scenario::embedded_ci();
    scenario.spec.drive.frames = 150; // 15 s at 10 Hz, about 75 m
    let world = World::generate(&scenario.spec.world);
    let lidar = LidarModel::from_spec(&scenario.spec.sensors.lidar, scenario.spec.drive.frame_rate_hz);
    let (train, eval) = routes(2, 1);
    for route in [train[0], train[1], eval[0]] {
        let d = drive(&world, &scenario.spec.drive, route, lidar.base_from_lidar, 0);
        assert_eq!(d.frames.len(), 150);
        assert_eq!(d.min_wheels_in_contact, 4, "{route:?}: a wheel left the ground");
        assert!(
            d.min_clearance_m > 0.05,
            "{route:?}: the body touched the terrain ({} m)",
            d.min_clearance_m
        );
        assert!(
            d.max_path_error_m < 1.0,
            "{route:?}: strayed {} m from the road",
            d.max_path_error_m
        );
        // It drives at about the requested speed.
        let travelled: f32 = d.frames[50..]
            .windows(2)
            .map(|w| (w[1].exact_world_from_base.translation - w[0].exact_world_from_base.translation).length())
            .sum();
        let speed = travelled / 9.9;
        let want = scenario.spec.drive.speed_mps;
        assert!(
            (speed - want).abs() < 0.25 * want,
            "{route:?}: {speed} m/s, asked {want}"
        );
        // Real poses: the body pitches and rolls with the terrain.
        let tilt = d
            .frames
            .iter()
            .map(|f| (f.exact_world_from_base.rotation * parry3d::math::Vector::Z).z)
            .fold(1.0f32, f32::min);
        assert!(tilt < 0.9999, "{route:?}: the body never tilted");
    }
}

#[test]
fn same_scenario_same_drive() {
    let mut scenario = Scenario::embedded_ci();
    scenario.spec.drive.frames = 30;
    scenario.spec.drive.pose_drift_m_per_m = 0.01;
    let world = World::generate(&scenario.spec.world);
    let lidar = LidarModel::from_spec(&scenario.spec.sensors.lidar, 10.0);
    let route = routes(1, 1).0[0];
    let a = drive(&world, &scenario.spec.drive, route, lidar.base_from_lidar, 3);
    let b = drive(&world, &scenario.spec.drive, route, lidar.base_from_lidar, 3);
    assert_eq!(a.frames, b.frames);
    // Drift: the SLAM pose wanders from the exact one, and grows.
    let err = |k: usize| {
        (a.frames[k].slam_world_from_lidar.translation - a.frames[k].exact_world_from_lidar.translation).length()
    };
    assert_eq!(err(0), 0.0);
    assert!(err(29) > 0.0);
}

#[test]
fn actors_move_between_frames_and_are_dynamic_in_lidar_and_camera() {
    use parry3d::math::{Pose, Rot3, Vector};
    use sim::sensor::lidar::scan::cast_scan;
    use sim::{CameraModel, CameraRenderer, Class, Exposure, Look};
    let scenario = Scenario::embedded_ci();
    let world = World::generate(&scenario.spec.world);
    let lidar = LidarModel::from_spec(&scenario.spec.sensors.lidar, 10.0).noiseless();
    let camera = CameraModel::from_spec(&scenario.spec.sensors.camera);
    let mut renderer = CameraRenderer::new(&world, &camera, &Look::default()).expect("a graphics adapter");
    // A LiDAR standing 7 m behind the first actor at t = 0, looking at it.
    let ([x, y], yaw) = world.actors[0].planar_pose_at(0.0);
    let (px, py) = (x - 7.0 * yaw.cos() + 0.0013, y - 7.0 * yaw.sin() + 0.0017);
    let pose = Pose::from_parts(
        Vector::new(px, py, world.height_at_clamped(px, py) + 1.9),
        Rot3::from_rotation_z(yaw),
    );
    let id = world.actors[0].object.instance_id;
    let centroid = |t: f64| {
        let scan = cast_scan(&world, &lidar, &|_| pose, t, 1);
        let pts: Vec<Vector> = scan
            .returns()
            .filter(|p| p.instance_id == id)
            .map(|p| {
                assert_eq!(p.class, Class::Dynamic.index());
                pose * p.position()
            })
            .collect();
        assert!(pts.len() > 20, "the actor is seen at t = {t}: {} points", pts.len());
        pts.iter().fold(Vector::ZERO, |a, p| a + *p) / pts.len() as f32
    };
    let (c0, c1) = (centroid(0.0), centroid(0.5));
    let moved = (c1 - c0).length();
    let speed = world.actors[0].speed_mps;
    assert!(
        moved > 0.3 * speed && moved < 1.0 * speed,
        "the actor's points moved {moved} m in 0.5 s at {speed} m/s"
    );
    let frame = renderer
        .render(&world, &pose, 0.0, &Exposure::NEUTRAL, 1)
        .expect("render");
    let dynamic = frame.label.iter().filter(|&&c| c == Class::Dynamic.index()).count();
    assert!(dynamic > 50, "{dynamic} dynamic pixels in the camera");
}
