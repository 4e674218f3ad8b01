//! Simulating a sequence: drive, then at every frame a LiDAR scan (each column from the pose
//! at its own time), a camera image at the frame's time and the exact BEV truth.

use crate::bev::{BevGrid, rasterize_truth};
use crate::drive::{Drive, Route, drive};
use crate::frame::{BevTruth, Frame};
use crate::scenario::spec::ScenarioSpec;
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
    /// Wall time of the last [`Simulator::frame`]: LiDAR, camera, BEV truth, milliseconds.
    pub last_times_ms: [f64; 3],
}

impl<'w> Simulator<'w> {
    /// Opens the camera renderer for a world.
    pub fn new(world: &'w World, spec: &ScenarioSpec) -> Result<Simulator<'w>, CameraError> {
        let lidar = LidarModel::from_spec(&spec.sensors.lidar, spec.drive.frame_rate_hz);
        let camera = CameraModel::from_spec(&spec.sensors.camera);
        let renderer = CameraRenderer::new(
            world,
            &camera,
            spec.sensors.camera.sun_elevation_deg,
            spec.sensors.camera.sun_azimuth_deg,
        )?;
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
        let t0 = std::time::Instant::now();
        let scan = cast_scan(self.world, &self.lidar, &pose_at, poses.stamp_s, seed);
        let t1 = std::time::Instant::now();
        let image = self
            .renderer
            .render(self.world, &poses.exact_world_from_lidar, poses.stamp_s)?;
        let t2 = std::time::Instant::now();
        let labels = rasterize_truth(self.world, &poses.exact_world_from_lidar, poses.stamp_s, &self.grid);
        let ms = |a: std::time::Instant, b: std::time::Instant| (b - a).as_secs_f64() * 1e3;
        self.last_times_ms = [ms(t0, t1), ms(t1, t2), ms(t2, std::time::Instant::now())];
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
