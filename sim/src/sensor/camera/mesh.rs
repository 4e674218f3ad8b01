//! Meshes for the camera: objects tessellated once into world-space tiles, the terrain built
//! per frame at a level of detail that follows the distance to the camera.

use bytemuck::{Pod, Zeroable};
use parry3d::math::{Pose, Vector};
use parry3d::shape::SharedShape;

use crate::class::Class;
use crate::world::generate::World;
use crate::world::object::{Object, ObjectKind};

/// A vertex: world position, normal, class (low byte) and material (second byte).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Vertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
    pub packed: u32,
}

/// Material id of terrain vertices: the shader takes class and material from the ground
/// class texture instead.
pub const TERRAIN_MATERIAL: u32 = 255;

/// Material ids of object parts (the shader's `albedo` switch).
pub mod material {
    pub const BARK: u32 = 10;
    pub const LEAVES: u32 = 11;
    pub const NEEDLES: u32 = 12;
    pub const BUSH: u32 = 13;
    pub const ROCK: u32 = 14;
    pub const LOG: u32 = 15;
    pub const POLE: u32 = 16;
    pub const FENCE: u32 = 17;
    pub const WALL: u32 = 18;
    pub const ROOF: u32 = 19;
    pub const PERSON: u32 = 20;
    pub const VEHICLE: u32 = 21;
}

fn pack(class: Class, material: u32) -> u32 {
    class.index() as u32 | (material << 8)
}

fn part_material(kind: ObjectKind, part: usize, shape: &SharedShape) -> u32 {
    use material::*;
    match kind {
        ObjectKind::Tree if part == 0 => BARK,
        ObjectKind::Tree if shape.as_cone().is_some() => NEEDLES,
        ObjectKind::Tree => LEAVES,
        ObjectKind::Bush => BUSH,
        ObjectKind::Rock => ROCK,
        ObjectKind::Log => LOG,
        ObjectKind::Pole => POLE,
        ObjectKind::Fence => FENCE,
        ObjectKind::Building if part == 0 => WALL,
        ObjectKind::Building => ROOF,
        ObjectKind::Person => PERSON,
        ObjectKind::Vehicle => VEHICLE,
    }
}

/// Triangles of one primitive, world frame (un-indexed: every face has its own vertices).
fn primitive_triangles(shape: &SharedShape, pose: &Pose, packed: u32, detail: u32, out: &mut Vec<Vertex>) {
    let (points, tris) = if let Some(b) = shape.as_ball() {
        b.to_trimesh(2 * detail, detail)
    } else if let Some(c) = shape.as_cylinder() {
        c.to_trimesh(2 * detail)
    } else if let Some(c) = shape.as_cone() {
        c.to_trimesh(2 * detail)
    } else if let Some(c) = shape.as_cuboid() {
        c.to_trimesh()
    } else if let Some(c) = shape.as_capsule() {
        c.to_trimesh(2 * detail, detail)
    } else if let Some(c) = shape.as_convex_polyhedron() {
        c.to_trimesh()
    } else {
        return;
    };
    // Smooth normals for round shapes (from the shape's centre), flat for boxes and hulls.
    let round = shape.as_ball().is_some() || shape.as_capsule().is_some();
    for t in tris {
        let p: [Vector; 3] = t.map(|i| *pose * points[i as usize]);
        let face = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
        for (k, q) in p.iter().enumerate() {
            let n = if round {
                (pose.rotation * points[t[k] as usize]).normalize_or_zero()
            } else {
                face
            };
            out.push(Vertex {
                position: q.to_array(),
                normal: n.to_array(),
                packed,
            });
        }
    }
}

/// Appends the triangles of an object at a pose.
pub fn object_triangles(object: &Object, pose: &Pose, detail: u32, out: &mut Vec<Vertex>) {
    let class = object.class();
    match object.shape.as_compound() {
        Some(compound) => {
            for (k, (part_pose, part)) in compound.shapes().iter().enumerate() {
                let packed = pack(class, part_material(object.kind, k, part));
                primitive_triangles(part, &(*pose * *part_pose), packed, detail, out);
            }
        }
        None => primitive_triangles(
            &object.shape,
            pose,
            pack(class, part_material(object.kind, 0, &object.shape)),
            detail,
            out,
        ),
    }
}

/// Static triangles of one tile at two levels of detail, and the tile's bounding box.
#[derive(Clone, Copy, Debug)]
pub struct Tile {
    pub min: [f32; 3],
    pub max: [f32; 3],
    /// (first vertex, vertex count) of the fine and the coarse tessellation.
    pub fine: (u32, u32),
    pub coarse: (u32, u32),
}

/// Tessellation detail of objects near the camera and beyond `COARSE_FROM_M`.
pub const FINE_DETAIL: u32 = 6;
pub const COARSE_DETAIL: u32 = 3;
/// Distance from which object tiles are drawn coarse, metres.
pub const COARSE_FROM_M: f32 = 35.0;

/// Side of a static-object tile, metres.
pub const OBJECT_TILE_M: f32 = 16.0;

/// Every static object tessellated once, grouped into square tiles for culling.
pub fn static_tiles(world: &World) -> (Vec<Vertex>, Vec<Tile>) {
    let (lo, hi) = world.grid.bounds();
    let nx = (((hi[0] - lo[0]) / OBJECT_TILE_M).ceil() as usize).max(1);
    let ny = (((hi[1] - lo[1]) / OBJECT_TILE_M).ceil() as usize).max(1);
    let mut buckets: Vec<Vec<usize>> = vec![Vec::new(); nx * ny];
    for (k, o) in world.objects.iter().enumerate() {
        let t = o.world_from_object.translation;
        let bx = (((t.x - lo[0]) / OBJECT_TILE_M) as usize).min(nx - 1);
        let by = (((t.y - lo[1]) / OBJECT_TILE_M) as usize).min(ny - 1);
        buckets[by * nx + bx].push(k);
    }
    let mut vertices = Vec::new();
    let mut tiles = Vec::new();
    for bucket in buckets {
        if bucket.is_empty() {
            continue;
        }
        let mut ranges = [(0u32, 0u32); 2];
        for (level, detail) in [FINE_DETAIL, COARSE_DETAIL].into_iter().enumerate() {
            let first = vertices.len();
            for &k in &bucket {
                let o = &world.objects[k];
                object_triangles(o, &o.world_from_object, detail, &mut vertices);
            }
            ranges[level] = (first as u32, (vertices.len() - first) as u32);
        }
        let (mut min, mut max) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for v in &vertices[ranges[0].0 as usize..(ranges[0].0 + ranges[0].1) as usize] {
            for a in 0..3 {
                min[a] = min[a].min(v.position[a]);
                max[a] = max[a].max(v.position[a]);
            }
        }
        tiles.push(Tile {
            min,
            max,
            fine: ranges[0],
            coarse: ranges[1],
        });
    }
    (vertices, tiles)
}

/// Frustum planes (a, b, c, d) with a x + b y + c z + d >= 0 inside, from a view-projection
/// matrix (column-major, wgpu depth range [0, 1]).
pub fn frustum_planes(view_proj: &[[f32; 4]; 4]) -> [[f32; 4]; 5] {
    let row = |i: usize| [view_proj[0][i], view_proj[1][i], view_proj[2][i], view_proj[3][i]];
    let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
    let add = |a: [f32; 4], b: [f32; 4], s: f32| [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2], a[3] + s * b[3]];
    // left, right, bottom, top, near (far is handled by distance culling).
    [
        add(r3, r0, 1.0),
        add(r3, r0, -1.0),
        add(r3, r1, 1.0),
        add(r3, r1, -1.0),
        r2,
    ]
}

/// True when a box may intersect the frustum.
pub fn box_visible(planes: &[[f32; 4]; 5], min: [f32; 3], max: [f32; 3]) -> bool {
    planes.iter().all(|p| {
        let v = [
            if p[0] >= 0.0 { max[0] } else { min[0] },
            if p[1] >= 0.0 { max[1] } else { min[1] },
            if p[2] >= 0.0 { max[2] } else { min[2] },
        ];
        p[0] * v[0] + p[1] * v[1] + p[2] * v[2] + p[3] >= 0.0
    })
}

/// Cells per side of a terrain tile.
pub const TERRAIN_TILE_CELLS: usize = 64;

/// On-screen size a terrain cell may reach before the next finer level is used, pixels.
pub const TERRAIN_PIXELS_PER_CELL: f32 = 24.0;

/// Builds the visible terrain around the camera: tiles in the frustum and within `far_m`,
/// each at the coarsest step (1, 2, 4, ... samples) whose cells stay under
/// `TERRAIN_PIXELS_PER_CELL` on screen; skirts hide the cracks between levels. Vertices sit on
/// exact height samples.
pub fn terrain_vertices(
    world: &World,
    camera_pos: Vector,
    planes: &[[f32; 4]; 5],
    fx_px: f32,
    far_m: f32,
    out: &mut Vec<Vertex>,
    indices: &mut Vec<u32>,
) {
    let g = &world.grid;
    let cells = TERRAIN_TILE_CELLS;
    let (tx, ty) = ((g.nx - 1).div_ceil(cells), (g.ny - 1).div_ceil(cells));
    let h = |ix: usize, iy: usize| world.heights[g.index(ix.min(g.nx - 1), iy.min(g.ny - 1))];
    let mut visible: Vec<(f32, TileSpan)> = Vec::new();
    for by in 0..ty {
        for bx in 0..tx {
            let (x0, y0) = (bx * cells, by * cells);
            let (x1, y1) = ((x0 + cells).min(g.nx - 1), (y0 + cells).min(g.ny - 1));
            let (p0, p1) = (g.position(x0, y0), g.position(x1, y1));
            // Height range of the tile from the pyramid-free scan of its corners and centre
            // would miss peaks, so scan every 4th sample (cheap, conservative enough with the
            // skirt below).
            let (mut zmin, mut zmax) = (f32::INFINITY, f32::NEG_INFINITY);
            for iy in (y0..=y1).step_by(4) {
                for ix in (x0..=x1).step_by(4) {
                    let z = h(ix, iy);
                    zmin = zmin.min(z);
                    zmax = zmax.max(z);
                }
            }
            let (min, max) = ([p0[0], p0[1], zmin - 1.0], [p1[0], p1[1], zmax + 1.0]);
            let dx = (camera_pos.x - camera_pos.x.clamp(min[0], max[0])).abs();
            let dy = (camera_pos.y - camera_pos.y.clamp(min[1], max[1])).abs();
            let dist = dx.hypot(dy);
            if dist > far_m || !box_visible(planes, min, max) {
                continue;
            }
            let dist = dist.max(0.5);
            let mut step = 1usize;
            while step < cells && (2 * step) as f32 * g.cell_size_m * fx_px / dist <= TERRAIN_PIXELS_PER_CELL {
                step *= 2;
            }
            visible.push((dist, TileSpan { x0, y0, x1, y1, step }));
        }
    }
    // Near to far, so that the depth test culls hidden fragments early.
    visible.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (_, span) in visible {
        emit_tile(world, span, out, indices);
    }
}

/// The height samples [x0, x1] x [y0, y1] of a terrain tile, drawn every `step` samples.
#[derive(Clone, Copy, Debug)]
struct TileSpan {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    step: usize,
}

fn emit_tile(world: &World, span: TileSpan, out: &mut Vec<Vertex>, indices: &mut Vec<u32>) {
    let TileSpan { x0, y0, x1, y1, step } = span;
    let g = &world.grid;
    let h = |ix: usize, iy: usize| world.heights[g.index(ix, iy)];
    let normal = |ix: usize, iy: usize| {
        let (xa, xb) = (ix.saturating_sub(step), (ix + step).min(g.nx - 1));
        let (ya, yb) = (iy.saturating_sub(step), (iy + step).min(g.ny - 1));
        let dzdx = (h(xb, iy) - h(xa, iy)) / ((xb - xa).max(1) as f32 * g.cell_size_m);
        let dzdy = (h(ix, yb) - h(ix, ya)) / ((yb - ya).max(1) as f32 * g.cell_size_m);
        Vector::new(-dzdx, -dzdy, 1.0).normalize().to_array()
    };
    let vert = |ix: usize, iy: usize, drop: f32| {
        let p = g.position(ix, iy);
        Vertex {
            position: [p[0], p[1], h(ix, iy) - drop],
            normal: normal(ix, iy),
            packed: TERRAIN_MATERIAL << 8,
        }
    };
    let xs: Vec<usize> = (x0..x1).step_by(step).chain(std::iter::once(x1)).collect();
    let ys: Vec<usize> = (y0..y1).step_by(step).chain(std::iter::once(y1)).collect();
    // Shared grid vertices (labels come from the class texture, so sharing is safe).
    let base = out.len() as u32;
    let nxv = xs.len() as u32;
    for &iy in &ys {
        for &ix in &xs {
            out.push(vert(ix, iy, 0.0));
        }
    }
    for j in 0..ys.len() as u32 - 1 {
        for i in 0..nxv - 1 {
            let (a, b, c, d) = (
                base + j * nxv + i,
                base + j * nxv + i + 1,
                base + (j + 1) * nxv + i,
                base + (j + 1) * nxv + i + 1,
            );
            // The same diagonal as the heightfield: (i+1, j) to (i, j+1).
            indices.extend_from_slice(&[a, b, c, b, d, c]);
        }
    }
    // Skirts along the four edges, dropping by the coarsest level's possible error.
    if step > 1 {
        let drop = 0.05 * step as f32;
        let mut skirt = |p: (usize, usize), q: (usize, usize)| {
            let k = out.len() as u32;
            out.extend_from_slice(&[
                vert(p.0, p.1, 0.0),
                vert(q.0, q.1, 0.0),
                vert(p.0, p.1, drop),
                vert(q.0, q.1, drop),
            ]);
            indices.extend_from_slice(&[k, k + 1, k + 2, k + 1, k + 3, k + 2]);
        };
        for i in 0..xs.len() - 1 {
            skirt((xs[i], y0), (xs[i + 1], y0));
            skirt((xs[i], y1), (xs[i + 1], y1));
        }
        for j in 0..ys.len() - 1 {
            skirt((x0, ys[j]), (x0, ys[j + 1]));
            skirt((x1, ys[j]), (x1, ys[j + 1]));
        }
    }
}
