//! `sim`: procedural off-road worlds with exact labels.
//!
//! A scenario ([`Scenario`]) describes the world; [`World::generate`] builds it (terrain
//! heightfield, materials, objects, actors, all parry colliders carrying class and instance
//! id); [`bev::rasterize_truth`] gives the exact BEV truth for any pose. No files, wall clock
//! or global RNG inside: every random stream is seeded from the scenario.

pub mod actor;
pub mod bev;
pub mod camera_mesh;
pub mod camera_model;
pub mod camera_render;
pub mod class;
pub mod drive;
pub mod frame;
pub mod grid;
pub mod lidar;
pub mod lidar_scan;
pub mod material;
pub mod noise_field;
pub mod object;
pub mod object_grid;
pub mod object_place;
pub mod primitive_raycast;
pub mod rng;
pub mod record_mcap;
pub mod record_rellis;
pub mod road;
pub mod scenario;
pub mod simulate;
pub mod scenario_check;
pub mod terrain;
pub mod terrain_puddle;
pub mod terrain_raycast;
pub mod world;

pub use bev::BevGrid;
pub use camera_model::CameraModel;
pub use camera_render::{CameraError, CameraFrame, CameraRenderer};
pub use class::{Class, UNKNOWN_LABEL};
pub use frame::{BevTruth, Frame};
pub use grid::GridSpec;
pub use lidar::{LidarModel, LidarPoint, Scan};
pub use object::{Object, ObjectKind};
pub use scenario::ScenarioSpec;
pub use scenario_check::{Scenario, ScenarioError};
pub use world::{ActorAt, World, WorldHit};

/// Re-exported so users of the world speak the same geometry types.
pub use parry3d;
