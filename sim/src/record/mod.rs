//! Recordings: MCAP with Foxglove schemas, and the RELLIS-3D folder layout both ways.

pub mod mcap;
pub mod rellis;
