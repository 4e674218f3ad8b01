//! Placing trees, bushes and static objects: seeded, spaced apart, off the road and out of
//! the water.

use std::collections::HashMap;

use parry3d::math::{Pose, Vector};
use parry3d::shape::SharedShape;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::class::Class;
use crate::grid::GridSpec;
use crate::rng::{Stream, field_seed, stream};
use crate::scenario::spec::WorldSpec;
use crate::world::noise_field::Fbm;
use crate::world::object::{Object, ObjectKind, pose_xyz_yaw, shapes};
use crate::world::road::{Road, RoadField};
use crate::world::terrain::bilinear;

/// What placement reads.
pub struct Site<'a> {
    pub spec: &'a WorldSpec,
    pub grid: &'a GridSpec,
    pub heights: &'a [f32],
    pub ground: &'a [Class],
    pub road_field: &'a RoadField,
    pub roads: &'a [Road],
}

/// `lo < v < hi` (false for NaN).
fn strictly_between(v: f32, lo: f32, hi: f32) -> bool {
    v > lo && v < hi
}

/// A circle on the ground: centre x, y and radius, metres.
type Circle = (f32, f32, f32);

/// Circles already taken, bucketed for quick rejection.
#[derive(Default)]
pub struct Occupancy {
    buckets: HashMap<(i32, i32), Vec<Circle>>,
}

const BUCKET_M: f32 = 8.0;

impl Occupancy {
    /// True when a circle at (x, y) of radius r overlaps nothing placed so far.
    pub fn is_free(&self, x: f32, y: f32, r: f32) -> bool {
        let reach = ((r + 10.0) / BUCKET_M).ceil() as i32;
        let (bx, by) = ((x / BUCKET_M).floor() as i32, (y / BUCKET_M).floor() as i32);
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                if let Some(list) = self.buckets.get(&(bx + dx, by + dy))
                    && list.iter().any(|&(ox, oy, or)| (ox - x).hypot(oy - y) < or + r)
                {
                    return false;
                }
            }
        }
        true
    }

    /// Records a circle.
    pub fn insert(&mut self, x: f32, y: f32, r: f32) {
        let key = ((x / BUCKET_M).floor() as i32, (y / BUCKET_M).floor() as i32);
        self.buckets.entry(key).or_default().push((x, y, r));
    }
}

impl Site<'_> {
    fn area_ha(&self) -> f32 {
        let (lo, hi) = self.grid.bounds();
        (hi[0] - lo[0]) * (hi[1] - lo[1]) / 10_000.0
    }

    fn random_point(&self, rng: &mut ChaCha8Rng) -> (f32, f32) {
        let (lo, hi) = self.grid.bounds();
        (
            rng.random_range(lo[0] + 1.0..hi[0] - 1.0),
            rng.random_range(lo[1] + 1.0..hi[1] - 1.0),
        )
    }

    /// Distance to the nearest road edge (infinite when farther than the field reaches).
    fn road_edge_distance(&self, x: f32, y: f32) -> f32 {
        match self.grid.nearest(x, y) {
            Some((ix, iy)) => self.road_field.distance_m[self.grid.index(ix, iy)] - self.spec.roads.width_m * 0.5,
            None => f32::INFINITY,
        }
    }

    /// True when a footprint of radius r at (x, y) is on dry ground away from the road.
    fn ground_ok(&self, x: f32, y: f32, r: f32, clearance_m: f32) -> bool {
        let Some((ix, iy)) = self.grid.nearest(x, y) else {
            return false;
        };
        let (lo, hi) = self.grid.bounds();
        if x - r < lo[0] || y - r < lo[1] || x + r > hi[0] || y + r > hi[1] {
            return false;
        }
        if self.ground[self.grid.index(ix, iy)] == Class::Puddle {
            return false;
        }
        self.road_edge_distance(x, y) > r + clearance_m
    }

    /// Lowest ground height under a footprint (so objects never float).
    fn base_height(&self, x: f32, y: f32, r: f32) -> f32 {
        let r = r.min(1.5);
        [(0.0, 0.0), (r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)]
            .iter()
            .map(|(dx, dy)| bilinear(self.heights, self.grid, x + dx, y + dy))
            .fold(f32::INFINITY, f32::min)
    }
}

/// Places every static object and plant, numbering instances from `first_instance`.
pub fn place_all(site: &Site, first_instance: u32) -> Vec<Object> {
    let mut p = Placer {
        objects: Vec::new(),
        occ: Occupancy::default(),
        next_id: first_instance,
    };
    let seed = site.spec.seed;
    // Buildings first (they need the most room), then fences, poles, rocks and logs, all from
    // one stream; trees and bushes from their own, gathered by the same grove field.
    let mut rng = stream(seed, Stream::Statics);
    place_buildings(site, &mut p, &mut rng);
    place_fences(site, &mut p, &mut rng);
    place_poles(site, &mut p, &mut rng);
    place_rocks(site, &mut p, &mut rng);
    place_logs(site, &mut p, &mut rng);
    let grove = Fbm::new(field_seed(seed, Stream::Trees, 0), 45.0, 3, 0.5);
    place_trees(site, &mut p, &grove, &mut stream(seed, Stream::Trees));
    place_bushes(site, &mut p, &grove, &mut stream(seed, Stream::Bushes));
    p.objects
}

/// The objects placed so far, the ground they take and the next instance id.
struct Placer {
    objects: Vec<Object>,
    occ: Occupancy,
    next_id: u32,
}

impl Placer {
    /// Adds an object at `pose` taking a circle of `occupied_r` on the ground.
    fn push(&mut self, kind: ObjectKind, pose: Pose, (shape, r): (SharedShape, f32), occupied_r: f32) {
        self.occ.insert(pose.translation.x, pose.translation.y, occupied_r);
        self.objects.push(Object {
            instance_id: self.next_id,
            kind,
            world_from_object: pose,
            shape,
            footprint_radius_m: r,
        });
        self.next_id += 1;
    }
}

/// Buildings first (they need the most room), near the roads.
fn place_buildings(site: &Site, p: &mut Placer, rng: &mut ChaCha8Rng) {
    let spec = site.spec;
    for _ in 0..spec.objects.buildings {
        for _ in 0..400 {
            let (x, y) = site.random_point(rng);
            let (l, w, h) = (
                rng.random_range(4.0..9.0),
                rng.random_range(3.0..6.0),
                rng.random_range(2.6..4.5),
            );
            let r = (l * 0.5f32 + 0.4).hypot(w * 0.5 + 0.4);
            let d = site.road_edge_distance(x, y);
            if !strictly_between(d, r + 3.0, r + 25.0) || !site.ground_ok(x, y, r, 3.0) || !p.occ.is_free(x, y, r + 1.0)
            {
                continue;
            }
            let z = site.base_height(x, y, r);
            p.push(
                ObjectKind::Building,
                pose_xyz_yaw(x, y, z, rng.random_range(0.0..std::f32::consts::PI)),
                shapes::building(l, w, h),
                r,
            );
            break;
        }
    }
}

/// Fences: lines in the fields, some parallel to a road.
fn place_fences(site: &Site, p: &mut Placer, rng: &mut ChaCha8Rng) {
    let spec = site.spec;
    for _ in 0..spec.objects.fences {
        for _ in 0..400 {
            let len = rng.random_range(8.0..30.0);
            let (x, y, yaw) = if !site.roads.is_empty() && rng.random_bool(0.6) {
                let road = &site.roads[rng.random_range(0..site.roads.len())];
                let k = rng.random_range(0..road.centreline.len().saturating_sub(1).max(1));
                let (a, b) = (road.centreline[k], road.centreline[(k + 1) % road.centreline.len()]);
                let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
                let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let off = road.width_m * 0.5 + spec.roads.shoulder_m + rng.random_range(2.5..5.0);
                (a[0] - side * off * yaw.sin(), a[1] + side * off * yaw.cos(), yaw)
            } else {
                let (x, y) = site.random_point(rng);
                (x, y, rng.random_range(0.0..std::f32::consts::PI))
            };
            // Check along the line, not only its middle.
            let ok = (0..=4).all(|k| {
                let t = (k as f32 / 4.0 - 0.5) * len;
                let (px, py) = (x + t * yaw.cos(), y + t * yaw.sin());
                site.ground_ok(px, py, 0.5, 1.0) && p.occ.is_free(px, py, 0.5)
            });
            if !ok {
                continue;
            }
            let z = site.base_height(x, y, 0.0);
            p.push(ObjectKind::Fence, pose_xyz_yaw(x, y, z, yaw), shapes::fence(len), 0.0);
            for k in 0..=8 {
                let t = (k as f32 / 8.0 - 0.5) * len;
                p.occ.insert(x + t * yaw.cos(), y + t * yaw.sin(), 0.3);
            }
            break;
        }
    }
}

/// Poles along the roads.
fn place_poles(site: &Site, p: &mut Placer, rng: &mut ChaCha8Rng) {
    let spec = site.spec;
    for _ in 0..spec.objects.poles {
        if site.roads.is_empty() {
            break;
        }
        for _ in 0..100 {
            let road = &site.roads[rng.random_range(0..site.roads.len())];
            let k = rng.random_range(0..road.centreline.len().saturating_sub(1).max(1));
            let (a, b) = (road.centreline[k], road.centreline[(k + 1) % road.centreline.len()]);
            let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let off = road.width_m * 0.5 + spec.roads.shoulder_m + rng.random_range(0.8..2.5);
            let (x, y) = (a[0] - side * off * yaw.sin(), a[1] + side * off * yaw.cos());
            let r = rng.random_range(0.08..0.16);
            if !site.ground_ok(x, y, r, 0.3) || !p.occ.is_free(x, y, r + 0.5) {
                continue;
            }
            let z = site.base_height(x, y, r);
            p.push(
                ObjectKind::Pole,
                pose_xyz_yaw(x, y, z, 0.0),
                shapes::pole(rng.random_range(3.5..7.5), r),
                r,
            );
            break;
        }
    }
}

/// Rocks, more of them on rubble.
fn place_rocks(site: &Site, p: &mut Placer, rng: &mut ChaCha8Rng) {
    let spec = site.spec;
    let area = site.area_ha();
    let rocks = (spec.objects.rock_density_per_ha * area).round() as usize;
    let mut placed = 0;
    for _ in 0..rocks * 30 {
        if placed == rocks {
            break;
        }
        let (x, y) = site.random_point(rng);
        let on_rubble = site
            .grid
            .nearest(x, y)
            .is_some_and(|(ix, iy)| site.ground[site.grid.index(ix, iy)] == Class::Rubble);
        if !on_rubble && rng.random_bool(0.5) {
            continue;
        }
        let size = rng.random_range(0.3f32..1.4);
        let points: Vec<Vector> = (0..14)
            .map(|_| {
                let (a, e): (f32, f32) = (
                    rng.random_range(0.0..std::f32::consts::TAU),
                    rng.random_range(-0.3..1.2),
                );
                let rr = size * rng.random_range(0.6..1.0);
                Vector::new(rr * e.cos() * a.cos(), rr * 0.8 * e.cos() * a.sin(), rr * 0.7 * e.sin())
            })
            .collect();
        let Some(shape) = shapes::rock(&points) else { continue };
        let shape_r = shape.1;
        if !site.ground_ok(x, y, shape_r, 0.5) || !p.occ.is_free(x, y, shape_r) {
            continue;
        }
        let z = site.base_height(x, y, shape_r);
        p.push(
            ObjectKind::Rock,
            pose_xyz_yaw(x, y, z, rng.random_range(0.0..std::f32::consts::TAU)),
            shape,
            shape_r,
        );
        placed += 1;
    }
}

/// Logs.
fn place_logs(site: &Site, p: &mut Placer, rng: &mut ChaCha8Rng) {
    let spec = site.spec;
    let area = site.area_ha();
    let logs = (spec.objects.log_density_per_ha * area).round() as usize;
    let mut placed = 0;
    for _ in 0..logs * 30 {
        if placed == logs {
            break;
        }
        let (x, y) = site.random_point(rng);
        let (len, rad) = (rng.random_range(2.5f32..8.0), rng.random_range(0.12f32..0.35));
        if !site.ground_ok(x, y, len * 0.5, 0.5) || !p.occ.is_free(x, y, len * 0.5) {
            continue;
        }
        let z = site.base_height(x, y, len * 0.5);
        p.push(
            ObjectKind::Log,
            pose_xyz_yaw(x, y, z, rng.random_range(0.0..std::f32::consts::PI)),
            shapes::log(len, rad),
            len * 0.5,
        );
        placed += 1;
    }
}

/// Trees, gathered into groves by a noise field.
fn place_trees(site: &Site, p: &mut Placer, grove: &Fbm, rng: &mut ChaCha8Rng) {
    let veg = &site.spec.vegetation;
    let area = site.area_ha();
    let trees = (veg.tree_density_per_ha * area).round() as usize;
    let mut placed = 0;
    for _ in 0..trees * 40 {
        if placed == trees {
            break;
        }
        let (x, y) = site.random_point(rng);
        let g = (0.5 + grove.get(x, y) / 0.6).clamp(0.0, 1.0);
        let accept = (1.0 - veg.clustering) + veg.clustering * g * g;
        if rng.random::<f32>() > accept {
            continue;
        }
        let h = rng.random_range(veg.tree_height_m[0]..=veg.tree_height_m[1]);
        let conifer = rng.random_bool(0.4);
        let trunk_r = (0.012 * h + 0.08).min(0.6);
        // Crowns may touch; trunks keep 1 m apart.
        if !site.ground_ok(x, y, trunk_r, veg.road_clearance_m) || !p.occ.is_free(x, y, trunk_r + 0.5) {
            continue;
        }
        let z = site.base_height(x, y, trunk_r);
        p.push(
            ObjectKind::Tree,
            pose_xyz_yaw(x, y, z, 0.0),
            shapes::tree(h, conifer),
            trunk_r + 0.5,
        );
        placed += 1;
    }
}

/// Bushes: at grove edges and along the road's margins.
fn place_bushes(site: &Site, p: &mut Placer, grove: &Fbm, rng: &mut ChaCha8Rng) {
    let veg = &site.spec.vegetation;
    let area = site.area_ha();
    let bushes = (veg.bush_density_per_ha * area).round() as usize;
    let mut placed = 0;
    for _ in 0..bushes * 40 {
        if placed == bushes {
            break;
        }
        let (x, y) = site.random_point(rng);
        let g = (0.5 + grove.get(x, y) / 0.6).clamp(0.0, 1.0);
        let edge = 1.0 - (2.0 * g - 1.0).abs();
        if rng.random::<f32>() > 0.35 + 0.65 * edge {
            continue;
        }
        let h = rng.random_range(veg.bush_height_m[0]..=veg.bush_height_m[1]);
        let lobes: Vec<(f32, f32, f32)> = (0..rng.random_range(1..3))
            .map(|_| {
                (
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.8..0.8),
                    rng.random_range(0.6..0.9),
                )
            })
            .collect();
        let (shape, r) = shapes::bush(h, &lobes);
        if !site.ground_ok(x, y, r, veg.road_clearance_m * 0.5) || !p.occ.is_free(x, y, r * 0.8) {
            continue;
        }
        let z = site.base_height(x, y, r);
        p.push(ObjectKind::Bush, pose_xyz_yaw(x, y, z, 0.0), (shape, r), r * 0.8);
        placed += 1;
    }
}
