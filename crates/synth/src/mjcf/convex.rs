//! Convex pieces of one object primitive, in the object frame: MuJoCo collides convex geoms
//! only, so every [`PartGeom`] becomes one or more spheres, ellipsoids, cylinders, boxes and
//! capsules.
//!
//! - A plain shape maps to its MuJoCo geom; the torus segment (mug handle) becomes a chain of
//!   capsules along its centre circle, ended by two short cylinders whose flat faces lie on
//!   the clip plane.
//! - A clipped solid whose removed part lies inside another primitive of the same object (the
//!   bottle's shoulder) keeps its full shape; other clipped solids are cut exactly (cylinders,
//!   boxes) or approximated by a stack of covering cylinders (round shapes).
//! - A hollow cylinder (mug, cup) is a bottom disc, an optional lid and a wall of
//!   [`WALL_BOXES`] boxes whose outer faces are tangent to the outer cylinder.
//! - A spherical shell cut to a slab (bowl) is a foot disc, floor rings of boxes that fill the
//!   shell between the foot's top and the inner sphere, and latitude bands of boxes tangent to
//!   the outer sphere, counted so that no box face stands more than [`SHELL_TOLERANCE`]
//!   outside the outer sphere or leaves more than that to the inner one; the rim band is
//!   layered across the shell so that its tilted top faces rise at most [`RIM_RISE`] above the
//!   rim.

use std::f32::consts::{PI, TAU};

use glam::{Affine3A, Mat3A, Quat, Vec3};

use super::GeomKind;
use crate::objects::PartGeom;
use crate::shapes::{local_box, Shape, Solid};

/// Boxes around the axis of a hollow cylinder's wall.
pub(crate) const WALL_BOXES: usize = 24;
/// Largest distance a shell box's outer face stands outside the sphere it approximates, and
/// largest gap between a box's inner face and the inner sphere (metres).
pub(crate) const SHELL_TOLERANCE: f32 = 8e-4;
/// Slabs of the stack that approximates a clipped round shape.
const STACK_SLABS: usize = 12;
/// Longest arc of the handle chain's capsules (radians).
const CHAIN_STEP: f32 = 15.0 * PI / 180.0;
/// The floor rings start where the layer between foot and inner sphere is this thick.
const FLOOR_START: f32 = 3e-4;
/// Largest rise of a rim box's top face over the rim, per layer (metres).
pub(crate) const RIM_RISE: f32 = 1.2e-3;
/// Most boxes around the axis in one band.
const MAX_RING: usize = 128;
/// Shorter sizes than this are dropped (MuJoCo refuses sizes of zero).
const MIN_SIZE: f32 = 1e-6;

/// One convex geom in the object frame; `size` has MuJoCo's meaning for `kind`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Piece {
    pub kind: GeomKind,
    pub size: [f32; 3],
    pub object_from_geom: Affine3A,
}

fn piece(kind: GeomKind, size: [f32; 3], rot: Quat, pos: Vec3) -> Piece {
    Piece {
        kind,
        size,
        object_from_geom: Affine3A::from_rotation_translation(rot, pos),
    }
}

fn cylinder(radius: f32, z0: f32, z1: f32) -> Piece {
    piece(
        GeomKind::Cylinder,
        [radius, 0.5 * (z1 - z0), 0.0],
        Quat::IDENTITY,
        Vec3::new(0.0, 0.0, 0.5 * (z0 + z1)),
    )
}

/// A capsule or cylinder along the segment `a`-`b`.
fn segment(kind: GeomKind, radius: f32, a: Vec3, b: Vec3) -> Piece {
    let d = b - a;
    let rot = Quat::from_rotation_arc(Vec3::Z, d.normalize_or(Vec3::Z));
    piece(kind, [radius, 0.5 * d.length(), 0.0], rot, 0.5 * (a + b))
}

/// Whether `p` has a usable size (MuJoCo needs positive sizes).
fn usable(p: &Piece) -> bool {
    let n = match p.kind {
        GeomKind::Sphere => 1,
        GeomKind::Cylinder | GeomKind::Capsule => 2,
        GeomKind::Ellipsoid | GeomKind::Box => 3,
    };
    p.size[..n].iter().all(|&s| s > MIN_SIZE && s.is_finite())
}

/// The convex pieces of `geoms[index]` in the object frame; the other primitives of the object
/// decide whether a clipped-away part may be kept.
pub(crate) fn pieces(geoms: &[PartGeom], index: usize) -> Vec<Piece> {
    let Some(g) = geoms.get(index) else {
        return Vec::new();
    };
    let local = match (&g.inner, g.outer.clip_z) {
        (Some(inner), _) => hollow(&g.outer, inner),
        (None, None) => convex(&g.outer.shape),
        (None, Some((lo, hi))) => {
            if removed_part_covered(geoms, index) {
                convex(&g.outer.shape)
            } else {
                clipped(&g.outer.shape, lo, hi)
            }
        }
    };
    local
        .into_iter()
        .filter(usable)
        .map(|p| Piece {
            object_from_geom: g.object_from_local * p.object_from_geom,
            ..p
        })
        .collect()
}

/// The MuJoCo geom(s) of an unclipped shape in its local frame.
fn convex(shape: &Shape) -> Vec<Piece> {
    match *shape {
        Shape::Sphere { radius } => vec![piece(
            GeomKind::Sphere,
            [radius, 0.0, 0.0],
            Quat::IDENTITY,
            Vec3::ZERO,
        )],
        Shape::Ellipsoid { radii } => vec![piece(
            GeomKind::Ellipsoid,
            radii.to_array(),
            Quat::IDENTITY,
            Vec3::ZERO,
        )],
        Shape::Cylinder { radius, z0, z1 } => vec![cylinder(radius, z0, z1)],
        Shape::Cuboid { half } => vec![piece(
            GeomKind::Box,
            half.to_array(),
            Quat::IDENTITY,
            Vec3::ZERO,
        )],
        Shape::Capsule { radius, z0, z1 } => {
            let mid = Vec3::new(0.0, 0.0, 0.5 * (z0 + z1));
            if z1 - z0 > 2.0 * MIN_SIZE {
                vec![piece(
                    GeomKind::Capsule,
                    [radius, 0.5 * (z1 - z0), 0.0],
                    Quat::IDENTITY,
                    mid,
                )]
            } else {
                vec![piece(
                    GeomKind::Sphere,
                    [radius, 0.0, 0.0],
                    Quat::IDENTITY,
                    mid,
                )]
            }
        }
        Shape::TorusSegment {
            major,
            minor,
            x_min,
        } => torus_chain(major, minor, x_min),
    }
}

/// Torus around local z (ring `major`, tube `minor`) kept where `x >= x_min`: capsules whose
/// segment ends lie on the centre circle where a capsule stays inside `x >= x_min`, then at
/// each end a cylinder of the tube's radius from there to the circle's point on the clip plane
/// (its flat face closes the tube there, as the clip does).
fn torus_chain(major: f32, minor: f32, x_min: f32) -> Vec<Piece> {
    let ring = |a: f32| Vec3::new(major * a.cos(), major * a.sin(), 0.0);
    let a_cut = (x_min / major).clamp(-1.0, 1.0).acos();
    let a_end = ((x_min + minor) / major).clamp(-1.0, 1.0).acos();
    let mut v = Vec::new();
    if a_end > 1e-4 {
        let n = ((2.0 * a_end / CHAIN_STEP).ceil() as usize).clamp(8, 12);
        for k in 0..n {
            let a = -a_end + 2.0 * a_end * k as f32 / n as f32;
            let b = -a_end + 2.0 * a_end * (k + 1) as f32 / n as f32;
            v.push(segment(GeomKind::Capsule, minor, ring(a), ring(b)));
        }
    }
    if a_cut - a_end > 1e-4 {
        for s in [1.0, -1.0] {
            v.push(segment(
                GeomKind::Cylinder,
                minor,
                ring(s * a_end),
                ring(s * a_cut),
            ));
        }
    }
    v
}

/// Whether every sample of the part of `geoms[index]` that its clip removes lies inside
/// another primitive of the object (then the full shape changes nothing in the union).
fn removed_part_covered(geoms: &[PartGeom], index: usize) -> bool {
    let g = &geoms[index];
    let Some((lo, hi)) = g.outer.clip_z else {
        return true;
    };
    let others: Vec<(Affine3A, &PartGeom)> = geoms
        .iter()
        .enumerate()
        .filter(|&(i, _)| i != index)
        .map(|(_, o)| (o.object_from_local.inverse(), o))
        .collect();
    let b = local_box(&Solid::new(g.outer.shape));
    let n = 12;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let t = Vec3::new(i as f32, j as f32, k as f32) + 0.5;
                let p = b.min + (b.max - b.min) * t / n as f32;
                if !g.outer.shape.contains(p) || (p.z >= lo && p.z <= hi) {
                    continue;
                }
                let q = g.object_from_local.transform_point3(p);
                let inside = others.iter().any(|(from_object, o)| {
                    let r = from_object.transform_point3(q);
                    o.outer.contains(r) && !o.inner.is_some_and(|s| s.contains(r))
                });
                if !inside {
                    return false;
                }
            }
        }
    }
    true
}

/// A shape clipped to `lo <= z <= hi` whose removed part shows: cylinders and boxes are cut
/// exactly, round shapes become a stack of covering cylinders, a non-round ellipsoid keeps
/// its full shape, a torus segment keeps its chain when the slab holds its ring.
fn clipped(shape: &Shape, lo: f32, hi: f32) -> Vec<Piece> {
    match *shape {
        Shape::Cylinder { radius, z0, z1 } => {
            let (a, b) = (z0.max(lo), z1.min(hi));
            if b > a {
                vec![cylinder(radius, a, b)]
            } else {
                Vec::new()
            }
        }
        Shape::Cuboid { half } => {
            let (a, b) = ((-half.z).max(lo), half.z.min(hi));
            if b > a {
                vec![piece(
                    GeomKind::Box,
                    [half.x, half.y, 0.5 * (b - a)],
                    Quat::IDENTITY,
                    Vec3::new(0.0, 0.0, 0.5 * (a + b)),
                )]
            } else {
                Vec::new()
            }
        }
        Shape::Sphere { radius } => stack(
            |z| (radius * radius - z * z).max(0.0).sqrt(),
            (0.0, 0.0),
            (-radius).max(lo),
            radius.min(hi),
        ),
        Shape::Ellipsoid { radii } if radii.x == radii.y => stack(
            |z| radii.x * (1.0 - (z / radii.z).powi(2)).max(0.0).sqrt(),
            (0.0, 0.0),
            (-radii.z).max(lo),
            radii.z.min(hi),
        ),
        Shape::Ellipsoid { .. } => convex(shape),
        Shape::Capsule { radius, z0, z1 } => stack(
            |z| {
                let d = z - z.clamp(z0, z1);
                (radius * radius - d * d).max(0.0).sqrt()
            },
            (z0, z1),
            (z0 - radius).max(lo),
            (z1 + radius).min(hi),
        ),
        Shape::TorusSegment { minor, .. } => {
            if lo <= -minor && hi >= minor {
                convex(shape)
            } else {
                Vec::new()
            }
        }
    }
}

/// Cylinders over `STACK_SLABS` slabs of `[a, b]`, each as wide as the widest radius `rho`
/// of its slab (`rho` is unimodal with its widest part in `widest`).
fn stack(rho: impl Fn(f32) -> f32, widest: (f32, f32), a: f32, b: f32) -> Vec<Piece> {
    if b <= a {
        return Vec::new();
    }
    (0..STACK_SLABS)
        .map(|k| {
            let za = a + (b - a) * k as f32 / STACK_SLABS as f32;
            let zb = a + (b - a) * (k + 1) as f32 / STACK_SLABS as f32;
            let r = [za, zb, widest.0.clamp(za, zb), widest.1.clamp(za, zb)]
                .into_iter()
                .map(&rho)
                .fold(0.0f32, f32::max);
            cylinder(r, za, zb)
        })
        .collect()
}

/// A hollow primitive: coaxial cylinders and concentric spheres are decomposed; any other
/// pair keeps the outer solid filled.
fn hollow(outer: &Solid, inner: &Solid) -> Vec<Piece> {
    let slab = |s: &Solid, a: f32, b: f32| match s.clip_z {
        Some((lo, hi)) => (a.max(lo), b.min(hi)),
        None => (a, b),
    };
    match (outer.shape, inner.shape) {
        (
            Shape::Cylinder { radius, z0, z1 },
            Shape::Cylinder {
                radius: ri,
                z0: zi0,
                z1: zi1,
            },
        ) => {
            let (a, b) = slab(outer, z0, z1);
            let (ai, bi) = slab(inner, zi0, zi1);
            hollow_cylinder(radius, a, b, ri, ai, bi)
        }
        (Shape::Sphere { radius }, Shape::Sphere { radius: ri }) if inner.clip_z.is_none() => {
            let (zl, zh) = slab(outer, -radius, radius);
            shell(radius, ri, zl, zh).unwrap_or_else(|| filled(outer))
        }
        _ => filled(outer),
    }
}

fn filled(outer: &Solid) -> Vec<Piece> {
    match outer.clip_z {
        None => convex(&outer.shape),
        Some((lo, hi)) => clipped(&outer.shape, lo, hi),
    }
}

/// Cylinder `ro` over `[a, b]` minus the coaxial cylinder `ri` over `[ai, bi]`: solid discs
/// below and above the hole, and a wall of boxes around it, each box's outer face tangent to
/// the outer cylinder and `ro tan(pi / N)` wide on each side, so that neighbouring boxes meet
/// on the outer circle and overlap inside it.
fn hollow_cylinder(ro: f32, a: f32, b: f32, ri: f32, ai: f32, bi: f32) -> Vec<Piece> {
    if b <= a {
        return Vec::new();
    }
    let (ha, hb) = (ai.max(a), bi.min(b));
    if ri <= 0.0 || hb <= ha {
        return vec![cylinder(ro, a, b)];
    }
    let mut v = Vec::new();
    if ha > a {
        v.push(cylinder(ro, a, ha));
    }
    if hb < b {
        v.push(cylinder(ro, hb, b));
    }
    if ri < ro {
        let n = WALL_BOXES;
        let half = [0.5 * (ro - ri), ro * (PI / n as f32).tan(), 0.5 * (hb - ha)];
        for k in 0..n {
            let phi = TAU * k as f32 / n as f32;
            let rot = Quat::from_rotation_z(phi);
            let pos = rot * Vec3::new(0.5 * (ro + ri), 0.0, 0.5 * (ha + hb));
            v.push(piece(GeomKind::Box, half, rot, pos));
        }
    }
    v
}

/// Frame of a shell box at polar angle `theta` (from the downward axis) and longitude 0:
/// columns tangent along the parallel, along the meridian (towards the rim) and outward normal.
fn shell_frame(theta: f32) -> (Vec3, Vec3, Vec3) {
    let (s, c) = theta.sin_cos();
    (Vec3::Y, Vec3::new(c, 0.0, s), Vec3::new(s, 0.0, -c))
}

/// Extents of the points `r * dir(theta, delta)` over `theta` in `[ta, tb]`, `|delta| <= half`
/// and `r` from `radii(theta)`, in the frame of [`shell_frame`]`(tm)`: (min and max along the
/// meridian, largest along the parallel, min and max along the normal).
fn patch_extents(
    tm: f32,
    ta: f32,
    tb: f32,
    half: f32,
    radii: impl Fn(f32) -> [f32; 2],
) -> [f32; 5] {
    let (t, e, n) = shell_frame(tm);
    let mut out = [
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
    ];
    let k = 32;
    let mut visit = |theta: f32, delta: f32| {
        let (st, ct) = theta.sin_cos();
        let dir = Vec3::new(st * delta.cos(), st * delta.sin(), -ct);
        for r in radii(theta) {
            let p = dir * r;
            let (u, w, m) = (p.dot(e), p.dot(t).abs(), p.dot(n));
            out = [
                out[0].min(u),
                out[1].max(u),
                out[2].max(w),
                out[3].min(m),
                out[4].max(m),
            ];
        }
    };
    for i in 0..=k {
        let f = i as f32 / k as f32;
        for (theta, delta) in [
            (ta, half * f),
            (tb, half * f),
            (ta + (tb - ta) * f, 0.0),
            (ta + (tb - ta) * f, half),
        ] {
            visit(theta, delta);
        }
    }
    out
}

/// `M` boxes around the axis at polar angle `tm`, spanning `[u0, u1]` along the meridian,
/// `w` along the parallel and `[m0, m1]` along the normal, centred on the sphere's centre.
fn ring_of_boxes(tm: f32, m: usize, u: [f32; 2], w: f32, normal: [f32; 2]) -> Vec<Piece> {
    let (t, e, n) = shell_frame(tm);
    let frame = Mat3A::from_cols(t.into(), e.into(), n.into());
    let centre = n * 0.5 * (normal[0] + normal[1]) + e * 0.5 * (u[0] + u[1]);
    let half = [w, 0.5 * (u[1] - u[0]), 0.5 * (normal[1] - normal[0])];
    (0..m)
        .map(|k| {
            let spin = Quat::from_rotation_z(TAU * k as f32 / m as f32);
            let rot = (spin * Quat::from_mat3a(&frame)).normalize();
            piece(GeomKind::Box, half, rot, spin * centre)
        })
        .collect()
}

/// One latitude band `[ta, tb]` of the shell between spheres `ri < r`: the fewest boxes
/// around the axis whose outer faces stay within [`SHELL_TOLERANCE`] of the outer sphere and
/// whose inner faces leave at most that gap to the inner sphere. A band at a cut plane
/// (`cut_lo`, `cut_hi`: its z) has the outer edge of its boxes on that plane. A band at the
/// rim is split into layers across the shell: a box's top face is perpendicular to its outer
/// face, so it rises towards the inside, by at most [`RIM_RISE`] per layer.
fn band(
    r: f32,
    ri: f32,
    (ta, tb): (f32, f32),
    cut_lo: Option<f32>,
    cut_hi: Option<f32>,
) -> Option<Vec<Piece>> {
    let tm = 0.5 * (ta + tb);
    let (s, c) = tm.sin_cos();
    if s < 1e-3 {
        return None;
    }
    let layers = match cut_hi {
        Some(_) => ((r - ri) * c.max(0.0) / RIM_RISE).ceil().max(1.0) as usize,
        None => 1,
    };
    for m in 6..=MAX_RING {
        let [u_min, u_max, w, n_min, _] = patch_extents(tm, ta, tb, PI / m as f32, |_| [r, r]);
        // On a cut plane z0 the edge at normal distance n satisfies -n cos(tm) + u sin(tm) = z0.
        let edge = |z: f32, n: f32| (z + n * c) / s;
        let u0 = cut_lo.map_or(u_min, |z| edge(z, r));
        let u1 = cut_hi.map_or(u_max, |z| edge(z, r));
        let reach = u0.abs().max(u1.abs());
        let out = (r * r + reach * reach + w * w).sqrt() - r;
        let gap = (ri * ri + reach * reach + w * w).sqrt() - ri;
        if out > SHELL_TOLERANCE || gap > SHELL_TOLERANCE || n_min < ri || u1 <= u0 {
            continue;
        }
        let mut v = Vec::new();
        for l in 0..layers {
            let n0 = ri + (r - ri) * l as f32 / layers as f32;
            let n1 = ri + (r - ri) * (l + 1) as f32 / layers as f32;
            let top = cut_hi.map_or(u1, |z| edge(z, n1));
            v.extend(ring_of_boxes(tm, m, [u0, top], w, [n0, n1]));
        }
        return Some(v);
    }
    None
}

/// One ring of boxes over `[ta, tb]` between the foot's top (`z = -ri`) and the inner sphere,
/// their inner faces tangent to it, kept above the foot's bottom `zl` and inside the outer
/// sphere; `None` when no ring leaves a gap under [`SHELL_TOLERANCE`] to the inner sphere.
fn floor_ring(r: f32, ri: f32, zl: f32, (ta, tb): (f32, f32)) -> Option<Vec<Piece>> {
    let tm = 0.5 * (ta + tb);
    let (s, c) = tm.sin_cos();
    for m in 6..=MAX_RING {
        let [u0, u1, w, _, n_max] =
            patch_extents(tm, ta, tb, PI / m as f32, |theta| [ri, ri / theta.cos()]);
        let reach = u0.abs().max(u1.abs());
        let gap = (ri * ri + reach * reach + w * w).sqrt() - ri;
        if gap > SHELL_TOLERANCE {
            continue;
        }
        let above_foot = (u0 * s - zl) / c;
        let inside = (r * r - reach * reach - w * w).max(0.0).sqrt();
        let top = n_max.min(above_foot).min(inside);
        if top - ri < MIN_SIZE {
            return Some(Vec::new());
        }
        return Some(ring_of_boxes(tm, m, [u0, u1], w, [ri, top]));
    }
    None
}

/// The floor: rings between the foot's top and the inner sphere, from where that layer is
/// [`FLOOR_START`] thick out to the foot's edge (`rf`), the fewest boxes over 1 to 4 rings.
fn floor(r: f32, ri: f32, zl: f32, rf: f32) -> Vec<Piece> {
    let te = rf.atan2(ri);
    let ts = (ri / (ri + FLOOR_START)).acos().min(0.5 * te);
    let mut best: Option<Vec<Piece>> = None;
    for nf in 1..=4usize {
        let rings: Option<Vec<Vec<Piece>>> = (0..nf)
            .map(|j| {
                let a = ts + (te - ts) * j as f32 / nf as f32;
                let b = ts + (te - ts) * (j + 1) as f32 / nf as f32;
                floor_ring(r, ri, zl, (a, b))
            })
            .collect();
        let Some(rings) = rings else { continue };
        let boxes: Vec<Piece> = rings.into_iter().flatten().collect();
        if best.as_ref().is_none_or(|b| boxes.len() < b.len()) {
            best = Some(boxes);
        }
    }
    best.unwrap_or_default()
}

/// Sphere `r` cut to the slab `[zl, zh]` minus the concentric sphere `ri`: a foot disc where the
/// cut `zl` passes below the inner sphere, the floor rings above it, and latitude bands from
/// the foot (or the lower cut) to the rim: `nb` equal bands and a rim band, their widths
/// chosen for the fewest boxes. `None` for shells this does not cover (a lid above the inner
/// sphere, or no cut at the bottom).
fn shell(r: f32, ri: f32, zl: f32, zh: f32) -> Option<Vec<Piece>> {
    if !(ri > 0.0 && ri < r && zl > -r && zl < zh && zh <= ri) {
        return None;
    }
    let t0 = (-zl / r).clamp(-1.0, 1.0).acos();
    let t1 = (-zh / r).clamp(-1.0, 1.0).acos();
    let mut v = Vec::new();
    let rf = (r * r - zl * zl).max(0.0).sqrt();
    if zl < -ri {
        v.push(cylinder(rf, zl, -ri));
        v.extend(floor(r, ri, zl, rf));
    }
    let mut best: Option<Vec<Piece>> = None;
    for rim_deg in [2.0f32, 3.0, 4.0, 6.0, 8.0, 12.0, 90.0] {
        let tr = (t1 - rim_deg.to_radians()).max(t0);
        for nb in 0..=12usize {
            if (nb == 0) != (tr == t0) {
                continue;
            }
            let mut spans: Vec<(f32, f32)> = (0..nb)
                .map(|j| {
                    let a = t0 + (tr - t0) * j as f32 / nb as f32;
                    (a, t0 + (tr - t0) * (j + 1) as f32 / nb as f32)
                })
                .collect();
            spans.push((tr, t1));
            let last = spans.len() - 1;
            let bands: Option<Vec<Vec<Piece>>> = spans
                .iter()
                .enumerate()
                .map(|(j, &span)| {
                    band(
                        r,
                        ri,
                        span,
                        (j == 0).then_some(zl),
                        (j == last).then_some(zh),
                    )
                })
                .collect();
            let Some(bands) = bands else { continue };
            let boxes: Vec<Piece> = bands.into_iter().flatten().collect();
            if best.as_ref().is_none_or(|b| boxes.len() < b.len()) {
                best = Some(boxes);
            }
        }
    }
    v.extend(best?);
    Some(v)
}
