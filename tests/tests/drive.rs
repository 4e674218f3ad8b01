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
        assert!(d.min_clearance_m > 0.05, "{route:?}: the body touched the terrain ({} m)", d.min_clearance_m);
        assert!(d.max_path_error_m < 1.0, "{route:?}: strayed {} m from the road", d.max_path_error_m);
        // It drives at about the requested speed.
        let travelled: f32 = d.frames[50..].windows(2).map(|w| (w[1].world_from_base.translation - w[0].world_from_base.translation).length()).sum();
        let speed = travelled / 9.9;
        let want = scenario.spec.drive.speed_mps;
        assert!((speed - want).abs() < 0.25 * want, "{route:?}: {speed} m/s, asked {want}");
        // Real poses: the body pitches and rolls with the terrain.
        let tilt = d.frames.iter().map(|f| (f.world_from_base.rotation * parry3d::math::Vector::Z).z).fold(1.0f32, f32::min);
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
    let err = |k: usize| (a.frames[k].slam_world_from_lidar.translation - a.frames[k].world_from_lidar.translation).length();
    assert_eq!(err(0), 0.0);
    assert!(err(29) > 0.0);
}
