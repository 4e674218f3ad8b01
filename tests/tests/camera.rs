//! End-to-end tests of the camera: calibration against the LiDAR, determinism, labels.

use parry3d::math::Pose;
use sim::sensor::lidar::model::Scan;
use sim::sensor::lidar::scan::cast_scan;
use sim::{CameraFrame, CameraModel, CameraRenderer, Class, Exposure, LidarModel, Look, Scenario, World};

fn road_pose(world: &World, k: usize, height_m: f32) -> Pose {
    world.pose_on_road(k, height_m).expect("a road")
}

/// A noiseless scan and a frame from each of the given road poses of the default world.
fn still_scans(road_indices: &[usize]) -> (CameraModel, Vec<(Scan, CameraFrame)>) {
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let lidar = LidarModel::from_spec(&scenario.spec.sensors.lidar, 10.0).noiseless();
    let camera = CameraModel::from_spec(&scenario.spec.sensors.camera);
    let mut renderer = CameraRenderer::new(&world, &camera, &Look::default()).expect("a graphics adapter");
    let shots = road_indices
        .iter()
        .map(|&k| {
            let pose = road_pose(&world, k, lidar.base_from_lidar.translation.z);
            let scan = cast_scan(&world, &lidar, &|_| pose, 0.0, 1);
            let frame = renderer
                .render(&world, &pose, 0.0, &Exposure::NEUTRAL, 3)
                .expect("render");
            (scan, frame)
        })
        .collect();
    (camera, shots)
}

/// Eq. 1 with K and T from `sim`: every LiDAR point the depth image shows unoccluded lands on a
/// pixel of its own class, for at least 99% of them.
#[test]
fn lidar_points_project_onto_pixels_of_their_class() {
    let (camera, shots) = still_scans(&[0, 300, 600]);
    let (mut checked, mut agree, mut occluded) = (0usize, 0usize, 0usize);
    for (scan, frame) in &shots {
        for p in scan.returns() {
            let Some((u, v, depth)) = camera.project(p.position()) else {
                continue;
            };
            let i = (v as u32 * frame.width + u as u32) as usize;
            let d_img = frame.depth_m[i];
            // Visible: the depth image agrees with the point's depth within 3% + 5 cm.
            if d_img <= 0.0 || (d_img - depth).abs() > 0.03 * depth + 0.05 {
                occluded += 1;
                continue;
            }
            checked += 1;
            if frame.label[i] == p.class {
                agree += 1;
            }
        }
    }
    let rate = agree as f64 / checked as f64;
    eprintln!(
        "calibration: {agree} of {checked} visible points agree ({:.2}%), {occluded} occluded",
        100.0 * rate
    );
    assert!(checked > 5_000, "{checked} visible points");
    assert!(
        rate >= 0.99,
        "only {:.2}% of {checked} visible points land on a pixel of their class",
        100.0 * rate
    );
}

/// The camera draws the surfaces the LiDAR hits: round objects are tessellated to within half a
/// pixel of their true outline at every distance, so a scan's returns land on drawn pixels, not
/// on the sky, but for a few right at silhouettes. With the fixed 6 and 12 segments around of
/// before, 1% of these scans' returns landed on the sky (crowns beyond 35 m mostly).
#[test]
fn returns_land_on_drawn_surfaces_not_on_the_sky() {
    let (camera, shots) = still_scans(&[0, 150, 300, 450, 600, 750, 900]);
    let (mut projected, mut sky) = (0usize, 0usize);
    for (scan, frame) in &shots {
        for p in scan.returns() {
            let Some((u, v, _)) = camera.project(p.position()) else {
                continue;
            };
            projected += 1;
            sky += (frame.depth_m[v as usize * frame.width as usize + u as usize] <= 0.0) as usize;
        }
    }
    let share = sky as f64 / projected as f64;
    eprintln!("{sky} of {projected} returns on sky pixels ({share:.4})");
    assert!(projected > 20_000, "{projected} returns in the image");
    // Measured: 82 of 55,515 (0.15%); 547 (0.99%) with the fixed tessellation.
    assert!(share < 0.004, "{sky} of {projected} returns land on sky pixels");
}

#[test]
fn renders_are_bit_identical_across_runs() {
    let scenario = Scenario::embedded_ci();
    let world = World::generate(&scenario.spec.world);
    let camera = CameraModel::from_spec(&scenario.spec.sensors.camera);
    let pose = road_pose(&world, 10, 1.9);
    let mut a = CameraRenderer::new(&world, &camera, &Look::default()).expect("adapter");
    let first = a.render(&world, &pose, 0.5, &Exposure::NEUTRAL, 3).expect("render");
    let again = a.render(&world, &pose, 0.5, &Exposure::NEUTRAL, 3).expect("render");
    let mut b = CameraRenderer::new(&world, &camera, &Look::default()).expect("adapter");
    let other = b.render(&world, &pose, 0.5, &Exposure::NEUTRAL, 3).expect("render");
    assert_eq!(first, again);
    assert_eq!(first, other);
    // A real image: sky (void) on top, ground below, several classes.
    let w = first.width as usize;
    assert!(first.label[..w].contains(&Class::Void.index()), "the top row shows sky");
    let mut seen = [false; Class::COUNT];
    for &c in &first.label {
        seen[c as usize] = true;
    }
    assert!(seen.iter().filter(|&&s| s).count() >= 4, "classes seen: {seen:?}");
    assert!(first.depth_m.iter().any(|&d| d > 1.0));
}

/// The light: with sun shadows some ground pixels fall to the sky's light alone and none gets
/// brighter; the labels do not change; under a fully overcast sky there is no sun, so shadows
/// on or off give the same image; doubling the exposure doubles every unclipped value.
#[test]
fn shadows_darken_without_touching_labels_and_exposure_scales_values() {
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let camera = CameraModel::from_spec(&scenario.spec.sensors.camera);
    // The pose of `ufo-bench scan`: a tall tree's shadow falls across the road ahead.
    let pose = road_pose(&world, 0, 1.9);
    let render = |look: &Look, exposure: &Exposure| {
        let mut r = CameraRenderer::new(&world, &camera, look).expect("adapter");
        r.render(&world, &pose, 0.0, exposure, 1).expect("render")
    };
    let lit = Look::clear(45.0, 30.0);
    let flat = Look {
        shadows: false,
        ..lit.clone()
    };
    let (with, without) = (render(&lit, &Exposure::NEUTRAL), render(&flat, &Exposure::NEUTRAL));
    assert_eq!(with.label, without.label, "shadows change no label");
    let luma = |p: &[u8]| p.iter().map(|&v| v as u32).sum::<u32>();
    let (mut darker, mut brighter) = (0usize, 0usize);
    for (i, (a, b)) in with.rgb.chunks(3).zip(without.rgb.chunks(3)).enumerate() {
        let ground = matches!(
            Class::from_index(with.label[i]),
            Some(Class::Road | Class::Grass | Class::Dirt)
        );
        if luma(a) + 3 < luma(b) {
            darker += ground as usize;
        }
        if luma(a) > luma(b) + 3 {
            brighter += 1;
        }
    }
    let pixels = with.label.len();
    eprintln!("shadowed ground pixels: {darker} of {pixels}; brighter: {brighter}");
    assert!(darker > pixels / 100, "a shadow on the ground: {darker} pixels");
    assert_eq!(brighter, 0, "shadows only take light away");

    let overcast = Look {
        overcast: 1.0,
        ..lit.clone()
    };
    let no_shadow_pass = Look {
        shadows: false,
        ..overcast.clone()
    };
    assert_eq!(
        render(&overcast, &Exposure::NEUTRAL).rgb,
        render(&no_shadow_pass, &Exposure::NEUTRAL).rgb,
        "no sun, no shadows"
    );

    let double = Exposure { gain_rgb: [2.0; 3] };
    let bright = render(&flat, &double);
    let mut compared = 0;
    for (&a, &b) in bright.rgb.iter().zip(&without.rgb) {
        if b < 120 {
            assert!(
                (a as i32 - 2 * b as i32).abs() <= 2,
                "{b} exposed twice as long gives {a}"
            );
            compared += 1;
        }
    }
    assert!(compared > pixels, "{compared} values compared");
}
