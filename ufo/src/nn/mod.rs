//! The networks and the engine they run on: the sparse 3D engine ([`sparse`]), the UFO fusion
//! network ([`fusion`]) and the image segmentation network ([`seg2d`]).

pub mod engine;
pub mod fusion;
pub mod seg2d;
pub mod sparse;
pub mod sparse_kernel;
