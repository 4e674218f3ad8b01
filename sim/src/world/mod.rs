//! The procedural world: relief, roads, potholes and puddles, materials, objects and moving actors, all
//! parry colliders carrying class and instance id; [`World::generate`] builds it.

pub mod actor;
pub mod generate;
pub mod material;
pub mod mesh;
pub mod noise_field;
pub mod object;
pub mod place;
pub mod pothole;
pub mod puddle;
pub mod road;
pub mod terrain;

pub use generate::{ActorAt, World, WorldHit};
pub use mesh::WorldMesh;
pub use object::{Object, ObjectKind};
