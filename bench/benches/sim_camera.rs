//! `sim/camera/*`: one 640x400 frame (RGB + label + depth, with readback) of the default
//! scenario from a pose on the road. The adapter is whatever wgpu finds (llvmpipe on a machine
//! without a GPU); its name is printed.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sim::{CameraModel, CameraRenderer, Scenario, World};

fn camera(c: &mut Criterion) {
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let model = CameraModel::from_spec(&scenario.spec.sensors.camera);
    let pose = world.pose_on_road(40, 1.9).expect("the default world has a road");
    let mut renderer =
        CameraRenderer::new(&world, &model, 45.0, 30.0).expect("a graphics adapter (install mesa-vulkan-drivers)");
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
