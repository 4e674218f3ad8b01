//! End-to-end tests of the recordings: MCAP with Foxglove schemas, the RELLIS-3D layout.

use std::path::PathBuf;

use sim::drive::routes;
use sim::record::mcap::{Recorder, read, read_bytes};
use sim::simulate::Simulator;
use sim::{Frame, Scenario, World};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ufo-bench-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn simulate(frames: u32) -> (Vec<Frame>, parry3d::math::Pose) {
    let mut scenario = Scenario::embedded_ci();
    scenario.spec.drive.frames = frames;
    scenario.spec.drive.pose_drift_m_per_m = 0.01;
    let world = World::generate(&scenario.spec.world);
    let mut sim = Simulator::new(&world, &scenario.spec).expect("a graphics adapter");
    let drive = sim.drive(routes(1, 1).0[0], 0);
    let frames = (0..drive.frames.len())
        .map(|i| sim.frame(&drive, i, 0).expect("frame"))
        .collect();
    (frames, sim.lidar.base_from_lidar)
}

fn record(frames: &[Frame], base_from_lidar: &parry3d::math::Pose, path: &std::path::Path) {
    let mut r = Recorder::create(path).expect("create");
    for f in frames {
        r.write(f, base_from_lidar).expect("write");
    }
    r.finish().expect("finish");
}

#[test]
fn mcap_round_trip_keeps_every_field_and_is_byte_identical() {
    let (frames, base) = simulate(3);
    let dir = scratch("mcap");
    let (a, b) = (dir.join("a.mcap"), dir.join("b.mcap"));
    record(&frames, &base, &a);
    assert!(!dir.join("a.mcap.tmp").exists(), "the temporary file is renamed");
    let (again, _) = simulate(3);
    record(&again, &base, &b);
    assert_eq!(
        std::fs::read(&a).expect("a"),
        std::fs::read(&b).expect("b"),
        "same scenario and seed, same bytes"
    );
    let back = read(&a).expect("read");
    assert_eq!(back.len(), frames.len());
    for (got, want) in back.iter().zip(&frames) {
        assert_eq!(got.index, want.index);
        assert!((got.stamp_s - want.stamp_s).abs() < 1e-9);
        assert_eq!(got.scan.points, want.scan.points);
        assert_eq!((got.scan.beams, got.scan.columns), (want.scan.beams, want.scan.columns));
        assert_eq!(got.image, want.image);
        assert_eq!(got.camera, want.camera);
        assert_eq!(got.slam_world_from_lidar, want.slam_world_from_lidar);
        assert_eq!(got.exact_world_from_lidar, want.exact_world_from_lidar);
        assert_eq!(got.bev_truth, want.bev_truth);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn recordings_use_foxglove_schemas() {
    let (frames, base) = simulate(1);
    let dir = scratch("schemas");
    let path = dir.join("s.mcap");
    record(&frames, &base, &path);
    let bytes = std::fs::read(&path).expect("read");
    let mut seen = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        let schema = m.channel.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "protobuf");
        assert_eq!(m.channel.message_encoding, "protobuf");
        seen.insert(m.channel.topic.clone(), schema.name.clone());
    }
    let want = [
        ("/lidar/points", "foxglove.PointCloud"),
        ("/camera/image", "foxglove.RawImage"),
        ("/camera/label", "foxglove.RawImage"),
        ("/camera/depth", "foxglove.RawImage"),
        ("/camera/calibration", "foxglove.CameraCalibration"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/pose", "foxglove.PoseInFrame"),
        ("/pose/exact", "foxglove.PoseInFrame"),
        ("/bev/truth", "foxglove.Grid"),
    ];
    for (topic, schema) in want {
        assert_eq!(seen.get(topic).map(String::as_str), Some(schema), "{topic}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn truncated_or_corrupt_recordings_are_errors() {
    let (frames, base) = simulate(2);
    let dir = scratch("corrupt");
    let path = dir.join("c.mcap");
    record(&frames, &base, &path);
    let bytes = std::fs::read(&path).expect("read");
    let truncated = &bytes[..bytes.len() / 2];
    let e = read_bytes(truncated, "c.mcap (truncated)").expect_err("truncated must fail");
    assert!(e.to_string().contains("c.mcap"), "{e}");
    for at in [bytes.len() / 3, bytes.len() / 2, 2 * bytes.len() / 3] {
        let mut flipped = bytes.clone();
        flipped[at] ^= 0x40;
        let e = read_bytes(&flipped, "c.mcap (flipped)").expect_err("a flipped byte must fail");
        assert!(e.to_string().contains("c.mcap"), "{e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rellis_layout_round_trip() {
    use sim::record::rellis::{CameraFormat, camera_stem, export, import, import_sequence};
    let (frames, _) = simulate(3);
    let dir = scratch("rellis");
    export(&dir, &frames, CameraFormat::Png).expect("export");
    let stem = camera_stem(frames[1].index, frames[1].stamp_s);
    for f in [
        "poses.txt".to_string(),
        "calib.txt".into(),
        "camera_info.txt".into(),
        "transforms.yaml".into(),
        "lidar.txt".into(),
        "os1_cloud_node_kitti_bin/000000.bin".into(),
        "os1_cloud_node_semantickitti_label_id/000002.label".into(),
        format!("pylon_camera_node/{stem}.png"),
        format!("pylon_camera_node_label_id/{stem}.png"),
    ] {
        assert!(dir.join(&f).exists(), "{f}");
    }
    assert!(stem.starts_with("frame000001-"), "{stem}");
    // RELLIS-3D's sizes: 16 bytes a point, 4 bytes a label, all rays.
    let n = frames[0].scan.points.len();
    assert_eq!(
        std::fs::metadata(dir.join("os1_cloud_node_kitti_bin/000000.bin"))
            .expect("bin")
            .len() as usize,
        16 * n
    );
    let back = import(&dir, frames[0].scan.beams, 10.0).expect("import");
    assert_eq!(back, import_sequence(&dir).expect("beams from lidar.txt"));
    assert_eq!(back.len(), frames.len());
    for (got, want) in back.iter().zip(&frames) {
        for (g, w) in got.scan.points.iter().zip(&want.scan.points) {
            assert_eq!(
                (g.x, g.y, g.z, g.intensity, g.class, g.ring, g.column),
                (w.x, w.y, w.z, w.intensity, w.class, w.ring, w.column)
            );
        }
        assert_eq!(got.index, want.index);
        assert!(
            (got.stamp_s - want.stamp_s).abs() < 1e-3,
            "the stamp comes from the name"
        );
        assert_eq!(got.image.rgb, want.image.rgb);
        assert_eq!(got.image.label, want.image.label);
        let (gp, wp) = (got.slam_world_from_lidar, want.slam_world_from_lidar);
        assert!((gp.translation - wp.translation).length() < 1e-5);
        assert!(gp.rotation.dot(wp.rotation).abs() > 1.0 - 1e-6);
        let (gc, wc) = (&got.camera, &want.camera);
        assert_eq!(
            (gc.fx_px, gc.fy_px, gc.cx_px, gc.cy_px),
            (wc.fx_px, wc.fy_px, wc.cx_px, wc.cy_px)
        );
        assert!((gc.lidar_from_optical.translation - wc.lidar_from_optical.translation).length() < 1e-5);
    }
    // Bad input names the file.
    std::fs::write(dir.join("poses.txt"), "1 2 3\n").expect("write");
    let e = import(&dir, 32, 10.0).expect_err("bad poses");
    assert!(
        e.to_string().contains("poses.txt") && e.to_string().contains("expected 12"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The dataset as distributed: JPEG camera frames with stamps in their names, label images for
/// some frames only, the calibration and poses in `../calibration/SEQUENCE/`, and an OS1 frame
/// whose x points backward.
#[test]
fn a_rellis_sequence_as_the_dataset_ships_it_imports() {
    use sim::record::rellis::{CameraFormat, camera_stem, export, import_sequence};
    let (frames, _) = simulate(3);
    let root = scratch("rellis-dataset");
    let dir = root.join("00003");
    export(&dir, &frames, CameraFormat::Jpeg).expect("export");
    // Calibration and poses where the dataset's downloads unpack them.
    let calibration = root.join("calibration").join("00003");
    std::fs::create_dir_all(&calibration).expect("mkdir");
    for f in ["poses.txt", "camera_info.txt", "transforms.yaml"] {
        std::fs::rename(dir.join(f), calibration.join(f)).expect("move");
    }
    std::fs::remove_file(dir.join("calib.txt")).expect("no calib.txt");
    std::fs::remove_file(dir.join("lidar.txt")).expect("the dataset has none");
    // The dataset's 64 rings (the CI scenario's LiDAR has another count: import by the hint).
    let beams = frames[0].scan.beams;
    std::fs::write(dir.join("lidar.txt"), format!("beams {beams}\n")).expect("hint");
    // Label images for the first frame only.
    for f in &frames[1..] {
        let stem = camera_stem(f.index, f.stamp_s);
        std::fs::remove_file(dir.join("pylon_camera_node_label_id").join(format!("{stem}.png"))).expect("rm");
    }
    assert!(
        dir.join("pylon_camera_node")
            .join(format!("{}.jpg", camera_stem(frames[0].index, frames[0].stamp_s)))
            .exists()
    );
    let back = import_sequence(&dir).expect("import");
    assert_eq!(back.len(), frames.len());
    // JPEG: close to the rendered pixels, not equal.
    let diff = |a: &[u8], b: &[u8]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (*x as i32 - *y as i32).abs() as f64)
            .sum::<f64>()
            / a.len() as f64
    };
    for (got, want) in back.iter().zip(&frames) {
        let d = diff(&got.image.rgb, &want.image.rgb);
        assert!(d < 6.0, "mean JPEG error {d:.2} per channel");
    }
    assert_eq!(back[0].image.label, frames[0].image.label);
    assert!(
        back[1].image.label.iter().all(|&c| c == sim::UNKNOWN_LABEL),
        "no label image"
    );

    // Turned half a turn about z, as RELLIS-3D's OS1 frame is to ours: the importer turns it back.
    let turn = parry3d::math::Pose::from_parts(
        parry3d::math::Vector::ZERO,
        parry3d::math::Rot3::from_rotation_z(std::f32::consts::PI),
    );
    let mut turned = frames.clone();
    for f in &mut turned {
        for p in &mut f.scan.points {
            (p.x, p.y) = (-p.x, -p.y);
        }
        f.slam_world_from_lidar *= turn.inverse();
        f.camera.lidar_from_optical = turn * f.camera.lidar_from_optical;
    }
    let turned_dir = root.join("turned");
    export(&turned_dir, &turned, CameraFormat::Png).expect("export");
    let back = import_sequence(&turned_dir).expect("import");
    for (got, want) in back.iter().zip(&frames) {
        for (g, w) in got.scan.points.iter().zip(&want.scan.points) {
            assert!((g.x - w.x).abs() < 1e-4 && (g.y - w.y).abs() < 1e-4 && g.z == w.z);
        }
        let (gp, wp) = (got.slam_world_from_lidar, want.slam_world_from_lidar);
        assert!((gp.translation - wp.translation).length() < 1e-4);
        assert!(gp.rotation.dot(wp.rotation).abs() > 1.0 - 1e-5);
        let (gc, wc) = (got.camera.lidar_from_optical, want.camera.lidar_from_optical);
        assert!((gc.translation - wc.translation).length() < 1e-4);
        assert!(gc.rotation.dot(wc.rotation).abs() > 1.0 - 1e-5);
    }
    let _ = std::fs::remove_dir_all(&root);
}
