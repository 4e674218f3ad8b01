//! `ufo`: the UFO pipeline of `../shared/paper/ufo.tex` on recordings: image segmentation,
//! pseudo-labels with uncertainty (Eq. 1-4), their audit against exact truth, the fusion
//! network (sparse 3D U-Nets with attentive fusion, BEV compression, 2D U-Net), its
//! uncertainty-weighted training (Eq. 5) and the metrics.

pub mod crop;
pub mod metrics;
pub mod nn;
pub mod pseudo;
pub mod segment;
pub mod train;
pub mod voxel;

pub use metrics::ConfusionMatrix;
pub use pseudo::{PseudoConfig, PseudoLabels};
pub use segment::Segmenter;
