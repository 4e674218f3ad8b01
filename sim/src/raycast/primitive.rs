//! Closed-form ray casts for the primitives objects are made of.
//!
//! parry casts rays against cylinders, cones and convex polyhedra with its generic GJK
//! support-map iteration, which is exact but several times slower than a closed form; balls,
//! cuboids and capsules it already solves in closed form. These functions follow parry's
//! layout (one local-space function per primitive, parry's axes: cylinders and cones along
//! local y) and are tested against parry's own casts.

use parry3d::math::{Pose, Vector};
use parry3d::query::Ray;
use parry3d::shape::SharedShape;

/// A primitive ready for fast casts.
#[derive(Clone, Debug)]
pub enum Primitive {
    /// parry's own cast is closed-form for these (ball, cuboid, capsule, ...).
    Parry(SharedShape),
    /// A cylinder along local y.
    Cylinder { half_height: f32, radius: f32 },
    /// A cone along local y, base at -half_height, apex at +half_height.
    Cone { half_height: f32, radius: f32 },
    /// A convex polyhedron as face planes (outward normal, offset): n . p <= d inside.
    Convex { planes: Vec<(Vector, f32)> },
}

impl Primitive {
    /// Chooses the fastest exact cast for a shape.
    pub fn from_shape(shape: &SharedShape) -> Primitive {
        if let Some(c) = shape.as_cylinder() {
            return Primitive::Cylinder {
                half_height: c.half_height,
                radius: c.radius,
            };
        }
        if let Some(c) = shape.as_cone() {
            return Primitive::Cone {
                half_height: c.half_height,
                radius: c.radius,
            };
        }
        if let Some(poly) = shape.as_convex_polyhedron() {
            let points = poly.points();
            let planes = poly
                .faces()
                .iter()
                .map(|f| {
                    let n = f.normal;
                    (n, points.iter().map(|p| n.dot(*p)).fold(f32::NEG_INFINITY, f32::max))
                })
                .collect();
            return Primitive::Convex { planes };
        }
        Primitive::Parry(shape.clone())
    }

    /// Time of impact and outward normal of a local-space ray (solid: an origin inside hits
    /// at 0), within `max_toi`.
    pub fn cast_local(&self, ray: &Ray, max_toi: f32) -> Option<(f32, Vector)> {
        match self {
            Primitive::Parry(shape) => shape
                .cast_local_ray_and_get_normal(ray, max_toi, true)
                .map(|h| (h.time_of_impact, h.normal)),
            Primitive::Cylinder { half_height, radius } => cylinder(*half_height, *radius, ray, max_toi),
            Primitive::Cone { half_height, radius } => cone(*half_height, *radius, ray, max_toi),
            Primitive::Convex { planes } => convex(planes, ray, max_toi),
        }
    }

    /// World-space cast through the primitive's pose.
    #[inline]
    pub fn cast(&self, pose: &Pose, ray: &Ray, max_toi: f32) -> Option<(f32, Vector)> {
        let local = ray.inverse_transform_by(pose);
        self.cast_local(&local, max_toi).map(|(t, n)| (t, pose.rotation * n))
    }
}

/// Smallest root of a t^2 + b t + c in [lo, hi], with `accept` checked on each candidate.
#[inline]
fn quadratic_first(a: f32, b: f32, c: f32, lo: f32, hi: f32, accept: impl Fn(f32) -> bool) -> Option<f32> {
    if a.abs() < 1e-12 {
        if b.abs() < 1e-12 {
            return None;
        }
        let t = -c / b;
        return (t >= lo && t <= hi && accept(t)).then_some(t);
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    // Numerically stable pair of roots.
    let q = -0.5 * (b + b.signum() * s);
    let (r1, r2) = (q / a, if q != 0.0 { c / q } else { -b / a });
    let (t1, t2) = if r1 < r2 { (r1, r2) } else { (r2, r1) };
    [t1, t2].into_iter().find(|&t| t >= lo && t <= hi && accept(t))
}

fn cylinder(hh: f32, r: f32, ray: &Ray, max_toi: f32) -> Option<(f32, Vector)> {
    let (o, d) = (ray.origin, ray.dir);
    let r2 = r * r;
    if o.x * o.x + o.z * o.z <= r2 && o.y.abs() <= hh {
        return Some((0.0, Vector::ZERO));
    }
    let mut best: Option<(f32, Vector)> = None;
    let a = d.x * d.x + d.z * d.z;
    if let Some(t) = quadratic_first(
        a,
        2.0 * (o.x * d.x + o.z * d.z),
        o.x * o.x + o.z * o.z - r2,
        0.0,
        max_toi,
        |t| (o.y + t * d.y).abs() <= hh,
    ) {
        let p = o + d * t;
        best = Some((t, Vector::new(p.x, 0.0, p.z).normalize()));
    }
    if d.y != 0.0 {
        for cap in [hh, -hh] {
            let t = (cap - o.y) / d.y;
            if t >= 0.0 && t <= max_toi && best.is_none_or(|b| t < b.0) {
                let p = o + d * t;
                if p.x * p.x + p.z * p.z <= r2 {
                    best = Some((t, Vector::new(0.0, cap.signum(), 0.0)));
                }
            }
        }
    }
    best
}

fn cone(hh: f32, r: f32, ray: &Ray, max_toi: f32) -> Option<(f32, Vector)> {
    let (o, d) = (ray.origin, ray.dir);
    let k = r / (2.0 * hh);
    let k2 = k * k;
    // Distance below the apex: Y = hh - y.
    let y0 = hh - o.y;
    if (0.0..=2.0 * hh).contains(&y0) && o.x * o.x + o.z * o.z <= k2 * y0 * y0 {
        return Some((0.0, Vector::ZERO));
    }
    let mut best: Option<(f32, Vector)> = None;
    let a = d.x * d.x + d.z * d.z - k2 * d.y * d.y;
    let b = 2.0 * (o.x * d.x + o.z * d.z + k2 * y0 * d.y);
    let c = o.x * o.x + o.z * o.z - k2 * y0 * y0;
    if let Some(t) = quadratic_first(a, b, c, 0.0, max_toi, |t| {
        let yy = y0 - t * d.y;
        (0.0..=2.0 * hh).contains(&yy)
    }) {
        let p = o + d * t;
        let rho = (p.x * p.x + p.z * p.z).sqrt().max(1e-12);
        // Outward normal of the lateral surface: radial component 1, axial k.
        best = Some((t, Vector::new(p.x / rho, k, p.z / rho).normalize()));
    }
    if d.y != 0.0 {
        let t = (-hh - o.y) / d.y;
        if t >= 0.0 && t <= max_toi && best.is_none_or(|b| t < b.0) {
            let p = o + d * t;
            if p.x * p.x + p.z * p.z <= r * r {
                best = Some((t, Vector::NEG_Y));
            }
        }
    }
    best
}

fn convex(planes: &[(Vector, f32)], ray: &Ray, max_toi: f32) -> Option<(f32, Vector)> {
    let (mut t0, mut t1) = (0.0f32, max_toi);
    let mut normal = Vector::ZERO;
    for &(n, d) in planes {
        let denom = n.dot(ray.dir);
        let dist = d - n.dot(ray.origin); // >= 0 inside this plane
        if denom == 0.0 {
            if dist < 0.0 {
                return None;
            }
            continue;
        }
        let t = dist / denom;
        if denom < 0.0 {
            if t > t0 {
                t0 = t;
                normal = n;
            }
        } else if t < t1 {
            t1 = t;
        }
        if t0 > t1 {
            return None;
        }
    }
    Some((t0, normal))
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d::math::Rot3;

    fn rays(seed: u64, n: usize) -> Vec<Ray> {
        let mut s = seed;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            crate::rng::unit_f32(s) * 2.0 - 1.0
        };
        (0..n)
            .map(|_| {
                let o = Vector::new(next() * 4.0, next() * 4.0, next() * 4.0);
                let target = Vector::new(next(), next() * 1.5, next());
                Ray::new(o, (target - o).normalize())
            })
            .collect()
    }

    #[test]
    fn closed_forms_match_parry() {
        let shapes = [
            SharedShape::cylinder(1.2, 0.6),
            SharedShape::cone(1.5, 0.9),
            SharedShape::convex_hull(&[
                Vector::new(1.0, 0.1, 0.2),
                Vector::new(-0.8, 0.3, 0.5),
                Vector::new(0.2, 1.1, -0.4),
                Vector::new(0.1, -0.9, 0.3),
                Vector::new(-0.3, -0.2, -1.0),
                Vector::new(0.5, 0.4, 0.9),
                Vector::new(-0.6, 0.8, -0.2),
            ])
            .expect("hull"),
        ];
        let pose = Pose::from_parts(
            Vector::new(0.3, -0.2, 0.1),
            Rot3::from_rotation_x(0.4) * Rot3::from_rotation_z(0.3),
        );
        for shape in &shapes {
            let fast = Primitive::from_shape(shape);
            assert!(!matches!(fast, Primitive::Parry(_)));
            let (mut hits, mut compared, mut grazing) = (0, 0, 0);
            for ray in rays(7, 4000) {
                let want = shape.cast_ray(&pose, &ray, 50.0, true);
                let got = fast.cast(&pose, &ray, 50.0).map(|h| h.0);
                compared += 1;
                match (want, got) {
                    (Some(a), Some(b)) => {
                        hits += 1;
                        let off = |t: f32| shape.distance_to_point(&pose, ray.point_at(t), false);
                        // The closed form lands on the surface; parry's GJK within about a
                        // millimetre, so a ray grazing an edge may see its entry move along.
                        assert!(
                            b == 0.0 || off(b) < 5e-4,
                            "closed-form hit {} m off the surface",
                            off(b)
                        );
                        if (a - b).abs() > 5e-3 {
                            assert!(off(a) < 3e-3, "toi {a} vs {b} for {ray:?}: {fast:?}");
                            grazing += 1;
                        }
                    }
                    (None, None) => {}
                    (None, Some(b)) => {
                        // A grazing ray parry's GJK gives up on: the closed-form hit must still
                        // lie on the surface, and such rays must stay rare.
                        let d = shape.distance_to_point(&pose, ray.point_at(b), false);
                        assert!(d < 5e-4, "closed-form hit {d} m off the surface for {ray:?}");
                        grazing += 1;
                    }
                    (Some(a), None) => {
                        // parry's GJK reports a grazing ray within its tolerance as a hit: the
                        // ray must pass within a millimetre of the surface there.
                        let d = shape.distance_to_point(&pose, ray.point_at(a), false);
                        assert!(
                            d < 3e-3,
                            "parry hits at {a}, {d} m from the surface; the closed form misses {ray:?}"
                        );
                        grazing += 1;
                    }
                }
            }
            assert!(hits > compared / 10, "{hits} hits of {compared}");
            assert!(
                grazing * 200 < compared,
                "{grazing} grazing disagreements of {compared}"
            );
        }
    }

    #[test]
    fn cylinder_at_a_known_distance() {
        // Radius 0.5 along y at the origin; a ray from x = -3 along +x hits at 2.5.
        let c = Primitive::from_shape(&SharedShape::cylinder(1.0, 0.5));
        let (t, n) = c
            .cast_local(&Ray::new(Vector::new(-3.0, 0.2, 0.0), Vector::X), 10.0)
            .expect("hit");
        assert!((t - 2.5).abs() < 1e-5 && (n - Vector::NEG_X).length() < 1e-5);
    }
}
