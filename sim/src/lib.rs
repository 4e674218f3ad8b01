//! `sim`: procedural off-road worlds with exact labels.
//!
//! A scenario ([`Scenario`]) describes the world; [`World::generate`] builds it (terrain
//! heightfield, materials, objects, actors, all parry colliders carrying class and instance
//! id); [`bev::rasterize_truth`] gives the exact BEV truth for any pose. No files, wall clock
//! or global RNG inside: every random stream is seeded from the scenario.

//! # Layout (the data flow)
//! - [`scenario`]: the scenario file, parsed then checked;
//! - [`world`]: relief, roads, puddles, materials, objects, actors -> [`World`];
//! - [`raycast`]: terrain pyramid, primitives, per-column candidates;
//! - [`sensor`]: [`sensor::lidar`] (model, scan) and [`sensor::camera`] (model, mesh, render);
//! - [`bev`]: the exact BEV truth; [`drive`]: the rapier3d vehicle; [`simulate`]: a frame of all;
//! - [`record`]: MCAP and RELLIS-3D.

pub mod bev;
pub mod class;
pub mod drive;
pub mod frame;
pub mod fs;
pub mod grid;
pub mod pose;
pub mod raycast;
pub mod record;
pub mod rng;
pub mod scenario;
pub mod sensor;
pub mod simulate;
pub mod world;

pub use bev::BevGrid;
pub use class::{Class, SKY_LABEL, UNKNOWN_LABEL, sky_as_void};
pub use frame::{BevTruth, Frame};
pub use grid::GridSpec;
pub use scenario::{Scenario, ScenarioError, ScenarioSpec};
pub use sensor::camera::{CameraError, CameraFrame, CameraModel, CameraRenderer, Exposure, Look};
pub use sensor::lidar::{LidarModel, LidarPoint, Scan};
pub use world::{ActorAt, Object, ObjectKind, World, WorldHit, WorldMesh};

/// Re-exported so users of the world speak the same geometry types.
pub use parry3d;
