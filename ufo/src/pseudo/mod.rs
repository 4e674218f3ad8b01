//! Pseudo-labels (section III-A): aggregation with uncertainty (Eq. 1-4), their files, and the
//! audit against exact truth that only a simulator can give.

pub mod aggregate;
pub mod audit;
pub mod labels;

pub use aggregate::{PseudoConfig, PseudoLabels};
