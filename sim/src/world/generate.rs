//! The world: terrain heightfield, ground materials, objects and actors, all parry colliders
//! that carry their class and instance id, plus the exact top-surface class map.

use parry3d::bounding_volume::Aabb;
use parry3d::math::{Mat3, Pose, Rot3, Vector};
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::HeightField;
use parry3d::utils::Array2;
use rayon::prelude::*;

use crate::class::Class;
use crate::grid::GridSpec;
#[cfg(doc)]
use crate::raycast::object_grid::box_may_meet_wedge;
use crate::raycast::object_grid::{Candidate, CandidateRay, ColumnScratch, PrimitiveGrid};
use crate::raycast::primitive::Primitive;
use crate::raycast::terrain::TerrainRaycaster;
use crate::rng::{Stream, stream};
use crate::scenario::spec::WorldSpec;
use crate::world::actor::{self, Actor};
use crate::world::object::{Object, TERRAIN_INSTANCE};
use crate::world::place::{Site, place_all};
use crate::world::pothole::{self, Pothole};
use crate::world::puddle;
use crate::world::road::{self, Road, RoadField};
use crate::world::terrain::{self, ROAD_BLEND_M};

/// How high above the ground the exact world truth looks for the top surface of a cell:
/// 6.9 m, the top of the paper's height crop (5 m above the LiDAR) for the default 1.9 m mount,
/// where the terrain crop ends too. What hangs higher (the crowns of tall trees) is out of the
/// vehicle's reach and out of every method's input, so the truth gives what lies below it:
/// the ground under a high crown, a crown that reaches down through that height.
pub const TRUTH_REACH_M: f32 = 6.9;

/// Where a ray's walk through a column's candidates stands: the nearest object hit so far
/// (primitive and normal) and its distance (or the limit), and the next candidate to test.
struct CandidateWalk {
    best_t: f32,
    best: Option<(u32, Vector)>,
    next: usize,
}

/// Whether a ray (origin, 1 / direction per axis, finite) meets a box within `[0, max_t]` (an
/// origin inside counts): the slab test, branch-free. parry's `Aabb` cast answers the same
/// but computes the entry normal and handles the general case on the way.
#[inline]
fn slab_hit(aabb: &Aabb, origin: Vector, inv: Vector, max_t: f32) -> bool {
    let a = (aabb.mins - origin) * inv;
    let b = (aabb.maxs - origin) * inv;
    let (near, far) = (a.min(b), a.max(b));
    let t0 = near.max_element().max(0.0);
    let t1 = far.min_element().min(max_t);
    t0 <= t1
}

/// A generated world. Fields are public; build one with [`World::generate`].
pub struct World {
    /// The specification it was generated from.
    pub spec: WorldSpec,
    /// The sample grid of heights and materials.
    pub grid: GridSpec,
    /// Ground surface height per sample, metres (the water surface on puddles).
    pub heights: Vec<f32>,
    /// Ground material per sample.
    pub ground: Vec<Class>,
    /// Class of the top surface within reach per sample: the ground, or the static object
    /// above it whose surface is at most [`TRUTH_REACH_M`] above the ground.
    pub class_map: Vec<Class>,
    /// Height of that surface per sample, metres.
    pub top_m: Vec<f32>,
    /// Water level of puddle samples, metres (0 elsewhere).
    pub water_level_m: Vec<f32>,
    /// The road network.
    pub roads: Vec<Road>,
    /// The holes carved into the roads (`potholes_per_km`), dry or holding water.
    pub potholes: Vec<Pothole>,
    /// Static objects and plants.
    pub objects: Vec<Object>,
    /// Moving actors.
    pub actors: Vec<Actor>,
    /// The terrain collider (parry's heightfield is Y-up; see `world_from_terrain`).
    pub terrain: HeightField,
    /// Pose of the heightfield: its local x is world y, local y (up) world z, local z world x.
    pub world_from_terrain: Pose,
    /// The fast terrain ray caster (min-max pyramid), in the world frame.
    pub terrain_caster: TerrainRaycaster,
    /// Every primitive of every object, in the world frame: (pose, shape, object index).
    primitives: Vec<(Pose, Primitive, u32)>,
    primitive_aabbs: Vec<Aabb>,
    primitive_grid: PrimitiveGrid,
    primitives_bvh: Bvh,
}

/// An actor at one instant: its pose and world box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActorAt {
    pub pose: Pose,
    pub aabb: Aabb,
}

/// A ray hit with its exact label.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldHit {
    /// Distance along the (unit) ray, metres.
    pub distance_m: f32,
    /// Hit point, world frame.
    pub point: Vector,
    /// Surface normal at the hit, world frame, facing the ray.
    pub normal: Vector,
    pub class: Class,
    /// 0 for the terrain, otherwise the object's or actor's instance id.
    pub instance_id: u32,
}

/// The rotation of the heightfield's Y-up local frame into the Z-up world: the one place where
/// parry's convention is converted (tested in `tests/world.rs`).
pub fn world_from_heightfield_rotation() -> Rot3 {
    Rot3::from_mat3(&Mat3::from_cols(Vector::Y, Vector::Z, Vector::X))
}

impl World {
    /// Generates the world of a checked specification. Deterministic: the same spec gives the
    /// same world, bit for bit, whatever the thread count.
    pub fn generate(spec: &WorldSpec) -> World {
        let grid = GridSpec::centred(spec.size_x_m, spec.size_y_m, spec.cell_size_m);
        let seed = spec.seed;
        // 1. Relief.
        let mut heights = terrain::base_relief(&spec.relief, &grid, seed);
        // 2. Roads: layout, profiles following the relief, the corridor cut into it.
        let mut rng = stream(seed, Stream::Roads);
        let mut roads = road::layout(&spec.roads, &grid, &mut rng);
        road::set_profiles(&mut roads, spec.roads.max_grade, |x, y| {
            terrain::bilinear(&heights, &grid, x, y)
        });
        let hw = spec.roads.width_m * 0.5;
        let reach = hw + spec.roads.shoulder_m + ROAD_BLEND_M.max(spec.vegetation.road_clearance_m + 3.0) + 1.0;
        let road_field = RoadField::compute(&roads, &grid, reach);
        terrain::stamp_roads(&mut heights, &road_field, hw, spec.roads.shoulder_m);
        // 3. Potholes in the road, then puddles in the relief's depressions (the rest of the
        // puddle coverage), all flat.
        let holes = pothole::place(&roads, &spec.roads, &mut stream(seed, Stream::Potholes));
        let hole_of = pothole::carve(&mut heights, &grid, &holes);
        let fill = puddle::priority_flood(&heights, &grid);
        let mut puddles = pothole::water(&heights, &grid, &holes, &hole_of);
        let in_holes = puddles.mask.iter().filter(|&&m| m).count() as f32 / grid.len() as f32;
        let relief = puddle::find_puddles(
            &heights,
            &fill,
            &grid,
            (spec.coverage.puddle - in_holes).max(0.0),
            |i| road_field.distance_m[i] <= hw + spec.roads.shoulder_m || hole_of[i] != u32::MAX,
        );
        for (i, wet) in relief.mask.iter().enumerate() {
            if *wet && !puddles.mask[i] {
                puddles.mask[i] = true;
                puddles.level_m[i] = relief.level_m[i];
            }
        }
        for (i, wet) in puddles.mask.iter().enumerate() {
            if *wet {
                heights[i] = puddles.level_m[i];
            }
        }
        // 4. Materials, then micro-relief by material.
        let ground = crate::world::material::layout(spec, &grid, &puddles.mask, &road_field);
        terrain::add_micro_relief(&mut heights, &ground, &grid, &spec.relief.micro, seed);
        // 5. Objects and actors.
        let site = Site {
            spec,
            grid: &grid,
            heights: &heights,
            ground: &ground,
            road_field: &road_field,
            roads: &roads,
        };
        let objects = place_all(&site, TERRAIN_INSTANCE + 1);
        let first_actor = objects.last().map_or(1, |o| o.instance_id + 1);
        let mut rng = stream(seed, Stream::Actors);
        let half = [grid.bounds().1[0], grid.bounds().1[1]];
        let actors = actor::spawn(&spec.actors, &roads, half, first_actor, &mut rng);

        let terrain = HeightField::new(
            Array2::new(grid.nx, grid.ny, heights.clone()),
            Vector::new(
                (grid.ny - 1) as f32 * grid.cell_size_m,
                1.0,
                (grid.nx - 1) as f32 * grid.cell_size_m,
            ),
        );
        let world_from_terrain = Pose::from_parts(Vector::ZERO, world_from_heightfield_rotation());
        let terrain_caster = TerrainRaycaster::new(grid, &heights);
        let mut world = World {
            spec: spec.clone(),
            grid,
            class_map: ground.clone(),
            top_m: heights.clone(),
            water_level_m: puddles.level_m,
            heights,
            ground,
            roads,
            potholes: holes,
            objects: Vec::new(),
            actors,
            terrain,
            world_from_terrain,
            terrain_caster,
            primitives: Vec::new(),
            primitive_aabbs: Vec::new(),
            primitive_grid: PrimitiveGrid::default(),
            primitives_bvh: Bvh::new(),
        };
        world.insert_objects(objects);
        world
    }

    /// Adds objects: stamps their top surfaces within reach ([`TRUTH_REACH_M`]) into the
    /// class map and rebuilds the ray-cast hierarchy. Instance ids must be unique.
    pub fn insert_objects(&mut self, objects: Vec<Object>) {
        let grid = self.grid;
        // Rows touched by each object, so rows can be stamped in parallel, objects in order.
        let mut rows: Vec<Vec<u32>> = vec![Vec::new(); grid.ny];
        let first = self.objects.len();
        self.objects.extend(objects);
        let aabbs: Vec<Aabb> = self
            .objects
            .iter()
            .map(|o| o.shape.compute_aabb(&o.world_from_object))
            .collect();
        for (k, aabb) in aabbs.iter().enumerate().skip(first) {
            if let Some((_, ys)) = grid.sample_range([aabb.mins.x, aabb.mins.y], [aabb.maxs.x, aabb.maxs.y]) {
                for iy in ys {
                    rows[iy].push(k as u32);
                }
            }
        }
        let objects = &self.objects;
        let heights = &self.heights;
        self.class_map
            .par_chunks_mut(grid.nx)
            .zip(self.top_m.par_chunks_mut(grid.nx))
            .zip(rows.par_iter())
            .enumerate()
            .for_each(|(iy, ((classes, tops), list))| {
                for &k in list {
                    let o = &objects[k as usize];
                    let aabb = &aabbs[k as usize];
                    let Some((xs, _)) = grid.sample_range([aabb.mins.x, aabb.mins.y], [aabb.maxs.x, aabb.maxs.y])
                    else {
                        continue;
                    };
                    for ix in xs {
                        let [x, y] = grid.position(ix, iy);
                        // Down from the ceiling of reach (or from above the object, if lower):
                        // a solid cast that starts inside the object hits at once, so an
                        // object through the ceiling counts at the ceiling.
                        let start = (aabb.maxs.z + 1.0).min(heights[grid.index(ix, iy)] + TRUTH_REACH_M);
                        let ray = Ray::new(Vector::new(x, y, start), Vector::NEG_Z);
                        if let Some(t) = o.shape.cast_ray(&o.world_from_object, &ray, f32::MAX, true) {
                            let z = start - t;
                            if z > tops[ix] {
                                tops[ix] = z;
                                classes[ix] = o.class();
                            }
                        }
                    }
                }
            });
        // Flatten compounds: one leaf per primitive, so a ray tests shapes directly.
        let leaves = &mut self.primitive_aabbs;
        for (k, o) in self.objects.iter().enumerate().skip(first) {
            match o.shape.as_compound() {
                Some(compound) => {
                    for (part_pose, part) in compound.shapes() {
                        let pose = o.world_from_object * *part_pose;
                        leaves.push(part.compute_aabb(&pose));
                        self.primitives.push((pose, Primitive::from_shape(part), k as u32));
                    }
                }
                None => {
                    leaves.push(o.shape.compute_aabb(&o.world_from_object));
                    self.primitives
                        .push((o.world_from_object, Primitive::from_shape(&o.shape), k as u32));
                }
            }
        }
        self.primitives_bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, leaves);
        let (lo, hi) = self.grid.bounds();
        self.primitive_grid = PrimitiveGrid::build(leaves, lo, hi);
    }

    /// Ground height at a world point, metres, on the heightfield's own triangles (the same
    /// surface parry's ray cast hits). `None` outside the world.
    pub fn height_at(&self, x: f32, y: f32) -> Option<f32> {
        let g = &self.grid;
        let (gx, gy) = g.to_grid(x, y);
        if !(gx >= 0.0 && gy >= 0.0 && gx <= (g.nx - 1) as f32 && gy <= (g.ny - 1) as f32) {
            return None;
        }
        let (ix, iy) = ((gx.floor() as usize).min(g.nx - 2), (gy.floor() as usize).min(g.ny - 2));
        let (u, v) = (gx - ix as f32, gy - iy as f32);
        let h = |i, j| self.heights[g.index(i, j)];
        // parry splits each cell along the diagonal from (ix+1, iy) to (ix, iy+1).
        Some(if u + v <= 1.0 {
            h(ix, iy) + u * (h(ix + 1, iy) - h(ix, iy)) + v * (h(ix, iy + 1) - h(ix, iy))
        } else {
            h(ix + 1, iy + 1)
                + (1.0 - u) * (h(ix, iy + 1) - h(ix + 1, iy + 1))
                + (1.0 - v) * (h(ix + 1, iy) - h(ix + 1, iy + 1))
        })
    }

    /// An upright pose `height_m` above the first road at centreline sample `k` (wrapping),
    /// heading along the road, nudged a few millimetres off the grid lines as a real pose is.
    /// `None` without roads.
    pub fn pose_on_road(&self, k: usize, height_m: f32) -> Option<Pose> {
        let road = self.roads.first()?;
        let n = road.centreline.len();
        let (a, b) = (road.centreline[k % n], road.centreline[(k + 1) % n]);
        let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
        let (x, y) = (a[0] + 0.0031, a[1] + 0.0027);
        Some(Pose::from_parts(
            Vector::new(x, y, self.height_at_clamped(x, y) + height_m),
            Rot3::from_rotation_z(yaw),
        ))
    }

    /// Ground height, clamped to the world's edge.
    pub fn height_at_clamped(&self, x: f32, y: f32) -> f32 {
        let (lo, hi) = self.grid.bounds();
        self.height_at(x.clamp(lo[0], hi[0]), y.clamp(lo[1], hi[1]))
            .unwrap_or(0.0)
    }

    /// Ground material at a world point (nearest sample); void outside the world.
    pub fn ground_at(&self, x: f32, y: f32) -> Class {
        self.grid
            .nearest(x, y)
            .map_or(Class::Void, |(ix, iy)| self.ground[self.grid.index(ix, iy)])
    }

    /// Exact world truth: the class of the static top surface at a world point (nearest
    /// sample); void outside the world. Actors are added by [`crate::bev`] for a given time.
    pub fn class_at(&self, x: f32, y: f32) -> Class {
        self.grid
            .nearest(x, y)
            .map_or(Class::Void, |(ix, iy)| self.class_map[self.grid.index(ix, iy)])
    }

    /// Pose of actor `k` at time `t_s`.
    pub fn actor_pose(&self, k: usize, t_s: f64) -> Pose {
        self.actors[k].pose_at(t_s, |x, y| self.height_at_clamped(x, y))
    }

    /// Casts a world-frame ray (unit direction) against everything at time `t_s`: terrain
    /// (the fast caster), objects and actors. `actors` are the actors at that time
    /// (see [`World::actors_at`]); pass an empty slice to leave actors out.
    pub fn cast_ray_with(&self, ray: &Ray, max_distance_m: f32, actors: &[ActorAt]) -> Option<WorldHit> {
        let mut best: Option<WorldHit> = None;
        if let Some((t, normal, _)) = self.terrain_caster.cast(ray, max_distance_m) {
            let p = ray.point_at(t);
            best = Some(WorldHit {
                distance_m: t,
                point: p,
                normal,
                class: self.ground_at(p.x, p.y),
                instance_id: TERRAIN_INSTANCE,
            });
        }
        let limit = best.map_or(max_distance_m, |b| b.distance_m);
        if let Some((leaf, t)) = self.primitives_bvh.cast_ray(ray, limit, |leaf, best_so_far| {
            let (pose, prim, _) = &self.primitives[leaf as usize];
            prim.cast(pose, ray, best_so_far).map(|h| h.0)
        }) {
            let (pose, prim, k) = &self.primitives[leaf as usize];
            let o = &self.objects[*k as usize];
            let normal = prim.cast(pose, ray, limit).map_or(-ray.dir, |h| h.1);
            best = Some(WorldHit {
                distance_m: t,
                point: ray.point_at(t),
                normal,
                class: o.class(),
                instance_id: o.instance_id,
            });
        }
        self.cast_actors(ray, max_distance_m, actors, best)
    }

    /// Gathers the object primitives a column of rays may hit (see `object_grid.rs`): rays
    /// from `origin` whose horizontal part runs along the unit `u` and strays from it by at most
    /// `lateral_per_m` per metre, up to `max_s_m` along `u`.
    pub fn gather_column(
        &self,
        origin: Vector,
        u: [f32; 2],
        lateral_per_m: f32,
        max_s_m: f32,
        pad_m: f32,
        scratch: &mut ColumnScratch,
    ) {
        self.primitive_grid
            .gather(&self.primitive_aabbs, origin, u, lateral_per_m, max_s_m, pad_m, scratch);
    }

    /// As [`World::cast_ray_with`], with the objects taken from a column's candidates (which
    /// must come from [`World::gather_column`] for this ray's column), for a ray known not to
    /// meet the terrain before `terrain_from_m` (0 when nothing is known). Same hits, fewer
    /// tests. Also returns how far along the ray it is now known to stay above the terrain.
    /// `actors` are those the column may meet (see [`box_may_meet_wedge`]), each with its
    /// index in [`World::actors`] and its pose at the column's time.
    ///
    /// The candidates that start before `terrain_from_m` are tested first: when one of them is
    /// hit there, the terrain cannot be nearer and is not walked at all; otherwise the terrain
    /// is walked up to the nearest object hit so far, and the remaining candidates are tested
    /// up to the nearer of the two. An object exactly at the terrain's distance wins, as in
    /// `cast_ray_with`.
    pub fn cast_ray_candidates(
        &self,
        ray: &Ray,
        max_distance_m: f32,
        actors: &[(u32, ActorAt)],
        along: CandidateRay,
        candidates: &[Candidate],
        terrain_from_m: f32,
    ) -> (Option<WorldHit>, f32) {
        let mut objects = CandidateWalk {
            best_t: max_distance_m,
            best: None,
            next: 0,
        };
        let terrain_from_m = terrain_from_m.min(max_distance_m);
        // A large finite inverse for a zero component: an origin in the slab's plane then
        // counts as inside it (never a lost hit), one outside as outside.
        let inv = ray.dir.map(|d| if d == 0.0 { 1e30 } else { 1.0 / d });
        self.test_candidates(ray, inv, along, candidates, terrain_from_m, &mut objects);
        let (terrain, reach) = if objects.best.is_some() && objects.best_t <= terrain_from_m {
            (None, terrain_from_m)
        } else {
            let limit = objects.best_t;
            let caster = &self.terrain_caster;
            let mut walked = caster.cast_from(ray, terrain_from_m, limit);
            // A chained start that came out implausible (the ring below slipped through the
            // ground) is walked again from the origin: the per-ray answer.
            let above = along.origin_above_terrain;
            if terrain_from_m > 0.0 && caster.implausible_from(above, ray, walked, limit) {
                walked = caster.cast_from(ray, 0.0, limit);
            }
            if caster.implausible_from(above, ray, walked, limit) {
                // Nothing is known to bound the ring above.
                (walked.filter(|h| h.0 < limit || objects.best.is_none()), 0.0)
            } else {
                match walked {
                    Some(hit) if hit.0 < limit || objects.best.is_none() => (Some(hit), hit.0),
                    // Not nearer than the object: known clear up to the object only.
                    Some(_) => (None, limit),
                    None if objects.best.is_none() => (None, limit.min(caster.grid_exit(ray))),
                    None => (None, limit),
                }
            }
        };
        if let Some((t, _, _)) = terrain {
            // The terrain is nearer than any object so far.
            objects.best_t = t;
            objects.best = None;
        }
        self.test_candidates(ray, inv, along, candidates, f32::INFINITY, &mut objects);
        let best = match (objects.best, terrain) {
            (Some((leaf, normal)), _) => {
                let o = &self.objects[self.primitives[leaf as usize].2 as usize];
                Some(WorldHit {
                    distance_m: objects.best_t,
                    point: ray.point_at(objects.best_t),
                    normal,
                    class: o.class(),
                    instance_id: o.instance_id,
                })
            }
            (None, Some((t, normal, _))) => {
                let p = ray.point_at(t);
                Some(WorldHit {
                    distance_m: t,
                    point: p,
                    normal,
                    class: self.ground_at(p.x, p.y),
                    instance_id: TERRAIN_INSTANCE,
                })
            }
            (None, None) => None,
        };
        let actors = actors.iter().map(|(k, at)| (&self.actors[*k as usize], at));
        (self.cast_actors_of(ray, max_distance_m, actors, best), reach)
    }

    /// Tests candidates in order from `walk.next` while they may be hit before `walk.best_t`
    /// and start (along `u`) before the ray has gone `before_t`; keeps the nearest hit in
    /// `walk`. An object exactly at `best_t` wins when nothing else has (the terrain's tie
    /// rule). At distance t the ray is `s_offset_m + h t` along `u` from the candidates' origin.
    /// `inv`: the ray's inverse direction per axis, for the slab tests.
    fn test_candidates(
        &self,
        ray: &Ray,
        inv: Vector,
        along: CandidateRay,
        candidates: &[Candidate],
        before_t: f32,
        walk: &mut CandidateWalk,
    ) {
        let (h, s_off) = (along.h, along.s_offset_m);
        let inv_h = 1.0 / h;
        while let Some(c) = candidates.get(walk.next) {
            // Along u the ray has gone h * t: nothing starting farther can be hit before best_t.
            if c.s0 > s_off + h * walk.best_t + 1e-3 {
                walk.next = candidates.len();
                return;
            }
            if c.s0 > s_off + h * before_t + 1e-3 {
                return;
            }
            // A rising ray already above every remaining box cannot hit any of them.
            if ray.dir.z > 0.0 && ray.origin.z + ray.dir.z * ((c.s0 - s_off) * inv_h) > c.zmax_from_here + 1e-3 {
                walk.next = candidates.len();
                return;
            }
            walk.next += 1;
            if !slab_hit(&c.aabb, ray.origin, inv, walk.best_t) {
                continue;
            }
            let (pose, prim, _) = &self.primitives[c.leaf as usize];
            if let Some((t, n)) = prim.cast(pose, ray, walk.best_t)
                && (t < walk.best_t || (t == walk.best_t && walk.best.is_none()))
            {
                walk.best_t = t;
                walk.best = Some((c.leaf, n));
            }
        }
    }

    /// The nearer of `best` and the first actor hit.
    fn cast_actors(
        &self,
        ray: &Ray,
        max_distance_m: f32,
        actors: &[ActorAt],
        best: Option<WorldHit>,
    ) -> Option<WorldHit> {
        self.cast_actors_of(ray, max_distance_m, self.actors.iter().zip(actors), best)
    }

    /// As [`World::cast_actors`], over the given actors only.
    fn cast_actors_of<'a>(
        &self,
        ray: &Ray,
        max_distance_m: f32,
        actors: impl Iterator<Item = (&'a Actor, &'a ActorAt)>,
        mut best: Option<WorldHit>,
    ) -> Option<WorldHit> {
        for (a, at) in actors {
            let limit = best.map_or(max_distance_m, |b| b.distance_m);
            if at.aabb.cast_local_ray(ray, limit, true).is_none() {
                continue;
            }
            if let Some(hit) = a.object.shape.cast_ray_and_get_normal(&at.pose, ray, limit, true)
                && hit.time_of_impact < limit
            {
                best = Some(WorldHit {
                    distance_m: hit.time_of_impact,
                    point: ray.point_at(hit.time_of_impact),
                    normal: hit.normal,
                    class: Class::Dynamic,
                    instance_id: a.object.instance_id,
                });
            }
        }
        best
    }

    /// Casts a world-frame ray against everything, actors at their pose at `t_s`.
    pub fn cast_ray(&self, ray: &Ray, max_distance_m: f32, t_s: f64) -> Option<WorldHit> {
        self.cast_ray_with(ray, max_distance_m, &self.actors_at(t_s))
    }

    /// Every actor's pose and box at time `t_s`.
    pub fn actors_at(&self, t_s: f64) -> Vec<ActorAt> {
        (0..self.actors.len())
            .map(|k| {
                let pose = self.actor_pose(k, t_s);
                ActorAt {
                    pose,
                    aabb: self.actors[k].object.shape.compute_aabb(&pose),
                }
            })
            .collect()
    }

    /// The terrain alone through parry's own `HeightField` cast (the reference the fast caster
    /// is tested and benchmarked against).
    pub fn cast_ray_terrain_parry(&self, ray: &Ray, max_distance_m: f32) -> Option<f32> {
        self.terrain
            .cast_ray(&self.world_from_terrain, ray, max_distance_m, true)
    }

    /// The terrain alone through the fast caster.
    pub fn cast_ray_terrain(&self, ray: &Ray, max_distance_m: f32) -> Option<f32> {
        self.terrain_caster.cast(ray, max_distance_m).map(|h| h.0)
    }

    /// Share of the world's samples of each ground material, indexed by class.
    pub fn ground_coverage(&self) -> [f64; Class::COUNT] {
        let mut counts = [0usize; Class::COUNT];
        for c in &self.ground {
            counts[c.index() as usize] += 1;
        }
        counts.map(|c| c as f64 / self.ground.len() as f64)
    }

    /// A 64-bit fingerprint of heights, materials, the class map, objects and actors.
    /// FNV-1a written out here because std's hasher is not stable across Rust releases and
    /// the value is printed for users to compare runs.
    pub fn fingerprint(&self) -> u64 {
        let mut h = Fnv::default();
        for v in &self.heights {
            h.write(&v.to_bits().to_le_bytes());
        }
        h.write(&self.ground.iter().map(|c| c.index()).collect::<Vec<_>>());
        h.write(&self.class_map.iter().map(|c| c.index()).collect::<Vec<_>>());
        let pose_bytes = |h: &mut Fnv, p: &Pose| {
            for v in [
                p.translation.x,
                p.translation.y,
                p.translation.z,
                p.rotation.x,
                p.rotation.y,
                p.rotation.z,
                p.rotation.w,
            ] {
                h.write(&v.to_bits().to_le_bytes());
            }
        };
        for o in &self.objects {
            h.write(&o.instance_id.to_le_bytes());
            h.write(o.kind.name().as_bytes());
            pose_bytes(&mut h, &o.world_from_object);
            h.write(&o.footprint_radius_m.to_bits().to_le_bytes());
        }
        for a in &self.actors {
            h.write(&a.object.instance_id.to_le_bytes());
            for p in &a.path {
                h.write(&p[0].to_bits().to_le_bytes());
                h.write(&p[1].to_bits().to_le_bytes());
            }
            h.write(&a.speed_mps.to_bits().to_le_bytes());
            h.write(&a.phase_m.to_bits().to_le_bytes());
        }
        h.0
    }
}

struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= *b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}
