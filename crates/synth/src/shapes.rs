//! Analytic primitives with exact ray intersection (ray tracing as in Whitted 1980 and
//! Pharr, Jakob, Humphreys, "Physically Based Rendering", ch. 3).
//!
//! Every convex shape gives the parametric interval `[t0, t1]` of a ray inside it, with the
//! outward normals at both ends; a [`Solid`] clips a shape by a slab in local z, and a
//! [`Primitive`] is a solid minus an optional inner solid (hollow cups, bowls), evaluated as
//! interval differences (constructive solid geometry on ray intervals, Roth 1982). The torus
//! segment (mug handles) is found by sphere tracing its exact signed distance (Hart 1996) to
//! 1e-6 m.
//!
//! All coordinates are local to the primitive; local frames are rigid, so ray parameters `t`
//! are the same in local and world coordinates.

use glam::{Affine3A, Mat3A, Vec3, Vec3A};

use clipgrasp_core::Aabb;

/// Shapes in their local frame. Rotationally symmetric shapes have their axis along local +Z.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Sphere centred at the origin.
    Sphere { radius: f32 },
    /// Axis-aligned ellipsoid centred at the origin.
    Ellipsoid { radii: Vec3 },
    /// Capped cylinder around the z axis, `z0 <= z <= z1`.
    Cylinder { radius: f32, z0: f32, z1: f32 },
    /// Box centred at the origin with half extents `half`.
    Cuboid { half: Vec3 },
    /// Capsule: all points within `radius` of the segment `(0,0,z0)-(0,0,z1)`.
    Capsule { radius: f32, z0: f32, z1: f32 },
    /// Torus around the z axis (ring radius `major`, tube radius `minor`), keeping `x >= x_min`.
    TorusSegment { major: f32, minor: f32, x_min: f32 },
}

impl Shape {
    /// Whether the local point `p` lies in the shape (boundary included).
    pub fn contains(&self, p: Vec3) -> bool {
        match *self {
            Shape::Sphere { radius } => p.length_squared() <= radius * radius,
            Shape::Ellipsoid { radii } => (p / radii).length_squared() <= 1.0,
            Shape::Cylinder { radius, z0, z1 } => {
                p.z >= z0 && p.z <= z1 && p.x * p.x + p.y * p.y <= radius * radius
            }
            Shape::Cuboid { half } => p.abs().cmple(half).all(),
            Shape::Capsule { radius, z0, z1 } => {
                (p - Vec3::new(0.0, 0.0, p.z.clamp(z0, z1))).length_squared() <= radius * radius
            }
            Shape::TorusSegment {
                major,
                minor,
                x_min,
            } => {
                let q = (p.x * p.x + p.y * p.y).sqrt() - major;
                p.x >= x_min && q * q + p.z * p.z <= minor * minor
            }
        }
    }
}

/// A shape clipped to the slab `clip_z.0 <= z <= clip_z.1` (local z) when given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Solid {
    pub shape: Shape,
    pub clip_z: Option<(f32, f32)>,
}

impl Solid {
    pub fn new(shape: Shape) -> Self {
        Self {
            shape,
            clip_z: None,
        }
    }

    pub fn clipped(shape: Shape, z_lo: f32, z_hi: f32) -> Self {
        Self {
            shape,
            clip_z: Some((z_lo, z_hi)),
        }
    }

    /// Whether the local point `p` lies in the clipped shape (boundary included).
    pub fn contains(&self, p: Vec3) -> bool {
        self.shape.contains(p) && self.clip_z.is_none_or(|(lo, hi)| p.z >= lo && p.z <= hi)
    }
}

/// Entry and exit of a ray through a convex solid, with outward normals.
#[derive(Clone, Copy, Debug)]
struct Span {
    t0: f32,
    n0: Vec3A,
    t1: f32,
    n1: Vec3A,
}

const FULL: Span = Span {
    t0: f32::NEG_INFINITY,
    n0: Vec3A::ZERO,
    t1: f32::INFINITY,
    n1: Vec3A::ZERO,
};

fn intersect_spans(a: Span, b: Span) -> Option<Span> {
    let (t0, n0) = if a.t0 >= b.t0 {
        (a.t0, a.n0)
    } else {
        (b.t0, b.n0)
    };
    let (t1, n1) = if a.t1 <= b.t1 {
        (a.t1, a.n1)
    } else {
        (b.t1, b.n1)
    };
    (t0 < t1).then_some(Span { t0, n0, t1, n1 })
}

/// Slab `lo <= p[axis] <= hi`.
fn slab(o: f32, d: f32, lo: f32, hi: f32, axis: Vec3A) -> Option<Span> {
    if d.abs() < 1e-12 {
        return (o >= lo && o <= hi).then_some(FULL);
    }
    let ta = (lo - o) / d;
    let tb = (hi - o) / d;
    if ta < tb {
        Some(Span {
            t0: ta,
            n0: -axis,
            t1: tb,
            n1: axis,
        })
    } else {
        Some(Span {
            t0: tb,
            n0: axis,
            t1: ta,
            n1: -axis,
        })
    }
}

fn sphere_span(o: Vec3A, d: Vec3A, centre: Vec3A, r: f32) -> Option<Span> {
    // Closest approach form (numerically stable for small spheres far away); `d` is unit.
    let oc = o - centre;
    let tc = -oc.dot(d);
    let q = oc + d * tc;
    let disc = r * r - q.length_squared();
    if disc <= 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let (t0, t1) = (tc - s, tc + s);
    Some(Span {
        t0,
        n0: ((o + d * t0) - centre).normalize(),
        t1,
        n1: ((o + d * t1) - centre).normalize(),
    })
}

fn infinite_cylinder_span(o: Vec3A, d: Vec3A, r: f32) -> Option<Span> {
    let a = d.x * d.x + d.y * d.y;
    if a < 1e-12 {
        return (o.x * o.x + o.y * o.y <= r * r).then_some(FULL);
    }
    let tc = -(o.x * d.x + o.y * d.y) / a;
    let qx = o.x + tc * d.x;
    let qy = o.y + tc * d.y;
    let disc = (r * r - qx * qx - qy * qy) / a;
    if disc <= 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let (t0, t1) = (tc - s, tc + s);
    let radial = |t: f32| {
        let p = o + d * t;
        Vec3A::new(p.x, p.y, 0.0).normalize_or_zero()
    };
    Some(Span {
        t0,
        n0: radial(t0),
        t1,
        n1: radial(t1),
    })
}

fn convex_span(shape: &Shape, o: Vec3A, d: Vec3A) -> Option<Span> {
    match *shape {
        Shape::Sphere { radius } => sphere_span(o, d, Vec3A::ZERO, radius),
        Shape::Ellipsoid { radii } => {
            let inv = Vec3A::from(radii).recip();
            let os = o * inv;
            let ds = d * inv;
            let a = ds.length_squared();
            let tc = -os.dot(ds) / a;
            let q = os + ds * tc;
            let disc = (1.0 - q.length_squared()) / a;
            if disc <= 0.0 {
                return None;
            }
            let s = disc.sqrt();
            let (t0, t1) = (tc - s, tc + s);
            let grad = |t: f32| ((o + d * t) * inv * inv).normalize();
            Some(Span {
                t0,
                n0: grad(t0),
                t1,
                n1: grad(t1),
            })
        }
        Shape::Cylinder { radius, z0, z1 } => intersect_spans(
            infinite_cylinder_span(o, d, radius)?,
            slab(o.z, d.z, z0, z1, Vec3A::Z)?,
        ),
        Shape::Cuboid { half } => {
            let x = slab(o.x, d.x, -half.x, half.x, Vec3A::X)?;
            let y = slab(o.y, d.y, -half.y, half.y, Vec3A::Y)?;
            let z = slab(o.z, d.z, -half.z, half.z, Vec3A::Z)?;
            intersect_spans(intersect_spans(x, y)?, z)
        }
        Shape::Capsule { radius, z0, z1 } => {
            // A capsule is convex: the ray's interval through it is the hull of its intervals
            // through the three pieces.
            let pieces = [
                infinite_cylinder_span(o, d, radius)
                    .and_then(|c| intersect_spans(c, slab(o.z, d.z, z0, z1, Vec3A::Z)?)),
                sphere_span(o, d, Vec3A::new(0.0, 0.0, z0), radius),
                sphere_span(o, d, Vec3A::new(0.0, 0.0, z1), radius),
            ];
            let mut out: Option<Span> = None;
            for s in pieces.into_iter().flatten() {
                out = Some(match out {
                    None => s,
                    Some(acc) => {
                        let (t0, n0) = if s.t0 < acc.t0 {
                            (s.t0, s.n0)
                        } else {
                            (acc.t0, acc.n0)
                        };
                        let (t1, n1) = if s.t1 > acc.t1 {
                            (s.t1, s.n1)
                        } else {
                            (acc.t1, acc.n1)
                        };
                        Span { t0, n0, t1, n1 }
                    }
                });
            }
            out
        }
        Shape::TorusSegment { .. } => None,
    }
}

fn solid_span(solid: &Solid, o: Vec3A, d: Vec3A) -> Option<Span> {
    let s = convex_span(&solid.shape, o, d)?;
    match solid.clip_z {
        None => Some(s),
        Some((lo, hi)) => intersect_spans(s, slab(o.z, d.z, lo, hi, Vec3A::Z)?),
    }
}

/// Signed distance to the clipped torus (a lower bound outside, exact on the surface).
fn torus_sdf(p: Vec3A, major: f32, minor: f32, x_min: f32) -> (f32, bool) {
    let q = (p.x * p.x + p.y * p.y).sqrt() - major;
    let d_torus = (q * q + p.z * p.z).sqrt() - minor;
    let d_clip = x_min - p.x;
    if d_torus >= d_clip {
        (d_torus, true)
    } else {
        (d_clip, false)
    }
}

fn torus_normal(p: Vec3A, major: f32, on_torus: bool) -> Vec3A {
    if !on_torus {
        return -Vec3A::X;
    }
    let ring = Vec3A::new(p.x, p.y, 0.0).normalize_or_zero() * major;
    (p - ring).normalize_or_zero()
}

/// Sphere tracing of the torus segment within its bounding box, starting at `t_lo`.
fn torus_hit(
    major: f32,
    minor: f32,
    x_min: f32,
    o: Vec3A,
    d: Vec3A,
    t_lo: f32,
    t_hi: f32,
) -> Option<(f32, Vec3A)> {
    let bound = local_box(&Solid::new(Shape::TorusSegment {
        major,
        minor,
        x_min,
    }))
    .expanded(1e-4);
    let ray = clipgrasp_core::Ray {
        origin: o.into(),
        dir: d.into(),
    };
    let (b0, b1) = bound.intersect(&ray)?;
    let mut t = b0.max(t_lo);
    let t_end = b1.min(t_hi);
    for _ in 0..256 {
        if t > t_end {
            return None;
        }
        let p = o + d * t;
        let (dist, on_torus) = torus_sdf(p, major, minor, x_min);
        if dist < 1e-6 {
            // Only an entry counts (the ray starts outside: shadow rays are offset outward).
            return Some((t, torus_normal(p, major, on_torus)));
        }
        t += dist;
    }
    None
}

/// A solid with an optional inner solid removed, placed by `world_from_local` (rigid).
#[derive(Clone, Copy, Debug)]
pub struct Primitive {
    pub outer: Solid,
    pub inner: Option<Solid>,
    pub local_from_world: Affine3A,
    pub world_from_local_rot: Mat3A,
}

impl Primitive {
    pub fn new(outer: Solid, inner: Option<Solid>, world_from_local: Affine3A) -> Self {
        Self {
            outer,
            inner,
            local_from_world: world_from_local.inverse(),
            world_from_local_rot: world_from_local.matrix3,
        }
    }

    /// First entry of the ray into the primitive with `t_lo < t < t_hi`: `t` and the world
    /// normal pointing out of the material.
    pub fn hit(
        &self,
        o_world: Vec3A,
        d_world: Vec3A,
        t_lo: f32,
        t_hi: f32,
    ) -> Option<(f32, Vec3A)> {
        let o = self.local_from_world.transform_point3a(o_world);
        let d = self.local_from_world.matrix3 * d_world;
        let (t, n) = self.hit_local(o, d, t_lo, t_hi)?;
        Some((t, (self.world_from_local_rot * n).normalize_or_zero()))
    }

    fn hit_local(&self, o: Vec3A, d: Vec3A, t_lo: f32, t_hi: f32) -> Option<(f32, Vec3A)> {
        if let Shape::TorusSegment {
            major,
            minor,
            x_min,
        } = self.outer.shape
        {
            return torus_hit(major, minor, x_min, o, d, t_lo, t_hi);
        }
        let a = solid_span(&self.outer, o, d)?;
        let take = |t: f32, n: Vec3A| (t > t_lo && t < t_hi).then_some((t, n));
        let b = match self.inner.as_ref().and_then(|s| solid_span(s, o, d)) {
            None => return take(a.t0, a.n0),
            Some(b) => b,
        };
        // A \ B = [a0, min(a1, b0)] U [max(a0, b1), a1].
        if a.t0 < b.t0 && a.t0 < a.t1.min(b.t0) {
            if let Some(h) = take(a.t0, a.n0) {
                return Some(h);
            }
        }
        if b.t1 < a.t1 {
            let (t, n) = if a.t0 > b.t1 {
                (a.t0, a.n0)
            } else {
                (b.t1, -b.n1)
            };
            return take(t, n);
        }
        None
    }
}

/// Axis-aligned box of a solid in its local frame.
pub fn local_box(solid: &Solid) -> Aabb {
    let b = match solid.shape {
        Shape::Sphere { radius } => Aabb::cube(radius),
        Shape::Ellipsoid { radii } => Aabb::new(-radii, radii),
        Shape::Cylinder { radius, z0, z1 } => Aabb::new(
            Vec3::new(-radius, -radius, z0),
            Vec3::new(radius, radius, z1),
        ),
        Shape::Cuboid { half } => Aabb::new(-half, half),
        Shape::Capsule { radius, z0, z1 } => Aabb::new(
            Vec3::new(-radius, -radius, z0 - radius),
            Vec3::new(radius, radius, z1 + radius),
        ),
        Shape::TorusSegment {
            major,
            minor,
            x_min,
        } => {
            let e = major + minor;
            Aabb::new(Vec3::new(x_min.max(-e), -e, -minor), Vec3::new(e, e, minor))
        }
    };
    match solid.clip_z {
        None => b,
        Some((lo, hi)) => Aabb::new(
            Vec3::new(b.min.x, b.min.y, b.min.z.max(lo)),
            Vec3::new(b.max.x, b.max.y, b.max.z.min(hi)),
        ),
    }
}

fn corners_box(b: &Aabb, m: &Affine3A) -> Aabb {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for k in 0..8 {
        let c = Vec3::new(
            if k & 1 == 0 { b.min.x } else { b.max.x },
            if k & 2 == 0 { b.min.y } else { b.max.y },
            if k & 4 == 0 { b.min.z } else { b.max.z },
        );
        let p = m.transform_point3(c);
        lo = lo.min(p);
        hi = hi.max(p);
    }
    Aabb::new(lo, hi)
}

/// Largest distance from the local z axis over the clipped solid, for shapes symmetric about
/// local z; `None` for the others.
fn axial_radius(solid: &Solid) -> Option<f32> {
    let (lo, hi) = solid.clip_z.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
    match solid.shape {
        Shape::Sphere { radius } => {
            let zmin = if lo <= 0.0 && hi >= 0.0 {
                0.0
            } else {
                lo.abs().min(hi.abs())
            };
            Some((radius * radius - zmin * zmin).max(0.0).sqrt())
        }
        Shape::Cylinder { radius, .. } | Shape::Capsule { radius, .. } => Some(radius),
        Shape::Ellipsoid { radii } if radii.x == radii.y => Some(radii.x),
        _ => None,
    }
}

/// Conservative, tight axis-aligned box of a solid placed by `outer_from_local` (rigid).
pub fn placed_box(solid: &Solid, outer_from_local: &Affine3A) -> Aabb {
    let local = local_box(solid);
    let corners = corners_box(&local, outer_from_local);
    let r = outer_from_local.matrix3;
    let axis = Vec3::from(r.z_axis);
    let exact = if axis.z.abs() > 1.0 - 1e-6 {
        // Local z maps to world ±z: symmetric shapes have a round footprint.
        axial_radius(solid).map(|rad| {
            let c = Vec3::from(outer_from_local.translation);
            let e = Vec3::new(rad, rad, 0.0);
            Aabb::new(
                Vec3::new(c.x, c.y, corners.min.z) - e,
                Vec3::new(c.x, c.y, corners.max.z) + e,
            )
        })
    } else {
        None
    };
    let exact = exact.or_else(|| match solid.shape {
        Shape::Ellipsoid { radii } => {
            // Half extent along world axis i: sqrt(sum_j (R_ij r_j)^2).
            let c = Vec3::from(outer_from_local.translation);
            let rows = r.transpose();
            let rr = Vec3A::from(radii);
            let e = Vec3::new(
                (rows.x_axis * rr).length(),
                (rows.y_axis * rr).length(),
                (rows.z_axis * rr).length(),
            );
            Some(Aabb::new(c - e, c + e))
        }
        Shape::TorusSegment {
            major,
            minor,
            x_min,
        } => {
            // The torus is the union of tube balls along its ring: box of the ring arc that can
            // reach x >= x_min, grown by the tube radius.
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            let n = 512;
            for k in 0..n {
                let a = std::f32::consts::TAU * k as f32 / n as f32;
                let p = Vec3::new(major * a.cos(), major * a.sin(), 0.0);
                if p.x < x_min - minor {
                    continue;
                }
                let w = outer_from_local.transform_point3(p);
                lo = lo.min(w);
                hi = hi.max(w);
            }
            // Chord sagitta of the sampling, plus the tube.
            let pad = minor + major * (1.0 - (std::f32::consts::PI / n as f32).cos()) + 1e-6;
            Some(Aabb::new(lo - Vec3::splat(pad), hi + Vec3::splat(pad)))
        }
        _ => None,
    });
    match exact {
        Some(e) => {
            let i = e.intersection(&corners);
            if i.is_empty() {
                corners
            } else {
                i
            }
        }
        None => corners,
    }
}

/// Union of two boxes.
pub fn union(a: &Aabb, b: &Aabb) -> Aabb {
    Aabb::new(a.min.min(b.min), a.max.max(b.max))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prim(outer: Solid, inner: Option<Solid>) -> Primitive {
        Primitive::new(outer, inner, Affine3A::IDENTITY)
    }

    #[test]
    fn sphere_hit_hand_computed() {
        let p = prim(Solid::new(Shape::Sphere { radius: 0.5 }), None);
        let (t, n) = p
            .hit(Vec3A::new(0.0, 0.0, 3.0), -Vec3A::Z, 0.0, 10.0)
            .expect("hits");
        assert!((t - 2.5).abs() < 1e-6);
        assert!((n - Vec3A::Z).length() < 1e-6);
        assert!(p
            .hit(Vec3A::new(0.6, 0.0, 3.0), -Vec3A::Z, 0.0, 10.0)
            .is_none());
    }

    #[test]
    fn hollow_cylinder_shows_inner_floor() {
        // Cup: radius 0.04, height 0.1, wall 0.005, floor 0.01 thick.
        let outer = Solid::new(Shape::Cylinder {
            radius: 0.04,
            z0: 0.0,
            z1: 0.1,
        });
        let inner = Solid::new(Shape::Cylinder {
            radius: 0.035,
            z0: 0.01,
            z1: 0.2,
        });
        let p = prim(outer, Some(inner));
        // Straight down through the opening: lands on the floor at z = 0.01.
        let (t, n) = p
            .hit(Vec3A::new(0.0, 0.0, 1.0), -Vec3A::Z, 0.0, 10.0)
            .expect("floor");
        assert!((t - 0.99).abs() < 1e-5, "{t}");
        assert!((n - Vec3A::Z).length() < 1e-5);
        // Down onto the rim at r = 0.0375: top face z = 0.1.
        let (t, _) = p
            .hit(Vec3A::new(0.0375, 0.0, 1.0), -Vec3A::Z, 0.0, 10.0)
            .expect("rim");
        assert!((t - 0.9).abs() < 1e-5);
        // From the side: outer wall at x = 0.04.
        let (t, n) = p
            .hit(Vec3A::new(1.0, 0.0, 0.05), -Vec3A::X, 0.0, 10.0)
            .expect("wall");
        assert!((t - 0.96).abs() < 1e-5);
        assert!((n - Vec3A::X).length() < 1e-5);
    }

    #[test]
    fn torus_segment_hit_and_box() {
        let s = Solid::new(Shape::TorusSegment {
            major: 0.03,
            minor: 0.01,
            x_min: 0.0,
        });
        let p = prim(s, None);
        // Down onto the tube top at x = 0.03: z = 0.01.
        let (t, n) = p
            .hit(Vec3A::new(0.03, 0.0, 1.0), -Vec3A::Z, 0.0, 10.0)
            .expect("tube");
        assert!((t - 0.99).abs() < 1e-5, "{t}");
        assert!((n - Vec3A::Z).length() < 1e-3);
        // The clipped half (x < 0) is empty.
        assert!(p
            .hit(Vec3A::new(-0.03, 0.0, 1.0), -Vec3A::Z, 0.0, 10.0)
            .is_none());
        let b = placed_box(&s, &Affine3A::IDENTITY);
        assert!((b.max.x - 0.04).abs() < 1e-5 && (b.max.y - 0.04).abs() < 1e-5);
        assert!(b.min.x >= -0.0101 && b.min.z >= -0.0101);
    }

    #[test]
    fn yawed_cylinder_box_is_tight() {
        let s = Solid::new(Shape::Cylinder {
            radius: 0.05,
            z0: 0.0,
            z1: 0.1,
        });
        let m = Affine3A::from_rotation_translation(
            glam::Quat::from_rotation_z(0.7),
            Vec3::new(0.2, -0.1, 0.0),
        );
        let b = placed_box(&s, &m);
        assert!(
            (b.min - Vec3::new(0.15, -0.15, 0.0)).length() < 1e-5,
            "{b:?}"
        );
        assert!(
            (b.max - Vec3::new(0.25, -0.05, 0.1)).length() < 1e-5,
            "{b:?}"
        );
    }

    #[test]
    fn rotated_ellipsoid_box_contains_surface_and_touches_it() {
        let s = Solid::new(Shape::Ellipsoid {
            radii: Vec3::new(0.05, 0.02, 0.01),
        });
        let m = Affine3A::from_rotation_translation(
            glam::Quat::from_euler(glam::EulerRot::XYZ, 0.3, 0.5, 1.1),
            Vec3::ZERO,
        );
        let b = placed_box(&s, &m);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for i in 0..200 {
            for j in 0..100 {
                let th = std::f32::consts::TAU * i as f32 / 200.0;
                let ph = std::f32::consts::PI * j as f32 / 99.0;
                let p = Vec3::new(
                    0.05 * ph.sin() * th.cos(),
                    0.02 * ph.sin() * th.sin(),
                    0.01 * ph.cos(),
                );
                let w = m.transform_point3(p);
                assert!(b.expanded(1e-6).contains(w));
                hi = hi.max(w);
            }
        }
        assert!((hi - b.max).abs().max_element() < 5e-4);
    }

    #[test]
    fn point_containment_hand_computed() {
        let cup = Solid::new(Shape::Cylinder {
            radius: 0.04,
            z0: 0.0,
            z1: 0.1,
        });
        assert!(cup.contains(Vec3::new(0.039, 0.0, 0.05)));
        assert!(!cup.contains(Vec3::new(0.03, 0.03, 0.05)));
        assert!(!cup.contains(Vec3::new(0.0, 0.0, 0.101)));
        let dome = Solid::clipped(Shape::Sphere { radius: 0.05 }, 0.0, 1.0);
        assert!(dome.contains(Vec3::new(0.0, 0.0, 0.049)));
        assert!(!dome.contains(Vec3::new(0.0, 0.0, -0.001)));
        let caps = Shape::Capsule {
            radius: 0.01,
            z0: 0.0,
            z1: 0.1,
        };
        assert!(caps.contains(Vec3::new(0.0, 0.0, 0.109)));
        assert!(!caps.contains(Vec3::new(0.008, 0.0, 0.108)));
        let ring = Shape::TorusSegment {
            major: 0.03,
            minor: 0.01,
            x_min: 0.0,
        };
        assert!(ring.contains(Vec3::new(0.0, 0.035, 0.0)));
        assert!(!ring.contains(Vec3::new(-0.001, 0.03, 0.0)));
        assert!(!ring.contains(Vec3::new(0.0, 0.0, 0.0)));
        let b = Shape::Cuboid {
            half: Vec3::new(0.1, 0.2, 0.3),
        };
        assert!(b.contains(Vec3::new(-0.1, 0.2, 0.0)) && !b.contains(Vec3::new(0.0, 0.0, 0.31)));
    }

    #[test]
    fn capsule_and_box() {
        let p = prim(
            Solid::new(Shape::Capsule {
                radius: 0.01,
                z0: 0.0,
                z1: 0.1,
            }),
            None,
        );
        let (t, _) = p
            .hit(Vec3A::new(0.0, 0.0, 1.0), -Vec3A::Z, 0.0, 10.0)
            .expect("cap");
        assert!((t - 0.89).abs() < 1e-5);
        let b = prim(
            Solid::new(Shape::Cuboid {
                half: Vec3::new(0.1, 0.2, 0.3),
            }),
            None,
        );
        let (t, n) = b
            .hit(Vec3A::new(0.0, 1.0, 0.0), -Vec3A::Y, 0.0, 10.0)
            .expect("face");
        assert!((t - 0.8).abs() < 1e-6 && (n - Vec3A::Y).length() < 1e-6);
    }
}
