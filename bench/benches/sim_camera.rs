//! `sim/camera/*`: one 640x400 frame (RGB + label + depth, with readback) of the default
//! scenario from a pose on the road. The adapter is whatever wgpu finds (llvmpipe on a machine
//! without a GPU); its name is printed.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use parry3d::math::{Pose, Rot3, Vector};
use sim::{CameraModel, CameraRenderer, Scenario, World};

fn camera(c: &mut Criterion) {
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let model = CameraModel::from_spec(&scenario.spec.sensors.camera);
    let road = &world.roads[0];
    let (a, b) = (road.centreline[40], road.centreline[41]);
    let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
    let pose = Pose::from_parts(Vector::new(a[0] + 0.003, a[1] + 0.002, world.height_at_clamped(a[0], a[1]) + 1.9), Rot3::from_rotation_z(yaw));
    let mut renderer = CameraRenderer::new(&world, &model, 45.0, 30.0).expect("a graphics adapter (install mesa-vulkan-drivers)");
    eprintln!("camera adapter: {}", renderer.adapter_name());
    let mut group = c.benchmark_group("sim/camera");
    group.sample_size(20);
    group.throughput(Throughput::Elements((model.width_px * model.height_px) as u64));
    group.bench_function("640x400", |bench| {
        bench.iter(|| {
            let frame = renderer.render(&world, &pose, 0.0).expect("render");
            assert!(frame.label.iter().any(|&c| c != 0), "a real frame sees more than sky");
            frame
        })
    });
    group.finish();
    eprintln!("last frame: {:?}", renderer.stats());
}

criterion_group!(benches, camera);
criterion_main!(benches);
