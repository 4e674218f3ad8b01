//! The frame type the pipeline reads: one LiDAR scan, one camera image, the poses and the
//! calibration, and (from the simulator only) the exact truths.

use parry3d::math::Pose;

use crate::bev::BevGrid;
use crate::sensor::camera::model::CameraModel;
use crate::sensor::camera::render::CameraFrame;
use crate::sensor::lidar::model::Scan;

/// The exact BEV truth of one frame, on a grid in the LiDAR frame.
#[derive(Clone, Debug, PartialEq)]
pub struct BevTruth {
    pub grid: BevGrid,
    /// Class index per cell, row-major (rows along x), `UNKNOWN_LABEL` outside the world.
    pub labels: Vec<u8>,
}

/// One frame of a sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Index within its sequence.
    pub index: u32,
    /// Simulated (or recorded) time of the scan's start, seconds.
    pub stamp_s: f64,
    /// The LiDAR pose as SLAM reports it: what the pipeline aggregates with.
    pub slam_world_from_lidar: Pose,
    /// The exact LiDAR pose (simulator only).
    pub exact_world_from_lidar: Option<Pose>,
    /// The scan, every ray, RELLIS-3D order.
    pub scan: Scan,
    /// The image: RGB, the exact label image and depth (depth empty when not recorded).
    pub image: CameraFrame,
    /// Intrinsics and the LiDAR-to-camera extrinsics.
    pub camera: CameraModel,
    /// Exact BEV truth (simulator only).
    pub bev_truth: Option<BevTruth>,
}
