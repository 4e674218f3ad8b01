//! `sim/camera/*`: one 640x400 frame (RGB + label + depth, with readback) of the default
//! scenario from a pose on the road: `640x400` as the scenario has it (sun shadows, exposure,
//! vignetting, blur and sensor noise), `640x400_no_shadows` without the shadow pass and
//! `640x400_ideal` without shadows, blur and noise (the shading alone); `160x100` is the
//! scenario's look with the CI scenario's image size (a sixteenth of the pixels, and the
//! coarser levels of detail that size allows): what a frame costs beyond its pixels. The
//! adapter is whatever wgpu finds (llvmpipe on a machine without a GPU); its name is printed.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sim::sensor::camera::SensorNoise;
use sim::{CameraModel, CameraRenderer, Exposure, Look, Scenario, World};

fn camera(c: &mut Criterion) {
    let scenario = Scenario::embedded_default();
    let world = World::generate(&scenario.spec.world);
    let model = CameraModel::from_spec(&scenario.spec.sensors.camera);
    let small = CameraModel::from_spec(&sim::scenario::spec::CameraSpec {
        width_px: 160,
        height_px: 100,
        ..scenario.spec.sensors.camera.clone()
    });
    let pose = world.pose_on_road(40, 1.9).expect("the default world has a road");
    let full = Look::from_spec(&scenario.spec);
    let looks = [
        ("640x400", &model, full.clone()),
        (
            "640x400_no_shadows",
            &model,
            Look {
                shadows: false,
                ..full.clone()
            },
        ),
        (
            "640x400_ideal",
            &model,
            Look {
                shadows: false,
                sensor: SensorNoise::NONE,
                ..full.clone()
            },
        ),
        ("160x100", &small, full),
    ];
    let mut group = c.benchmark_group("sim/camera");
    group.sample_size(20);
    for (name, model, look) in looks {
        group.throughput(Throughput::Elements((model.width_px * model.height_px) as u64));
        let mut renderer =
            CameraRenderer::new(&world, model, &look).expect("a graphics adapter (install mesa-vulkan-drivers)");
        eprintln!("camera adapter: {}", renderer.adapter_name());
        group.bench_function(name, |bench| {
            bench.iter(|| {
                let frame = renderer
                    .render(&world, &pose, 0.0, &Exposure::NEUTRAL, 1)
                    .expect("render");
                assert!(frame.label.iter().any(|&c| c != 0), "a real frame sees more than sky");
                frame
            })
        });
        eprintln!("{name}: last frame {:?}", renderer.stats());
    }
    group.finish();
}

criterion_group!(benches, camera);
criterion_main!(benches);
