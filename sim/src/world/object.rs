//! Objects of the world: each is one parry collider (a shape, or a compound of shapes) with a
//! class and an instance id, so a ray hit carries its exact label.

use parry3d::math::{Pose, Rot3, Vector};
use parry3d::shape::SharedShape;

use crate::class::Class;

/// What an object is. The class follows from the kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    Tree,
    Bush,
    Rock,
    Log,
    Pole,
    Fence,
    Building,
    Person,
    Vehicle,
}

impl ObjectKind {
    /// The paper's class of this kind.
    pub fn class(self) -> Class {
        match self {
            ObjectKind::Tree => Class::Tree,
            ObjectKind::Bush => Class::Bush,
            ObjectKind::Rock | ObjectKind::Log | ObjectKind::Pole | ObjectKind::Fence | ObjectKind::Building => {
                Class::Static
            }
            ObjectKind::Person | ObjectKind::Vehicle => Class::Dynamic,
        }
    }

    /// The RELLIS-3D ontology id of this kind.
    pub fn rellis_id(self) -> u32 {
        match self {
            ObjectKind::Tree => 4,
            ObjectKind::Bush => 19,
            ObjectKind::Rock => 9,
            ObjectKind::Log => 15,
            ObjectKind::Pole => 5,
            ObjectKind::Fence => 18,
            ObjectKind::Building => 12,
            ObjectKind::Person => 17,
            ObjectKind::Vehicle => 8,
        }
    }

    /// Lower-case name for reports.
    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Tree => "tree",
            ObjectKind::Bush => "bush",
            ObjectKind::Rock => "rock",
            ObjectKind::Log => "log",
            ObjectKind::Pole => "pole",
            ObjectKind::Fence => "fence",
            ObjectKind::Building => "building",
            ObjectKind::Person => "person",
            ObjectKind::Vehicle => "vehicle",
        }
    }
}

/// Instance id of the terrain; objects count up from 1.
pub const TERRAIN_INSTANCE: u32 = 0;

/// One object: a collider in the world with its label.
#[derive(Clone)]
pub struct Object {
    /// Unique within the world; 0 is the terrain.
    pub instance_id: u32,
    pub kind: ObjectKind,
    /// The collider's pose (for an actor: its pose at time 0).
    pub world_from_object: Pose,
    /// The collider, in the object's frame (z up).
    pub shape: SharedShape,
    /// Radius of the object's footprint around its origin, metres (for spacing and culling).
    pub footprint_radius_m: f32,
}

impl std::fmt::Debug for Object {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Object")
            .field("instance_id", &self.instance_id)
            .field("kind", &self.kind)
            .field("world_from_object", &self.world_from_object)
            .field("footprint_radius_m", &self.footprint_radius_m)
            .finish()
    }
}

impl Object {
    /// The object's class.
    pub fn class(&self) -> Class {
        self.kind.class()
    }
}

/// Rotation turning parry's Y-aligned primitives (cylinder, cone, capsule_y) upright in our
/// Z-up frames.
pub fn y_up_to_z_up() -> Rot3 {
    Rot3::from_rotation_x(std::f32::consts::FRAC_PI_2)
}

/// A pose from a translation and a yaw about z.
pub fn pose_xyz_yaw(x: f32, y: f32, z: f32, yaw: f32) -> Pose {
    Pose::from_parts(Vector::new(x, y, z), Rot3::from_rotation_z(yaw))
}

/// Shapes, each in an object frame whose origin is on the ground under the object, z up.
pub mod shapes {
    use super::*;

    /// A tree: trunk and crown; conifers get a cone, broadleaves a ball.
    pub fn tree(height_m: f32, conifer: bool) -> (SharedShape, f32) {
        let trunk_r = (0.012 * height_m + 0.08).min(0.6);
        if conifer {
            let trunk_h = 0.3 * height_m;
            let crown_h = height_m - trunk_h * 0.6;
            let crown_r = 0.2 * height_m;
            let parts = vec![
                (
                    Pose::from_parts(Vector::new(0.0, 0.0, trunk_h * 0.5 - 0.2), y_up_to_z_up()),
                    SharedShape::cylinder(trunk_h * 0.5 + 0.2, trunk_r),
                ),
                (
                    Pose::from_parts(Vector::new(0.0, 0.0, height_m - crown_h * 0.5), y_up_to_z_up()),
                    SharedShape::cone(crown_h * 0.5, crown_r),
                ),
            ];
            (SharedShape::compound(parts), crown_r)
        } else {
            let crown_r = 0.27 * height_m;
            let trunk_h = height_m - crown_r;
            let parts = vec![
                (
                    Pose::from_parts(Vector::new(0.0, 0.0, trunk_h * 0.5 - 0.2), y_up_to_z_up()),
                    SharedShape::cylinder(trunk_h * 0.5 + 0.2, trunk_r),
                ),
                (
                    Pose::from_translation(Vector::new(0.0, 0.0, height_m - crown_r)),
                    SharedShape::ball(crown_r),
                ),
            ];
            (SharedShape::compound(parts), crown_r)
        }
    }

    /// A bush: two or three overlapping balls whose top is at `height_m`.
    pub fn bush(height_m: f32, lobes: &[(f32, f32, f32)]) -> (SharedShape, f32) {
        let r = height_m * 0.55;
        let mut parts = vec![(
            Pose::from_translation(Vector::new(0.0, 0.0, height_m - r)),
            SharedShape::ball(r),
        )];
        let mut reach = r;
        for &(dx, dy, scale) in lobes {
            let rr = r * scale;
            parts.push((
                Pose::from_translation(Vector::new(dx * r, dy * r, height_m - r - (r - rr))),
                SharedShape::ball(rr),
            ));
            reach = reach.max((dx * r).hypot(dy * r) + rr);
        }
        (SharedShape::compound(parts), reach)
    }

    /// A rock: the convex hull of the given points (object frame, partly below ground).
    pub fn rock(points: &[Vector]) -> Option<(SharedShape, f32)> {
        let reach = points.iter().map(|p| p.x.hypot(p.y)).fold(0.0, f32::max);
        SharedShape::convex_hull(points).map(|s| (s, reach))
    }

    /// A fallen log along the object's x axis.
    pub fn log(length_m: f32, radius_m: f32) -> (SharedShape, f32) {
        // Y-aligned cylinder turned to lie along x (rotate about z by 90 degrees).
        let lying = Rot3::from_rotation_z(std::f32::consts::FRAC_PI_2);
        let parts = vec![(
            Pose::from_parts(Vector::new(0.0, 0.0, radius_m * 0.8), lying),
            SharedShape::cylinder(length_m * 0.5, radius_m),
        )];
        (SharedShape::compound(parts), length_m * 0.5)
    }

    /// A pole (utility or marker post).
    pub fn pole(height_m: f32, radius_m: f32) -> (SharedShape, f32) {
        let parts = vec![(
            Pose::from_parts(Vector::new(0.0, 0.0, height_m * 0.5 - 0.3), y_up_to_z_up()),
            SharedShape::cylinder(height_m * 0.5 + 0.3, radius_m),
        )];
        (SharedShape::compound(parts), radius_m)
    }

    /// A fence along the object's x axis: posts every 2.5 m and two rails.
    pub fn fence(length_m: f32) -> (SharedShape, f32) {
        let mut parts = Vec::new();
        let posts = ((length_m / 2.5).ceil() as usize).max(1);
        for k in 0..=posts {
            let x = -length_m * 0.5 + length_m * k as f32 / posts as f32;
            parts.push((
                Pose::from_translation(Vector::new(x, 0.0, 0.5)),
                SharedShape::cuboid(0.06, 0.06, 0.85),
            ));
        }
        for z in [0.55, 1.05] {
            parts.push((
                Pose::from_translation(Vector::new(0.0, 0.0, z)),
                SharedShape::cuboid(length_m * 0.5, 0.03, 0.07),
            ));
        }
        (SharedShape::compound(parts), length_m * 0.5)
    }

    /// A building: walls as a box and an overhanging flat roof.
    pub fn building(length_m: f32, width_m: f32, height_m: f32) -> (SharedShape, f32) {
        let parts = vec![
            (
                Pose::from_translation(Vector::new(0.0, 0.0, height_m * 0.5 - 0.5)),
                SharedShape::cuboid(length_m * 0.5, width_m * 0.5, height_m * 0.5 + 0.5),
            ),
            (
                Pose::from_translation(Vector::new(0.0, 0.0, height_m + 0.1)),
                SharedShape::cuboid(length_m * 0.5 + 0.4, width_m * 0.5 + 0.4, 0.1),
            ),
        ];
        (
            SharedShape::compound(parts),
            (length_m * 0.5 + 0.4).hypot(width_m * 0.5 + 0.4),
        )
    }

    /// A walking person, 1.75 m tall.
    pub fn person() -> (SharedShape, f32) {
        let parts = vec![(
            Pose::from_parts(Vector::new(0.0, 0.0, 0.875), y_up_to_z_up()),
            SharedShape::capsule_y(0.6, 0.275),
        )];
        (SharedShape::compound(parts), 0.3)
    }

    /// A car or pickup: body and cabin, along x.
    pub fn vehicle() -> (SharedShape, f32) {
        let parts = vec![
            (
                Pose::from_translation(Vector::new(0.0, 0.0, 0.8)),
                SharedShape::cuboid(2.2, 0.9, 0.45),
            ),
            (
                Pose::from_translation(Vector::new(-0.3, 0.0, 1.55)),
                SharedShape::cuboid(1.1, 0.85, 0.35),
            ),
        ];
        (SharedShape::compound(parts), 2.4)
    }
}
