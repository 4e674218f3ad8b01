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
    let (frames, _) = simulate(3);
    let dir = scratch("rellis");
    sim::record::rellis::export(&dir, &frames).expect("export");
    for f in [
        "poses.txt",
        "calib.txt",
        "camera_info.txt",
        "transforms.yaml",
        "os1_cloud_node_kitti_bin/000000.bin",
        "os1_cloud_node_semantickitti_label_id/000002.label",
        "pylon_camera_node/000001.png",
        "pylon_camera_node_label_id/000001.png",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    // RELLIS-3D's sizes: 16 bytes a point, 4 bytes a label, all rays.
    let n = frames[0].scan.points.len();
    assert_eq!(
        std::fs::metadata(dir.join("os1_cloud_node_kitti_bin/000000.bin"))
            .expect("bin")
            .len() as usize,
        16 * n
    );
    let back = sim::record::rellis::import(&dir, frames[0].scan.beams, 10.0).expect("import");
    assert_eq!(back.len(), frames.len());
    for (got, want) in back.iter().zip(&frames) {
        for (g, w) in got.scan.points.iter().zip(&want.scan.points) {
            assert_eq!(
                (g.x, g.y, g.z, g.intensity, g.class, g.ring, g.column),
                (w.x, w.y, w.z, w.intensity, w.class, w.ring, w.column)
            );
        }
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
    let e = sim::record::rellis::import(&dir, 32, 10.0).expect_err("bad poses");
    assert!(
        e.to_string().contains("poses.txt") && e.to_string().contains("expected 12"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
