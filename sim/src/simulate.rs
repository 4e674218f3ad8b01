//! Simulating a sequence: drive, then at every frame a LiDAR scan (each column from the pose
//! at its own time), a camera image exposed as the sweep crosses the camera's axis (from the
//! pose of then) and the exact BEV truth.

use parry3d::math::Vector;

use crate::bev::{BevGrid, rasterize_truth};
use crate::drive::{Drive, Route, drive};
use crate::frame::{BevTruth, Frame};
use crate::scenario::spec::ScenarioSpec;
use crate::sensor::camera::light::{Exposure, Look};
use crate::sensor::camera::model::CameraModel;
use crate::sensor::camera::render::{CameraError, CameraRenderer};
use crate::sensor::lidar::model::LidarModel;
use crate::sensor::lidar::scan::cast_scan;
use crate::world::generate::World;

/// Everything needed to simulate a scenario's sequences.
pub struct Simulator<'w> {
    pub world: &'w World,
    pub lidar: LidarModel,
    pub camera: CameraModel,
    pub grid: BevGrid,
    renderer: CameraRenderer,
    spec: ScenarioSpec,
    /// Wall time of the last [`Simulator::frame`]: LiDAR, camera, BEV truth, milliseconds
    /// (the camera's overlaps the other two).
    pub last_times_ms: [f64; 3],
}

impl<'w> Simulator<'w> {
    /// Opens the camera renderer for a world.
    pub fn new(world: &'w World, spec: &ScenarioSpec) -> Result<Simulator<'w>, CameraError> {
        let lidar =
            LidarModel::from_spec(&spec.sensors.lidar, spec.drive.frame_rate_hz).with_wetness(spec.weather.wetness);
        let camera = CameraModel::from_spec(&spec.sensors.camera);
        let renderer = CameraRenderer::new(world, &camera, &Look::from_spec(spec))?;
        Ok(Simulator {
            world,
            lidar,
            camera,
            grid: BevGrid::for_preset(spec.pipeline.preset),
            renderer,
            spec: spec.clone(),
            last_times_ms: [0.0; 3],
        })
    }

    /// When the camera is exposed, seconds after a scan's start: as the sweep crosses its
    /// optical axis ([`LidarModel::time_facing_s`]).
    pub fn camera_delay_s(&self) -> f64 {
        self.lidar
            .time_facing_s(self.camera.lidar_from_optical.rotation * Vector::Z) as f64
    }

    /// The adapter the camera renders on.
    pub fn adapter_name(&self) -> &str {
        self.renderer.adapter_name()
    }

    /// Drives one sequence (physics only).
    pub fn drive(&self, route: Route, sequence: u64) -> Drive {
        drive(
            self.world,
            &self.spec.drive,
            route,
            self.lidar.base_from_lidar,
            sequence,
        )
    }

    /// Senses frame `index` of a drive.
    pub fn frame(&mut self, drive: &Drive, index: usize, sequence: u64) -> Result<Frame, CameraError> {
        let poses = drive.frames[index];
        let base_from_lidar = self.lidar.base_from_lidar;
        let pose_at = |t: f64| drive.world_from_base_at(t) * base_from_lidar;
        let seed = crate::rng::mix(crate::rng::mix(self.world.spec.seed, 0x5CA9 + sequence), index as u64);
        let ms = |since: std::time::Instant| since.elapsed().as_secs_f64() * 1e3;
        // The camera is exposed as the sweep crosses its optical axis, from the pose of then:
        // the returns it sees are then within a few milliseconds of it (the LiDAR frame of
        // each column is the pose at the column's own time), as on a synchronised rig; exposed
        // at the scan's start instead, half a turn (50 ms at 10 Hz) of the vehicle's motion
        // lay between them, and the returns missed the edges they were cast at by pixels.
        let camera_t = poses.stamp_s + self.camera_delay_s();
        let camera_pose = pose_at(camera_t);
        // The camera renders while the LiDAR casts and the truth is rasterised: each is a
        // function of the world and the frame's poses alone, so the frame is the same bit for
        // bit; the renderer's serial stretches (submission, binning, readback) leave a core
        // to the caster.
        let (world, lidar, grid) = (self.world, &self.lidar, &self.grid);
        let renderer = &mut self.renderer;
        let exposure = Exposure::for_sequence(&self.spec, sequence);
        // The render on a thread of its own (it mostly waits for llvmpipe's threads), the
        // caster on the whole rayon pool.
        let ((scan, labels, lidar_ms, truth_ms), (image, camera_ms)) = std::thread::scope(|s| {
            let camera = s.spawn(|| {
                let t = std::time::Instant::now();
                let image = renderer.render(world, &camera_pose, camera_t, &exposure, crate::rng::mix(seed, 0xCA3E));
                (image, ms(t))
            });
            let t0 = std::time::Instant::now();
            let scan = cast_scan(world, lidar, &pose_at, poses.stamp_s, seed);
            let lidar_ms = ms(t0);
            let t1 = std::time::Instant::now();
            let labels = rasterize_truth(world, &poses.exact_world_from_lidar, poses.stamp_s, grid);
            let rest = (scan, labels, lidar_ms, ms(t1));
            (rest, camera.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
        });
        let image = image?;
        self.last_times_ms = [lidar_ms, camera_ms, truth_ms];
        Ok(Frame {
            index: index as u32,
            stamp_s: poses.stamp_s,
            slam_world_from_lidar: poses.slam_world_from_lidar,
            exact_world_from_lidar: Some(poses.exact_world_from_lidar),
            scan,
            image,
            camera: self.camera.clone(),
            bev_truth: Some(BevTruth {
                grid: self.grid,
                labels,
            }),
        })
    }
}
