//! Ray casting against the world: the terrain's min-max height pyramid, closed-form casts for
//! the primitives of objects, and the per-column candidate grid of the LiDAR.

pub mod object_grid;
pub mod primitive;
pub mod terrain;
