//! The camera: pinhole model and calibration (Eq. 1), the world as triangles, and the wgpu
//! renderer writing RGB, exact labels and depth in one pass.

mod gpu;
pub mod mesh;
pub mod model;
pub mod render;

pub use model::CameraModel;
pub use render::{CameraError, CameraFrame, CameraRenderer};
