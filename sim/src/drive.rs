//! The drive: a rapier3d ray-cast vehicle (4 wheels, suspension, engine force, steering) on
//! the terrain collider, following a road with pure pursuit at a fixed physics step. Poses are
//! the chassis's, so the vehicle pitches and rolls with the terrain.

use parry3d::math::{Pose, Rot3, Vector};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rapier3d::control::{DynamicRayCastVehicleController, WheelTuning};
use rapier3d::prelude::*;

use crate::rng::{Stream, stream};
use crate::scenario::spec::DriveSpec;
use crate::world::generate::World;
use crate::world::road::{Road, dist};

/// Half extents of the chassis box, metres (a 4.2 m x 1.9 m x 1.0 m utility vehicle).
const CHASSIS_HALF: [f32; 3] = [2.1, 0.95, 0.5];
/// Chassis mass, kilograms.
const CHASSIS_MASS_KG: f32 = 1200.0;
/// Wheel radius and suspension rest length, metres.
const WHEEL_RADIUS_M: f32 = 0.42;
const SUSPENSION_REST_M: f32 = 0.45;
/// Wheel base (front to rear axle) and track, metres.
const WHEEL_BASE_M: f32 = 2.8;
const TRACK_M: f32 = 1.7;
/// Steering limit, radians, and the largest engine force, newtons.
const MAX_STEER_RAD: f32 = 0.55;
const MAX_ENGINE_N: f32 = 4000.0;

/// Which way and from where a sequence drives the loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Route {
    /// Start as a fraction of the loop's length, in [0, 1).
    pub start_fraction: f32,
    /// True to drive the loop against its sample order.
    pub reversed: bool,
}

/// One sensor frame's poses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FramePose {
    /// Simulated time of the frame (start of the LiDAR sweep), seconds.
    pub stamp_s: f64,
    /// Exact pose of the vehicle body.
    pub exact_world_from_base: Pose,
    /// Exact pose of the LiDAR.
    pub exact_world_from_lidar: Pose,
    /// The LiDAR pose as a SLAM system reports it (exact when the scenario sets no drift).
    pub slam_world_from_lidar: Pose,
}

/// The whole drive of one sequence.
#[derive(Clone, Debug)]
pub struct Drive {
    /// Body pose at every physics step: (time, world_from_base).
    pub steps: Vec<(f64, Pose)>,
    /// One entry per sensor frame.
    pub frames: Vec<FramePose>,
    /// Fewest wheels in contact with the ground over the drive (after settling).
    pub min_wheels_in_contact: usize,
    /// Largest distance of the body from the path it follows, metres (after settling).
    pub max_path_error_m: f32,
    /// Lowest height of the body above the terrain under it, metres.
    pub min_clearance_m: f32,
    /// The path that was followed, world metres.
    pub path: Vec<[f32; 2]>,
}

impl Drive {
    /// Exact body pose at any time within the drive (interpolated between physics steps).
    pub fn world_from_base_at(&self, t_s: f64) -> Pose {
        let k = self.steps.partition_point(|s| s.0 <= t_s);
        if k == 0 {
            return self.steps[0].1;
        }
        if k >= self.steps.len() {
            return self.steps[self.steps.len() - 1].1;
        }
        let ((t0, a), (t1, b)) = (self.steps[k - 1], self.steps[k]);
        let u = ((t_s - t0) / (t1 - t0).max(1e-9)) as f32;
        Pose::from_parts(a.translation.lerp(b.translation, u), a.rotation.slerp(b.rotation, u))
    }
}

/// Drives the first road loop along `route` and records poses at the scenario's frame rate.
/// `base_from_lidar` is the LiDAR mount; `sequence` seeds the SLAM drift.
pub fn drive(world: &World, spec: &DriveSpec, route: Route, base_from_lidar: Pose, sequence: u64) -> Drive {
    let road = world
        .roads
        .iter()
        .find(|r| r.closed)
        .expect("the scenario check guarantees a road loop");
    let path = route_path(road, route);
    let dt = 1.0 / spec.physics_rate_hz;
    let mut vehicle = Vehicle::spawn(world, &path, dt);
    let frame_dt = 1.0 / spec.frame_rate_hz as f64;
    let settle_s = 1.0;
    let total_s = settle_s + spec.frames as f64 * frame_dt;
    let steps = (total_s / dt as f64).ceil() as usize + 1;
    let mut out = Drive {
        steps: Vec::with_capacity(steps),
        frames: Vec::new(),
        min_wheels_in_contact: 4,
        max_path_error_m: 0.0,
        min_clearance_m: f32::INFINITY,
        path: path.clone(),
    };
    let mut nearest = 0usize;
    for step in 0..steps {
        let t = step as f64 * dt as f64;
        let pose = *vehicle.pw.bodies[vehicle.body].position();
        out.steps.push((t - settle_s, pose));
        let p = [pose.translation.x, pose.translation.y];
        nearest = advance_nearest(&path, nearest, p);
        let driving = t >= settle_s * 0.5;
        vehicle.control(&pose, &path, nearest, spec.speed_mps, driving, dt);
        vehicle.step(dt);
        if t >= settle_s {
            let contact = vehicle
                .controller
                .wheels()
                .iter()
                .filter(|w| w.raycast_info().is_in_contact)
                .count();
            out.min_wheels_in_contact = out.min_wheels_in_contact.min(contact);
            out.max_path_error_m = out.max_path_error_m.max(dist(p, path[nearest]));
            let ground = world.height_at_clamped(p[0], p[1]);
            out.min_clearance_m = out.min_clearance_m.min(pose.translation.z - CHASSIS_HALF[2] - ground);
        }
    }
    let mut rng = stream(crate::rng::mix(world.spec.seed, sequence), Stream::Drive);
    out.frames = frame_poses(&out, spec, base_from_lidar, &mut rng);
    out
}

/// The vehicle in its physics world: the terrain collider, the chassis and the ray-cast wheels.
struct Vehicle {
    pw: PhysicsWorld,
    body: RigidBodyHandle,
    controller: DynamicRayCastVehicleController,
    /// The speed controller's integral of the error, m.
    speed_integral: f32,
}

impl Vehicle {
    /// The chassis at the path's start, heading along it, a little above the road.
    fn spawn(world: &World, path: &[[f32; 2]], dt: f32) -> Vehicle {
        let mut pw = PhysicsWorld::new();
        pw.gravity = Vector::new(0.0, 0.0, -9.81);
        pw.integration_parameters.dt = dt;
        pw.colliders.insert(
            ColliderBuilder::new(SharedShape::new(world.terrain.clone()))
                .position(world.world_from_terrain)
                .friction(0.9),
        );
        let (p0, p1) = (path[0], path[4.min(path.len() - 1)]);
        let yaw = (p1[1] - p0[1]).atan2(p1[0] - p0[0]);
        let z0 = world.height_at_clamped(p0[0], p0[1]) + WHEEL_RADIUS_M + SUSPENSION_REST_M + 0.2;
        let start = Pose::from_parts(Vector::new(p0[0], p0[1], z0), Rot3::from_rotation_z(yaw));
        let body = pw.bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(start)
                .can_sleep(false)
                .angular_damping(0.5)
                .build(),
        );
        let volume = 8.0 * CHASSIS_HALF[0] * CHASSIS_HALF[1] * CHASSIS_HALF[2];
        pw.colliders.insert_with_parent(
            ColliderBuilder::cuboid(CHASSIS_HALF[0], CHASSIS_HALF[1], CHASSIS_HALF[2])
                .density(CHASSIS_MASS_KG / volume),
            body,
            &mut pw.bodies,
        );
        let mut controller = DynamicRayCastVehicleController::new(body);
        controller.index_up_axis = 2;
        controller.index_forward_axis = 0;
        let tuning = WheelTuning {
            suspension_stiffness: 22.0,
            suspension_compression: 2.5,
            suspension_damping: 3.5,
            max_suspension_travel: 0.5,
            friction_slip: 2.5,
            max_suspension_force: 40_000.0,
            side_friction_stiffness: 1.0,
        };
        for (x, y) in [(0.5, 0.5), (0.5, -0.5), (-0.5, 0.5), (-0.5, -0.5)] {
            controller.add_wheel(
                Vector::new(x * WHEEL_BASE_M, y * TRACK_M, -CHASSIS_HALF[2] + 0.1),
                Vector::NEG_Z,
                Vector::NEG_Y,
                SUSPENSION_REST_M,
                WHEEL_RADIUS_M,
                &tuning,
            );
        }
        Vehicle {
            pw,
            body,
            controller,
            speed_integral: 0.0,
        }
    }

    /// Pure pursuit towards a point a speed-dependent distance ahead on the path, and a PI
    /// speed controller (the integral carries the vehicle up slopes); brakes until `driving`.
    fn control(&mut self, pose: &Pose, path: &[[f32; 2]], nearest: usize, speed_mps: f32, driving: bool, dt: f32) {
        let lookahead = (0.9 * speed_mps).max(4.0);
        let target = point_ahead(path, nearest, lookahead);
        let local = pose.inverse() * Vector::new(target[0], target[1], pose.translation.z);
        let alpha = local.y.atan2(local.x);
        let steer = (2.0 * WHEEL_BASE_M * alpha.sin() / lookahead)
            .atan()
            .clamp(-MAX_STEER_RAD, MAX_STEER_RAD);
        let speed = self.pw.bodies[self.body].linvel().dot(pose.rotation * Vector::X);
        let error = speed_mps - speed;
        if driving {
            self.speed_integral = (self.speed_integral + error * dt).clamp(-5.0, 5.0);
        }
        let engine = if driving {
            (1500.0 * error + 800.0 * self.speed_integral).clamp(-MAX_ENGINE_N, MAX_ENGINE_N)
        } else {
            0.0
        };
        for (k, wheel) in self.controller.wheels_mut().iter_mut().enumerate() {
            wheel.steering = if k < 2 { steer } else { 0.0 };
            wheel.engine_force = engine;
            wheel.brake = if driving { 0.0 } else { 50.0 };
        }
    }

    /// One physics step: the wheels' ray casts, then the world.
    fn step(&mut self, dt: f32) {
        let pw = &mut self.pw;
        let filter = QueryFilter::exclude_dynamic().exclude_rigid_body(self.body);
        let queries = pw.broad_phase.as_query_pipeline_mut(
            pw.narrow_phase.query_dispatcher(),
            &mut pw.bodies,
            &mut pw.colliders,
            filter,
        );
        self.controller.update_vehicle(dt, queries);
        pw.step();
    }
}

/// Frames at the sensor rate, after settling, with SLAM drift as a random walk per metre driven.
fn frame_poses(drive: &Drive, spec: &DriveSpec, base_from_lidar: Pose, rng: &mut ChaCha8Rng) -> Vec<FramePose> {
    let frame_dt = 1.0 / spec.frame_rate_hz as f64;
    let (pos_sd, yaw_sd) = (spec.pose_drift_m_per_m, spec.yaw_drift_deg_per_m.to_radians());
    let (mut drift_xy, mut drift_yaw) = ([0.0f32; 2], 0.0f32);
    let mut last: Option<Vector> = None;
    let mut frames = Vec::with_capacity(spec.frames as usize);
    for f in 0..spec.frames as usize {
        let stamp_s = f as f64 * frame_dt;
        let world_from_base = drive.world_from_base_at(stamp_s);
        let world_from_lidar = world_from_base * base_from_lidar;
        if let Some(prev) = last {
            // A random walk: the spread grows with the square root of the distance driven.
            let sqrt_metres = (world_from_lidar.translation - prev).length().sqrt();
            if pos_sd > 0.0 {
                let n = Normal::new(0.0, pos_sd * sqrt_metres).expect("finite");
                drift_xy[0] += n.sample(rng);
                drift_xy[1] += n.sample(rng);
            }
            if yaw_sd > 0.0 {
                drift_yaw += Normal::new(0.0, yaw_sd * sqrt_metres).expect("finite").sample(rng);
            }
        }
        last = Some(world_from_lidar.translation);
        let drift = Pose::from_parts(
            Vector::new(drift_xy[0], drift_xy[1], 0.0),
            Rot3::from_rotation_z(drift_yaw),
        );
        frames.push(FramePose {
            stamp_s,
            exact_world_from_base: world_from_base,
            exact_world_from_lidar: world_from_lidar,
            slam_world_from_lidar: drift * world_from_lidar,
        });
    }
    frames
}

/// The loop's centreline from the route's start, once round plus a margin, in its direction.
fn route_path(road: &Road, route: Route) -> Vec<[f32; 2]> {
    let n = road.centreline.len();
    let start = ((route.start_fraction.rem_euclid(1.0) * n as f32) as usize).min(n - 1);
    (0..2 * n)
        .map(|k| {
            let i = if route.reversed {
                (start + 2 * n - k) % n
            } else {
                (start + k) % n
            };
            road.centreline[i]
        })
        .collect()
}

fn advance_nearest(path: &[[f32; 2]], from: usize, p: [f32; 2]) -> usize {
    // Search a window ahead (the vehicle only moves forward along the path).
    let end = (from + 60).min(path.len() - 1);
    (from..=end)
        .min_by(|&a, &b| dist(path[a], p).total_cmp(&dist(path[b], p)))
        .unwrap_or(from)
}

fn point_ahead(path: &[[f32; 2]], from: usize, distance_m: f32) -> [f32; 2] {
    let mut left = distance_m;
    for k in from..path.len() - 1 {
        let d = dist(path[k], path[k + 1]);
        if d >= left {
            let u = left / d.max(1e-6);
            return [
                path[k][0] + u * (path[k + 1][0] - path[k][0]),
                path[k][1] + u * (path[k + 1][1] - path[k][1]),
            ];
        }
        left -= d;
    }
    path[path.len() - 1]
}

/// The routes of a scenario's sequences: training ones forward from evenly spaced starts,
/// evaluation ones reversed, from starts between them, so no two trajectories coincide.
pub fn routes(train: u32, eval: u32) -> (Vec<Route>, Vec<Route>) {
    let t = (0..train)
        .map(|k| Route {
            start_fraction: k as f32 / train as f32,
            reversed: false,
        })
        .collect();
    let e = (0..eval)
        .map(|k| Route {
            start_fraction: (k as f32 + 0.5) / eval as f32,
            reversed: true,
        })
        .collect();
    (t, e)
}
