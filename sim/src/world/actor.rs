//! Moving actors: people walking loops beside the road and vehicles driving the road loop.
//! Their class is `dynamic`; their pose is a function of simulated time.

use parry3d::math::Pose;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::scenario::spec::ActorSpec;
use crate::world::object::{Object, ObjectKind, pose_xyz_yaw, shapes};
use crate::world::road::{Road, dist};

/// An actor: an object and the closed path it moves along at constant speed.
#[derive(Clone, Debug)]
pub struct Actor {
    /// The collider and label (its pose is the pose at time 0).
    pub object: Object,
    /// Closed path, world metres.
    pub path: Vec<[f32; 2]>,
    /// Cumulative arc length at each path point, metres (`path.len() + 1` entries).
    pub arc_m: Vec<f32>,
    /// Speed along the path, metres per second.
    pub speed_mps: f32,
    /// Arc position at time 0, metres.
    pub phase_m: f32,
}

impl Actor {
    fn new(object: Object, path: Vec<[f32; 2]>, speed_mps: f32, phase_m: f32) -> Actor {
        let mut arc_m = vec![0.0];
        for i in 0..path.len() {
            let next = arc_m[i] + dist(path[i], path[(i + 1) % path.len()]);
            arc_m.push(next);
        }
        Actor {
            object,
            path,
            arc_m,
            speed_mps,
            phase_m,
        }
    }

    /// Position and heading on the path at time `t_s`.
    pub fn planar_pose_at(&self, t_s: f64) -> ([f32; 2], f32) {
        let total = *self.arc_m.last().expect("non-empty path") as f64;
        let s = (self.phase_m as f64 + self.speed_mps as f64 * t_s).rem_euclid(total) as f32;
        let k = self
            .arc_m
            .partition_point(|&a| a <= s)
            .saturating_sub(1)
            .min(self.path.len() - 1);
        let (a, b) = (self.path[k], self.path[(k + 1) % self.path.len()]);
        let seg = (self.arc_m[k + 1] - self.arc_m[k]).max(1e-6);
        let u = ((s - self.arc_m[k]) / seg).clamp(0.0, 1.0);
        (
            [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])],
            (b[1] - a[1]).atan2(b[0] - a[0]),
        )
    }

    /// World pose at time `t_s`, standing on the ground given by `height_at`.
    pub fn pose_at(&self, t_s: f64, height_at: impl Fn(f32, f32) -> f32) -> Pose {
        let ([x, y], yaw) = self.planar_pose_at(t_s);
        pose_xyz_yaw(x, y, height_at(x, y), yaw)
    }
}

/// Creates the actors, numbering instances from `first_instance`.
pub fn spawn(
    spec: &ActorSpec,
    roads: &[Road],
    world_half_extent: [f32; 2],
    first_instance: u32,
    rng: &mut ChaCha8Rng,
) -> Vec<Actor> {
    let mut actors = Vec::new();
    let mut id = first_instance;
    let main_loop = roads.iter().find(|r| r.closed);
    let inside = |p: [f32; 2]| p[0].abs() < world_half_extent[0] - 2.0 && p[1].abs() < world_half_extent[1] - 2.0;
    for _ in 0..spec.people {
        // A walking loop (an ellipse) whose centre is 6-20 m from a point of the road loop,
        // or anywhere when there is no road.
        let centre = match main_loop {
            Some(road) => {
                let p = road.centreline[rng.random_range(0..road.centreline.len())];
                let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
                let d = road.width_m * 0.5 + rng.random_range(6.0..20.0);
                [p[0] + d * a.cos(), p[1] + d * a.sin()]
            }
            None => [
                rng.random_range(-0.8..0.8) * world_half_extent[0],
                rng.random_range(-0.8..0.8) * world_half_extent[1],
            ],
        };
        let (rx, ry, rot): (f32, f32, f32) = (
            rng.random_range(3.0..10.0),
            rng.random_range(2.0..6.0),
            rng.random_range(0.0..std::f32::consts::PI),
        );
        let path: Vec<[f32; 2]> = (0..48)
            .map(|k| {
                let a = k as f32 / 48.0 * std::f32::consts::TAU;
                let (ex, ey) = (rx * a.cos(), ry * a.sin());
                let p = [
                    centre[0] + ex * rot.cos() - ey * rot.sin(),
                    centre[1] + ex * rot.sin() + ey * rot.cos(),
                ];
                [
                    p[0].clamp(-world_half_extent[0] + 2.0, world_half_extent[0] - 2.0),
                    p[1].clamp(-world_half_extent[1] + 2.0, world_half_extent[1] - 2.0),
                ]
            })
            .collect();
        let (shape, r) = shapes::person();
        let object = Object {
            instance_id: id,
            kind: ObjectKind::Person,
            world_from_object: Pose::IDENTITY,
            shape,
            footprint_radius_m: r,
        };
        let speed = spec.person_speed_mps * rng.random_range(0.8..1.2);
        actors.push(Actor::new(object, path, speed, rng.random_range(0.0..50.0)));
        id += 1;
    }
    if let Some(road) = main_loop {
        for _ in 0..spec.vehicles {
            // The right-hand lane of the loop, driven against the ego vehicle's direction.
            let n = road.centreline.len();
            let lane = road.width_m * 0.25;
            let path: Vec<[f32; 2]> = (0..n)
                .rev()
                .map(|i| {
                    let (a, b) = (road.centreline[i], road.centreline[(i + n - 1) % n]);
                    let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
                    [a[0] + lane * yaw.sin(), a[1] - lane * yaw.cos()]
                })
                .filter(|&p| inside(p))
                .collect();
            let (shape, r) = shapes::vehicle();
            let object = Object {
                instance_id: id,
                kind: ObjectKind::Vehicle,
                world_from_object: Pose::IDENTITY,
                shape,
                footprint_radius_m: r,
            };
            let speed = spec.vehicle_speed_mps * rng.random_range(0.85..1.15);
            let phase = rng.random_range(0.0..road.length_m());
            actors.push(Actor::new(object, path, speed, phase));
            id += 1;
        }
    }
    actors
}
