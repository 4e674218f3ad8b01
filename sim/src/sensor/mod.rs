//! The sensors: a spinning multi-beam LiDAR and a rendered pinhole camera, both with exact labels.

pub mod camera;
pub mod lidar;
