//! The LiDAR: its model (presets, rays, returns) and the scan cast against the world.

pub mod model;
pub mod scan;

pub use model::{LidarModel, LidarPoint, Scan};
