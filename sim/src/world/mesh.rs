//! The whole world as one triangle mesh with a class and an instance per face, written as PLY:
//! for looking at a world in MeshLab, Blender or trimesh, for feeding it to another simulator,
//! and for casting the LiDAR's rays through another ray tracer (`bench/peers/lidar_embree.py`).
//!
//! The terrain is exact: the heightfield's own triangles at full resolution, split along the
//! same diagonal as the ray caster's. Curved primitives (cylinders, cones, balls) are
//! tessellated with as many segments as keep every face within `tolerance_m` of the true
//! surface: segments for an inscribed depth (the sagitta `r (1 - cos(pi / n))` of the chords,
//! twice that in the middle of a ball's faces) of twice the tolerance, then the vertices moved
//! out by half of it, so that the faces straddle the surface (capsules, only the walkers, stay
//! inscribed). A ray that meets a face
//! squarely meets the true surface within that distance; along a ray at incidence `a` the
//! difference is up to `tolerance / cos(a)`, and only rays that graze a silhouette can hit one
//! and miss the other. Boxes and hulls are exact.

use std::io::{self, BufWriter, Write};
use std::path::Path;

use parry3d::math::{Pose, Vector};
use parry3d::shape::SharedShape;

use crate::class::Class;
use crate::world::generate::World;
use crate::world::object::{Object, TERRAIN_INSTANCE};

/// Default largest distance of a tessellated face from its true curved surface, metres.
pub const DEFAULT_TOLERANCE_M: f32 = 0.002;

/// Fewest and most segments around a curved primitive.
const MIN_SEGMENTS: u32 = 8;
const MAX_SEGMENTS: u32 = 512;

/// An indexed triangle mesh with a class and an instance id per face, world frame (z up).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorldMesh {
    pub positions: Vec<[f32; 3]>,
    /// Counter-clockwise seen from outside (terrain: from above).
    pub triangles: Vec<[u32; 3]>,
    /// Class index per face.
    pub class: Vec<u8>,
    /// Instance id per face (0: the terrain).
    pub instance: Vec<u32>,
}

/// Segments around a circle of radius `r` that keep the chords within `tolerance_m` of it.
pub fn segments_for(radius_m: f32, tolerance_m: f32) -> u32 {
    let ratio = (tolerance_m / radius_m.max(1e-6)).min(1.0);
    let half_angle = (1.0 - ratio).acos().max(1e-6);
    ((std::f32::consts::PI / half_angle).ceil() as u32).clamp(MIN_SEGMENTS, MAX_SEGMENTS)
}

/// Vertices and triangles of one primitive in its own frame: curved ones with `segments`
/// around (half as many from pole to pole); `None` for shapes that are not primitives.
pub fn primitive_trimesh(shape: &SharedShape, segments: u32) -> Option<(Vec<Vector>, Vec<[u32; 3]>)> {
    let s = segments.max(3);
    Some(if let Some(b) = shape.as_ball() {
        b.to_trimesh(s, s.div_ceil(2))
    } else if let Some(c) = shape.as_cylinder() {
        c.to_trimesh(s)
    } else if let Some(c) = shape.as_cone() {
        c.to_trimesh(s)
    } else if let Some(c) = shape.as_cuboid() {
        c.to_trimesh()
    } else if let Some(c) = shape.as_capsule() {
        c.to_trimesh(s, s.div_ceil(2))
    } else if let Some(c) = shape.as_convex_polyhedron() {
        c.to_trimesh()
    } else {
        return None;
    })
}

/// Radius that sets a primitive's tessellation (0 for flat-faced ones).
fn curvature_radius(shape: &SharedShape) -> f32 {
    if let Some(b) = shape.as_ball() {
        b.radius
    } else if let Some(c) = shape.as_cylinder() {
        c.radius
    } else if let Some(c) = shape.as_cone() {
        c.radius
    } else if let Some(c) = shape.as_capsule() {
        c.radius
    } else {
        0.0
    }
}

/// A primitive's vertices and triangles in its own frame, every face within `tolerance_m` of the
/// true surface (the scheme of the module doc: curved faces straddle the surface, capsules stay
/// inscribed, flat-faced shapes are exact); `None` for shapes that are not primitives. The PLY
/// mesh and the camera tessellate with it, so that what the camera draws and what the LiDAR
/// hits differ by at most the tolerance.
pub fn tessellate(shape: &SharedShape, tolerance_m: f32) -> Option<(Vec<Vector>, Vec<[u32; 3]>)> {
    let radius = curvature_radius(shape);
    // Inscribed, a face lies up to `depth` inside the surface: the sagitta `s` for the
    // chords of cylinders and cones, about `2 s` at the middle of a ball's faces (curved
    // both ways). Segments for a depth of twice the tolerance, then the vertices moved out
    // by half the depth, so the faces straddle the surface within the tolerance either way
    // (capsules, only the walkers, stay inscribed with a depth of the tolerance).
    let (capsule, ball) = (shape.as_capsule().is_some(), shape.as_ball().is_some());
    let sagitta_m = if capsule {
        tolerance_m * 0.5
    } else if ball {
        tolerance_m
    } else {
        2.0 * tolerance_m
    };
    let segments = segments_for(radius, sagitta_m);
    let (mut points, tris) = primitive_trimesh(shape, segments)?;
    if radius > 0.0 && !capsule {
        let s = 1.0 - (std::f32::consts::PI / segments as f32).cos();
        let scale = 1.0 + if ball { s } else { 0.5 * s };
        for p in &mut points {
            // Balls about their centre; cylinders and cones across their axis (local y).
            *p = if ball {
                *p * scale
            } else {
                Vector::new(p.x * scale, p.y, p.z * scale)
            };
        }
    }
    Some((points, tris))
}

impl WorldMesh {
    /// Faces in the mesh.
    pub fn faces(&self) -> usize {
        self.triangles.len()
    }

    /// Appends one primitive at a world pose.
    fn push_primitive(&mut self, shape: &SharedShape, pose: &Pose, class: Class, instance: u32, tolerance_m: f32) {
        let Some((points, tris)) = tessellate(shape, tolerance_m) else {
            return;
        };
        let base = self.positions.len() as u32;
        self.positions.extend(points.iter().map(|p| (*pose * *p).to_array()));
        for t in tris {
            self.triangles.push(t.map(|i| base + i));
            self.class.push(class.index());
            self.instance.push(instance);
        }
    }

    /// Appends every primitive of an object at a world pose.
    fn push_object(&mut self, object: &Object, pose: &Pose, class: Class, tolerance_m: f32) {
        match object.shape.as_compound() {
            Some(compound) => {
                for (part_pose, part) in compound.shapes() {
                    self.push_primitive(part, &(*pose * *part_pose), class, object.instance_id, tolerance_m);
                }
            }
            None => self.push_primitive(&object.shape, pose, class, object.instance_id, tolerance_m),
        }
    }

    /// Writes binary little-endian PLY: vertices `x y z` (float), faces `vertex_indices`
    /// (uchar count, int indices), `class` (uchar), `instance` (uint) and the class colour as
    /// `red green blue` (uchar, shown by MeshLab). `comments` go into the header.
    pub fn write_ply(&self, out: &mut impl Write, comments: &[String]) -> io::Result<()> {
        let mut w = BufWriter::with_capacity(1 << 20, out);
        writeln!(w, "ply")?;
        writeln!(w, "format binary_little_endian 1.0")?;
        for c in comments {
            // A comment is one header line.
            writeln!(w, "comment {}", c.replace(['\n', '\r'], " "))?;
        }
        writeln!(w, "element vertex {}", self.positions.len())?;
        for axis in ["x", "y", "z"] {
            writeln!(w, "property float {axis}")?;
        }
        writeln!(w, "element face {}", self.triangles.len())?;
        writeln!(w, "property list uchar int vertex_indices")?;
        writeln!(w, "property uchar class")?;
        writeln!(w, "property uint instance")?;
        for channel in ["red", "green", "blue"] {
            writeln!(w, "property uchar {channel}")?;
        }
        writeln!(w, "end_header")?;
        for p in &self.positions {
            for v in p {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        for ((t, &class), &instance) in self.triangles.iter().zip(&self.class).zip(&self.instance) {
            w.write_all(&[3])?;
            for i in t {
                w.write_all(&(*i as i32).to_le_bytes())?;
            }
            w.write_all(&[class])?;
            w.write_all(&instance.to_le_bytes())?;
            let rgb = Class::from_index(class).map_or([255, 255, 255], |c| c.color_rgb8());
            w.write_all(&rgb)?;
        }
        w.flush()
    }

    /// Writes the PLY to `path` atomically (a temporary file, then a rename).
    pub fn save_ply(&self, path: &Path, comments: &[String]) -> io::Result<()> {
        crate::fs::write_atomic_with(path, |tmp| {
            let mut f = std::fs::File::create(tmp)?;
            self.write_ply(&mut f, comments)?;
            f.sync_all()
        })
    }
}

impl World {
    /// The whole world as one mesh at simulated time `t_s` (actors where they are then): the
    /// terrain's triangles at full resolution (each face labelled with the ground material at
    /// its centroid, the nearest sample, as the LiDAR labels a terrain hit), then every object
    /// and actor with curved primitives within `tolerance_m` (see the module's note).
    pub fn triangle_mesh(&self, t_s: f64, tolerance_m: f32) -> WorldMesh {
        let g = &self.grid;
        let mut mesh = WorldMesh::default();
        let cells = (g.nx - 1) * (g.ny - 1);
        mesh.positions.reserve(g.len());
        mesh.triangles.reserve(2 * cells);
        for iy in 0..g.ny {
            for ix in 0..g.nx {
                let p = g.position(ix, iy);
                mesh.positions.push([p[0], p[1], self.heights[g.index(ix, iy)]]);
            }
        }
        let v = |ix: usize, iy: usize| g.index(ix, iy) as u32;
        for iy in 0..g.ny - 1 {
            for ix in 0..g.nx - 1 {
                // The caster's split: triangle A (00, 10, 01), triangle B (10, 11, 01).
                let (a, b, c, d) = (v(ix, iy), v(ix + 1, iy), v(ix, iy + 1), v(ix + 1, iy + 1));
                for tri in [[a, b, c], [b, d, c]] {
                    let centroid = tri.map(|k| mesh.positions[k as usize]);
                    let cx = (centroid[0][0] + centroid[1][0] + centroid[2][0]) / 3.0;
                    let cy = (centroid[0][1] + centroid[1][1] + centroid[2][1]) / 3.0;
                    mesh.triangles.push(tri);
                    mesh.class.push(self.ground_at(cx, cy).index());
                    mesh.instance.push(TERRAIN_INSTANCE);
                }
            }
        }
        for o in &self.objects {
            mesh.push_object(o, &o.world_from_object, o.class(), tolerance_m);
        }
        for (k, a) in self.actors.iter().enumerate() {
            mesh.push_object(&a.object, &self.actor_pose(k, t_s), Class::Dynamic, tolerance_m);
        }
        mesh
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straddling_faces_stay_within_the_tolerance() {
        // A ball of radius 3 m: every vertex and every face centre within 2 mm of the sphere.
        let (tol, r) = (0.002f32, 3.0f32);
        let mut mesh = WorldMesh::default();
        mesh.push_primitive(&SharedShape::ball(r), &Pose::IDENTITY, Class::Tree, 1, tol);
        let off = |p: Vector| (p.length() - r).abs();
        for t in &mesh.triangles {
            let p = t.map(|i| Vector::from_array(mesh.positions[i as usize]));
            // Points all over the face, its vertices and edges included.
            for i in 0..=8 {
                for j in 0..=8 - i {
                    let (a, b) = (i as f32 / 8.0, j as f32 / 8.0);
                    let q = p[0] * (1.0 - a - b) + p[1] * a + p[2] * b;
                    assert!(off(q) <= tol * 1.01, "a point of a face {} m off", off(q));
                }
            }
        }
        // And a cylinder of radius 0.4 m.
        let mut mesh = WorldMesh::default();
        mesh.push_primitive(&SharedShape::cylinder(1.0, 0.4), &Pose::IDENTITY, Class::Tree, 1, tol);
        for t in &mesh.triangles {
            let p = t.map(|i| Vector::from_array(mesh.positions[i as usize]));
            for i in 0..=8 {
                let q = p[0] + (p[1] - p[0]) * (i as f32 / 8.0);
                if q.y.abs() < 0.999 {
                    let off = (q.x.hypot(q.z) - 0.4).abs();
                    assert!(off <= tol * 1.01, "a point of the side {off} m off");
                }
            }
        }
    }

    #[test]
    fn segments_keep_the_chords_within_the_tolerance() {
        for (r, tol) in [(0.1f32, 0.002f32), (0.5, 0.002), (6.0, 0.002), (3.0, 0.01)] {
            let n = segments_for(r, tol);
            let sagitta = r * (1.0 - (std::f32::consts::PI / n as f32).cos());
            assert!(sagitta <= tol * 1.0001, "r {r}: {n} segments leave {sagitta} m");
            // One segment fewer would not.
            if n > MIN_SEGMENTS {
                let fewer = r * (1.0 - (std::f32::consts::PI / (n - 1) as f32).cos());
                assert!(fewer > tol, "r {r}: {} segments would do", n - 1);
            }
        }
        assert_eq!(segments_for(0.0, 0.002), MIN_SEGMENTS);
    }

    #[test]
    fn ply_header_and_body_have_the_declared_sizes() {
        let mesh = WorldMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5]],
            triangles: vec![[0, 1, 2]],
            class: vec![Class::Road.index()],
            instance: vec![7],
        };
        let mut bytes = Vec::new();
        mesh.write_ply(&mut bytes, &["a\ntest".into()]).expect("write");
        let end = b"end_header\n";
        let at = bytes.windows(end.len()).position(|w| w == end).expect("header") + end.len();
        let header = std::str::from_utf8(&bytes[..at]).expect("ascii header");
        assert!(header.starts_with("ply\nformat binary_little_endian 1.0\ncomment a test\n"));
        assert!(header.contains("element vertex 3\n") && header.contains("element face 1\n"));
        // 3 vertices of 12 bytes; one face: count, 3 indices, class, instance, rgb.
        assert_eq!(bytes.len() - at, 3 * 12 + 1 + 12 + 1 + 4 + 3);
        let face = &bytes[at + 36..];
        assert_eq!(face[0], 3);
        assert_eq!(i32::from_le_bytes(face[9..13].try_into().expect("4 bytes")), 2);
        assert_eq!(face[13], Class::Road.index());
        assert_eq!(u32::from_le_bytes(face[14..18].try_into().expect("4 bytes")), 7);
        assert_eq!(&face[18..21], &Class::Road.color_rgb8());
    }
}
