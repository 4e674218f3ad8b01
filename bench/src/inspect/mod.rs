//! Looking at a scenario without running the pipeline: its world as PNGs, one scan and one frame.

pub mod scan;
pub mod world;
