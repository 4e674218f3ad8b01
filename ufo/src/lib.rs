//! `ufo`: the UFO pipeline of `../shared/paper/ufo.tex` on recordings: image segmentation,
//! pseudo-labels with uncertainty (Eq. 1-4), their audit against exact truth, and the metrics.
//! The fusion network and its training (issue 6) are not built yet.

pub mod audit;
pub mod metrics;
pub mod pseudo;
pub mod seg2d;
pub mod segment;

pub use metrics::ConfusionMatrix;
pub use pseudo::{PseudoConfig, PseudoLabels};
pub use segment::Segmenter;
