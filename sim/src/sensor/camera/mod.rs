//! The camera: pinhole model and calibration (Eq. 1), the world as triangles, the light and
//! the sensor (sun, sky, shadows, weather, exposure, noise), and the wgpu renderer: the sun's
//! shadow pass, a geometry pass writing exact labels, depth and surfaces, a full-screen pass
//! shading RGB from them.

mod gpu;
pub mod light;
pub mod mesh;
pub mod model;
pub mod palette;
pub mod render;

pub use light::{Exposure, Look, SensorNoise};
pub use model::CameraModel;
pub use render::{CameraError, CameraFrame, CameraRenderer};
