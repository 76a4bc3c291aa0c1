//! Checks of the physical decomposition against hand-computed geoms, analytic volumes and
//! the modelled surfaces, and of the MJCF text.

use std::f32::consts::{FRAC_PI_2, PI, TAU};

use glam::{Affine3A, Mat4, Vec3};

use super::*;
use crate::gt::LightGt;
use crate::objects::{build, PartGeom};
use crate::palette::Colour;
use crate::scene::{generate, SynthConfig};
use crate::shapes::{Shape, Solid};

fn light() -> LightGt {
    LightGt {
        direction_to_light: Vec3::new(0.3, 0.2, 0.9).normalize(),
        ambient: 0.35,
        intensity: 1.0,
        specular: 0.15,
        shininess: 40.0,
        background: [1.0; 3],
    }
}

fn placed(class: ClassKind, geoms: Vec<PartGeom>, at: Vec3) -> Placement {
    Placement {
        class,
        colour: Colour::Red,
        accent: Some(Colour::Blue),
        world_from_object: Mat4::from_translation(at),
        geoms,
    }
}

/// One object of `class` (size drawn from `seed`) at the origin, and its physical body.
fn object(class: ClassKind, seed: u64) -> (Vec<PartGeom>, PhysBody) {
    let geoms = build(class, &mut Rng::new(seed));
    let scene = Scene::from_placements(0, &[placed(class, geoms.clone(), Vec3::ZERO)], light());
    let body = physical_scene(&scene).bodies.remove(0);
    (geoms, body)
}

/// The eight corners of a box geom, in the body frame.
fn corners(w: &PhysGeom) -> impl Iterator<Item = Vec3> + '_ {
    let m = w.body_from_geom();
    (0..8).map(move |k| {
        let s = Vec3::new(
            if k & 1 == 0 { -1.0 } else { 1.0 },
            if k & 2 == 0 { -1.0 } else { 1.0 },
            if k & 4 == 0 { -1.0 } else { 1.0 },
        );
        m.transform_point3(s * Vec3::from(w.size))
    })
}

fn close(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
    (Vec3::from(a) - Vec3::from(b)).abs().max_element() <= tol
}

/// Signed distance to a geom from a point in its frame (negative inside; the ellipsoid's is
/// the usual first-order bound, exact on its surface).
fn sdf(g: &PhysGeom, q: Vec3) -> f32 {
    let [a, b, c] = g.size;
    match g.kind {
        GeomKind::Sphere => q.length() - a,
        GeomKind::Ellipsoid => {
            let r = Vec3::new(a, b, c);
            let k0 = (q / r).length();
            let k1 = (q / (r * r)).length();
            k0 * (k0 - 1.0) / k1
        }
        GeomKind::Cylinder => {
            let d = glam::Vec2::new(q.truncate().length() - a, q.z.abs() - b);
            d.max(glam::Vec2::ZERO).length() + d.max_element().min(0.0)
        }
        GeomKind::Box => {
            let d = q.abs() - Vec3::new(a, b, c);
            d.max(Vec3::ZERO).length() + d.max_element().min(0.0)
        }
        GeomKind::Capsule => (q - Vec3::new(0.0, 0.0, q.z.clamp(-b, b))).length() - a,
    }
}

/// The union of a body's geoms, each with its frame and box, for fast queries.
struct Union(Vec<(PhysGeom, Affine3A, Vec3, Vec3)>);

impl Union {
    fn new(geoms: &[PhysGeom]) -> Self {
        Self(
            geoms
                .iter()
                .map(|g| {
                    let (lo, hi) = g.body_box();
                    (g.clone(), g.body_from_geom().inverse(), lo, hi)
                })
                .collect(),
        )
    }

    fn sdf(&self, p: Vec3) -> f32 {
        let mut best = f32::INFINITY;
        for (g, m, lo, hi) in &self.0 {
            // Distance to the geom's box bounds the distance to the geom from below.
            if (*lo - p).max(p - *hi).max(Vec3::ZERO).length() < best {
                best = best.min(sdf(g, m.transform_point3(p)));
            }
        }
        best
    }

    fn contains(&self, p: Vec3) -> bool {
        self.0.iter().any(|(g, m, lo, hi)| {
            p.cmpge(*lo).all() && p.cmple(*hi).all() && g.contains_local(m.transform_point3(p))
        })
    }

    fn bounds(&self) -> (Vec3, Vec3) {
        self.0.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(a, b), (_, _, lo, hi)| (a.min(*lo), b.max(*hi)),
        )
    }
}

/// Largest distance from the union of the geoms over the points (0 when all are inside).
fn worst_gap(geoms: &[PhysGeom], points: impl IntoIterator<Item = Vec3>) -> f32 {
    let u = Union::new(geoms);
    points
        .into_iter()
        .map(|p| u.sdf(p).max(0.0))
        .fold(0.0, f32::max)
}

/// Volume of the union of the geoms from jittered samples over their joint box.
fn union_volume(geoms: &[PhysGeom]) -> f32 {
    let u = Union::new(geoms);
    let (lo, hi) = u.bounds();
    let n = 72;
    let mut rng = Rng::new(17);
    let mut hits = 0u32;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let t = Vec3::new(
                    i as f32 + rng.f32(),
                    j as f32 + rng.f32(),
                    k as f32 + rng.f32(),
                ) / n as f32;
                hits += u32::from(u.contains(lo + (hi - lo) * t));
            }
        }
    }
    (hi - lo).x * (hi - lo).y * (hi - lo).z * hits as f32 / (n * n * n) as f32
}

fn cylinders(g: &PartGeom) -> ((f32, f32, f32), (f32, f32, f32)) {
    match (g.outer.shape, g.inner.map(|s| s.shape)) {
        (
            Shape::Cylinder { radius, z0, z1 },
            Some(Shape::Cylinder {
                radius: ri,
                z0: zi0,
                z1: zi1,
            }),
        ) => ((radius, z0, z1), (ri, zi0, zi1)),
        other => panic!("not a hollow cylinder: {other:?}"),
    }
}

/// (R, Ri, zl, zh, centre z) of a bowl.
fn bowl_shell(g: &PartGeom) -> (f32, f32, f32, f32, f32) {
    match (g.outer.shape, g.outer.clip_z, g.inner.map(|s| s.shape)) {
        (Shape::Sphere { radius }, Some((zl, zh)), Some(Shape::Sphere { radius: ri })) => {
            (radius, ri, zl, zh, g.object_from_local.translation.z)
        }
        other => panic!("not a shell: {other:?}"),
    }
}

fn bowl_volume(r: f32, ri: f32, zl: f32, zh: f32) -> f32 {
    let cap = |r: f32, a: f32, b: f32| {
        let f = |z: f32| r * r * z - z * z * z / 3.0;
        PI * (f(b) - f(a))
    };
    cap(r, zl, zh) - cap(ri, zl.max(-ri), zh.min(ri))
}

fn part_geoms(body: &PhysBody, part: &str) -> Vec<PhysGeom> {
    let tag = format!("{}_{part}_", body.name);
    body.geoms
        .iter()
        .filter(|g| g.name.starts_with(&tag))
        .cloned()
        .collect()
}

#[test]
fn ball_is_one_sphere_at_its_centre() {
    let ball = PartGeom {
        part: 0,
        outer: Solid::new(Shape::Sphere { radius: 0.04 }),
        inner: None,
        object_from_local: Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.04)),
    };
    let pl = placed(ClassKind::Ball, vec![ball], Vec3::new(0.1, 0.2, 0.0));
    let scene = Scene::from_placements(5, &[pl], light());
    let phys = physical_scene(&scene);
    assert_eq!(phys.seed, 5);
    assert_eq!(phys.bodies.len(), 1);
    let b = &phys.bodies[0];
    assert_eq!(
        (b.name.as_str(), b.id, b.class),
        ("object_2", 2, ClassKind::Ball)
    );
    assert!(close(b.pos, [0.1, 0.2, 0.0], 1e-7));
    assert_eq!(b.quat, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(b.geoms.len(), 1);
    let g = &b.geoms[0];
    assert_eq!(
        (g.name.as_str(), g.kind),
        ("object_2_body_0", GeomKind::Sphere)
    );
    assert_eq!(g.size, [0.04, 0.0, 0.0]);
    // The sphere's centre is 0.04 above the table top, its bottom on it.
    assert!(close(g.pos, [0.0, 0.0, 0.04], 1e-7));
    assert_eq!(g.quat, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(g.density, 300.0);
    let red = Colour::Red.srgb();
    assert_eq!(g.rgba, [red[0], red[1], red[2], 1.0]);
    // Table: top face at z = 0, 0.90 x 0.70 x 0.03.
    assert_eq!(phys.table.name, "table");
    assert!(close(phys.table.size, [0.45, 0.35, 0.015], 1e-7));
    assert!(close(phys.table.pos, [0.0, 0.0, -0.015], 1e-7));
}

#[test]
fn plain_shapes_map_to_their_geoms() {
    let turn = glam::Quat::from_rotation_y(FRAC_PI_2);
    let geoms = vec![
        PartGeom {
            part: 0,
            outer: Solid::new(Shape::Cylinder {
                radius: 0.03,
                z0: 0.0,
                z1: 0.12,
            }),
            inner: None,
            object_from_local: Affine3A::IDENTITY,
        },
        PartGeom {
            part: 1,
            outer: Solid::new(Shape::Cuboid {
                half: Vec3::new(0.05, 0.03, 0.02),
            }),
            inner: None,
            object_from_local: Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.14)),
        },
        PartGeom {
            part: 2,
            outer: Solid::new(Shape::Capsule {
                radius: 0.01,
                z0: -0.05,
                z1: 0.07,
            }),
            inner: None,
            object_from_local: Affine3A::from_rotation_translation(turn, Vec3::new(0.0, 0.0, 0.2)),
        },
        PartGeom {
            part: 0,
            outer: Solid::new(Shape::Ellipsoid {
                radii: Vec3::new(0.02, 0.03, 0.01),
            }),
            inner: None,
            object_from_local: Affine3A::from_translation(Vec3::new(0.1, 0.0, 0.0)),
        },
    ];
    let scene = Scene::from_placements(
        0,
        &[placed(ClassKind::Airplane, geoms, Vec3::new(0.0, 0.1, 0.0))],
        light(),
    );
    let b = physical_scene(&scene).bodies.remove(0);
    let names: Vec<&str> = b.geoms.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "object_2_fuselage_0",
            "object_2_wings_1",
            "object_2_tail_2",
            "object_2_fuselage_3"
        ]
    );
    let g = &b.geoms;
    assert_eq!(g[0].kind, GeomKind::Cylinder);
    assert!(close(g[0].size, [0.03, 0.06, 0.0], 1e-7) && close(g[0].pos, [0.0, 0.0, 0.06], 1e-7));
    assert_eq!(g[1].kind, GeomKind::Box);
    assert!(close(g[1].size, [0.05, 0.03, 0.02], 1e-7) && close(g[1].pos, [0.0, 0.0, 0.14], 1e-7));
    // Capsule z0 = -0.05, z1 = 0.07: half-length 0.06, centre 0.01 along the turned axis (+x).
    assert_eq!(g[2].kind, GeomKind::Capsule);
    assert!(close(g[2].size, [0.01, 0.06, 0.0], 1e-7));
    assert!(close(g[2].pos, [0.01, 0.0, 0.2], 1e-6));
    let h = std::f32::consts::FRAC_1_SQRT_2;
    assert!((Vec3::from([g[2].quat[0], g[2].quat[2], 0.0]) - Vec3::new(h, h, 0.0)).length() < 1e-6);
    assert_eq!(g[3].kind, GeomKind::Ellipsoid);
    assert!(close(g[3].size, [0.02, 0.03, 0.01], 1e-7) && close(g[3].pos, [0.1, 0.0, 0.0], 1e-7));
}

#[test]
fn bottle_shoulder_keeps_its_full_ellipsoid_and_a_lone_dome_is_stacked() {
    let (geoms, body) = object(ClassKind::Bottle, 4);
    let Shape::Ellipsoid { radii } = geoms[1].outer.shape else {
        panic!("shoulder")
    };
    let e: Vec<&PhysGeom> = body
        .geoms
        .iter()
        .filter(|g| g.kind == GeomKind::Ellipsoid)
        .collect();
    assert_eq!(e.len(), 1);
    assert!(close(e[0].size, radii.to_array(), 1e-7));
    assert_eq!(body.geoms.len(), 4);
    // A dome alone (upper half of a sphere): nothing covers its lower half, so it becomes a
    // stack of cylinders above z = 0 with about the hemisphere's volume.
    let dome = PartGeom {
        part: 0,
        outer: Solid::clipped(Shape::Sphere { radius: 0.05 }, 0.0, 1.0),
        inner: None,
        object_from_local: Affine3A::IDENTITY,
    };
    let scene = Scene::from_placements(
        0,
        &[placed(ClassKind::Ball, vec![dome], Vec3::ZERO)],
        light(),
    );
    let b = physical_scene(&scene).bodies.remove(0);
    assert!(b
        .geoms
        .iter()
        .all(|g| g.kind == GeomKind::Cylinder && g.body_box().0.z >= -1e-7));
    let v = union_volume(&b.geoms);
    let exact = 2.0 / 3.0 * PI * 0.05f32.powi(3);
    assert!((v / exact - 1.0).abs() < 0.1, "dome {v} vs {exact}");
}

#[test]
fn mug_handle_is_a_capsule_chain_on_the_centre_circle() {
    let (geoms, body) = object(ClassKind::Mug, 9);
    let Shape::TorusSegment {
        major,
        minor,
        x_min,
    } = geoms[1].outer.shape
    else {
        panic!("handle")
    };
    let handle = part_geoms(&body, "handle");
    let capsules: Vec<&PhysGeom> = handle
        .iter()
        .filter(|g| g.kind == GeomKind::Capsule)
        .collect();
    assert!((8..=12).contains(&capsules.len()), "{}", capsules.len());
    assert_eq!(handle.len(), capsules.len() + 2, "two root cylinders");
    let local_from_object = geoms[1].object_from_local.inverse();
    for g in &handle {
        assert_eq!(g.size[0], minor);
        let m = g.body_from_geom();
        for s in [-1.0, 1.0] {
            let end = local_from_object.transform_point3(m.transform_point3(Vec3::new(
                0.0,
                0.0,
                s * g.size[1],
            )));
            assert!(end.z.abs() < 1e-6, "end off the ring plane: {end}");
            assert!(
                (end.truncate().length() - major).abs() < 1e-6,
                "end off the ring: {end}"
            );
            let stays = if g.kind == GeomKind::Capsule {
                x_min + minor
            } else {
                x_min
            };
            assert!(end.x >= stays - 1e-6, "{} end at x {}", g.name, end.x);
        }
    }
}

#[test]
fn volumes_match_the_analytic_volumes() {
    for seed in [1, 2, 3] {
        let (g, b) = object(ClassKind::Mug, seed);
        let ((ro, z0, z1), (ri, zi0, zi1)) = cylinders(&g[0]);
        let exact = PI * ro * ro * (z1 - z0) - PI * ri * ri * (zi1.min(z1) - zi0);
        let mug = union_volume(&part_geoms(&b, "body")) / exact - 1.0;

        let (g, b) = object(ClassKind::Cup, seed);
        let ((ro, z0, z1), (ri, zi0, zi1)) = cylinders(&g[0]);
        let exact = PI * ro * ro * (z1 - z0) - PI * ri * ri * (zi1.min(z1) - zi0);
        let cup = union_volume(&b.geoms) / exact - 1.0;

        let (g, b) = object(ClassKind::Bowl, seed);
        let (r, ri, zl, zh, _) = bowl_shell(&g[0]);
        let bowl = union_volume(&b.geoms) / bowl_volume(r, ri, zl, zh) - 1.0;

        let (g, b) = object(ClassKind::Bottle, seed);
        let cyl = |p: &PartGeom| match p.outer.shape {
            Shape::Cylinder { radius, z0, z1 } => (radius, z0, z1),
            _ => panic!("cylinder"),
        };
        let (r, _, hb) = cyl(&g[0]);
        let Shape::Ellipsoid { radii } = g[1].outer.shape else {
            panic!("shoulder")
        };
        let (rn, n0, n1) = cyl(&g[2]);
        let (rc, c0, c1) = cyl(&g[3]);
        // The neck starts inside the shoulder: subtract their common part (1-D integral).
        let steps = 20_000;
        let mut common = 0.0;
        for k in 0..steps {
            let z = n0 + (hb + radii.z - n0) * (k as f32 + 0.5) / steps as f32;
            let u = (z - hb) / radii.z;
            let re2 = (r * r * (1.0 - u * u)).max(0.0);
            common += PI * re2.min(rn * rn) * (hb + radii.z - n0) / steps as f32;
        }
        let exact = PI * r * r * hb
            + 2.0 / 3.0 * PI * r * r * radii.z
            + PI * rn * rn * (n1 - n0)
            + PI * rc * rc * (c1 - c0)
            - common;
        let bottle = union_volume(&b.geoms) / exact - 1.0;

        let (g, b) = object(ClassKind::Ball, seed);
        let Shape::Sphere { radius } = g[0].outer.shape else {
            panic!("ball")
        };
        let ball = union_volume(&b.geoms) / (4.0 / 3.0 * PI * radius.powi(3)) - 1.0;

        let (g, b) = object(ClassKind::Box, seed);
        let Shape::Cuboid { half } = g[0].outer.shape else {
            panic!("box")
        };
        let cuboid = union_volume(&b.geoms) / (8.0 * half.x * half.y * half.z) - 1.0;

        let errors = [
            ("mug body", mug),
            ("cup", cup),
            ("bowl", bowl),
            ("bottle", bottle),
            ("ball", ball),
            ("box", cuboid),
        ];
        println!("seed {seed}: volume errors {errors:?}");
        for (name, e) in errors {
            assert!(e.abs() < 0.05, "{name}: volume off by {:.2} %", 100.0 * e);
        }
    }
}

/// Points on a circle-swept surface: `n` angles times the radii/heights given.
fn ring_points(rz: &[(f32, f32)], n: usize) -> Vec<Vec3> {
    let mut v = Vec::new();
    for &(r, z) in rz {
        for k in 0..n {
            let a = TAU * (k as f32 + 0.37) / n as f32;
            v.push(Vec3::new(r * a.cos(), r * a.sin(), z));
        }
    }
    v
}

fn lerp_steps(a: f32, b: f32, n: usize) -> impl Iterator<Item = f32> {
    (0..=n).map(move |k| a + (b - a) * k as f32 / n as f32)
}

#[test]
fn cup_and_mug_surfaces_lie_within_a_millimetre_and_their_cavities_stay_empty() {
    for (class, seed) in [
        (ClassKind::Cup, 1),
        (ClassKind::Cup, 8),
        (ClassKind::Mug, 2),
        (ClassKind::Mug, 5),
    ] {
        let (g, b) = object(class, seed);
        let body = part_geoms(&b, "body");
        let ((ro, z0, z1), (ri, zi0, _)) = cylinders(&g[0]);
        let wall: Vec<(f32, f32)> = lerp_steps(z0, z1, 40).map(|z| (ro, z)).collect();
        let bottom: Vec<(f32, f32)> = lerp_steps(0.0, ro, 20).map(|r| (r, z0)).collect();
        let rim: Vec<(f32, f32)> = lerp_steps(ri, ro, 8).map(|r| (r, z1)).collect();
        let inner: Vec<(f32, f32)> = lerp_steps(zi0, z1, 30).map(|z| (ri, z)).collect();
        let floor: Vec<(f32, f32)> = lerp_steps(0.0, ri, 20).map(|r| (r, zi0)).collect();
        let outer_gap = worst_gap(&body, ring_points(&[wall, bottom, rim].concat(), 360));
        let inner_gap = worst_gap(&body, ring_points(&[inner, floor].concat(), 360));
        // Outward: every wall box corner within 1 mm of the outer cylinder, none below the
        // table or above the rim.
        let mut out = 0.0f32;
        for w in body.iter().filter(|w| w.kind == GeomKind::Box) {
            for c in corners(w) {
                out = out.max(c.truncate().length() - ro);
                assert!(c.z >= z0 - 1e-6 && c.z <= z1 + 1e-6);
            }
        }
        println!(
            "{class:?} seed {seed}: {} body geoms, outer surface gap {:.3} mm, inner surface gap {:.3} mm, corners {:.3} mm outside",
            body.len(),
            outer_gap * 1e3,
            inner_gap * 1e3,
            out * 1e3
        );
        assert!(outer_gap < 1e-3 && inner_gap < 1e-3 && out < 1e-3);
        // The cavity, 1 mm in from its wall and floor and up past the rim, is empty of every
        // geom of the object (the handle included).
        let mut cavity = Vec::new();
        for z in lerp_steps(zi0 + 1e-3, z1 + 5e-3, 30) {
            for r in lerp_steps(0.0, ri - 1e-3, 10) {
                cavity.extend(ring_points(&[(r, z)], 72));
            }
        }
        let all = Union::new(&b.geoms);
        for p in cavity {
            assert!(!all.contains(p), "{class:?}: {p} is filled");
        }
    }
}

#[test]
fn mug_handle_surface_outside_the_body_lies_within_a_millimetre() {
    for seed in [2, 6] {
        let (g, b) = object(ClassKind::Mug, seed);
        let ((ro, _, _), _) = cylinders(&g[0]);
        let Shape::TorusSegment {
            major,
            minor,
            x_min,
        } = g[1].outer.shape
        else {
            panic!("handle")
        };
        let mut points = Vec::new();
        for i in 0..720 {
            let a = TAU * i as f32 / 720.0;
            for j in 0..72 {
                let t = TAU * j as f32 / 72.0;
                let radial = Vec3::new(a.cos(), a.sin(), 0.0);
                let local = radial * (major + minor * t.cos()) + Vec3::Z * minor * t.sin();
                let p = g[1].object_from_local.transform_point3(local);
                if local.x >= x_min && p.truncate().length() > ro {
                    points.push(p);
                }
            }
        }
        let gap = worst_gap(&b.geoms, points);
        println!("mug seed {seed}: handle surface gap {:.3} mm", gap * 1e3);
        assert!(gap < 1e-3);
    }
}

#[test]
fn bowl_shell_lies_within_a_millimetre_and_its_inside_stays_empty() {
    for seed in [1, 3, 7, 12] {
        let (g, b) = object(ClassKind::Bowl, seed);
        let (r, ri, zl, zh, c) = bowl_shell(&g[0]);
        let centre = Vec3::new(0.0, 0.0, c);
        let t0 = (-zl / r).acos();
        let t1 = (-zh / r).acos();
        let rf = (r * r - zl * zl).sqrt();
        let on = |radius: f32, theta: f32| (radius * theta.sin(), c - radius * theta.cos());
        let shell: Vec<(f32, f32)> = lerp_steps(t0, t1, 80).map(|t| on(r, t)).collect();
        let foot: Vec<(f32, f32)> = lerp_steps(0.0, rf, 20).map(|x| (x, 0.0)).collect();
        let (ti0, ti1) = (0.0, (-zh / ri).acos());
        let inner: Vec<(f32, f32)> = lerp_steps(ti0, ti1, 80).map(|t| on(ri, t)).collect();
        let rim_in = (ri * ri - zh * zh).sqrt();
        let rim: Vec<(f32, f32)> = lerp_steps(rim_in, (r * r - zh * zh).sqrt(), 8)
            .map(|x| (x, c + zh))
            .collect();
        let outer_gap = worst_gap(&b.geoms, ring_points(&[shell, foot].concat(), 360));
        let inner_gap = worst_gap(&b.geoms, ring_points(&inner, 360));
        let rim_gap = worst_gap(&b.geoms, ring_points(&rim, 360));
        // Outward: box corners within 1 mm of the outer sphere, none below the table; the
        // highest corner over the rim.
        let (mut out, mut low, mut high) = (0.0f32, f32::INFINITY, f32::NEG_INFINITY);
        for w in &b.geoms {
            let (lo, hi) = w.body_box();
            low = low.min(lo.z);
            high = high.max(hi.z);
            if w.kind != GeomKind::Box {
                continue;
            }
            for p in corners(w) {
                out = out.max((p - centre).length() - r);
            }
        }
        println!(
            "bowl seed {seed}: {} geoms, outer surface gap {:.3} mm, inner surface gap {:.3} mm, rim gap {:.3} mm, corners {:.3} mm outside, lowest {:.4} mm, rim inner edge {:.3} mm above the rim",
            b.geoms.len(),
            outer_gap * 1e3,
            inner_gap * 1e3,
            rim_gap * 1e3,
            out * 1e3,
            low * 1e3,
            (high - c - zh) * 1e3
        );
        assert!(outer_gap < 1e-3 && out < 1e-3);
        assert!(inner_gap < 1e-3, "inner {inner_gap}");
        assert!(low > -1e-5 && low < 1e-5);
        // The inside, 1 mm in from the inner sphere, and the space above the bowl hold nothing.
        let mut inside = Vec::new();
        for t in lerp_steps(0.0, PI, 40) {
            let (x, z) = on(ri - 1e-3, t);
            for f in lerp_steps(0.0, 1.0, 8) {
                if z <= c + zh + 0.02 {
                    inside.extend(ring_points(&[(x * f, z)], 72));
                }
            }
        }
        let all = Union::new(&b.geoms);
        for p in inside {
            assert!(!all.contains(p), "bowl: {p} is filled");
        }
    }
}

#[test]
fn every_class_rests_on_the_table_and_weighs_density_times_volume() {
    for k in ClassKind::ALL {
        let mut counts = Vec::new();
        for seed in [1, 2, 3] {
            let (g, b) = object(k, seed);
            counts.push(b.geoms.len());
            let low = b
                .geoms
                .iter()
                .map(|q| q.body_box().0.z)
                .fold(f32::INFINITY, f32::min);
            assert!(low.abs() < 2e-5, "{k:?} lowest point at {low}");
            assert!(b
                .geoms
                .iter()
                .all(|q| q.size[..q.kind.size_count()].iter().all(|&s| s > 0.0)));
            // Modelled volume from samples independent of the ones the density came from.
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            for p in &g {
                let bb = placed_box(&p.outer, &p.object_from_local);
                lo = lo.min(bb.min);
                hi = hi.max(bb.max);
            }
            let n = 64;
            let mut rng = Rng::new(99);
            let mut hits = 0u32;
            for _ in 0..n * n * n {
                let p = lo + (hi - lo) * Vec3::new(rng.f32(), rng.f32(), rng.f32());
                hits += u32::from(g.iter().any(|q| {
                    let l = q.object_from_local.inverse().transform_point3(p);
                    q.outer.contains(l) && !q.inner.is_some_and(|s| s.contains(l))
                }));
            }
            let volume = (hi - lo).x * (hi - lo).y * (hi - lo).z * hits as f32 / (n * n * n) as f32;
            let mass: f32 = b.geoms.iter().map(PhysGeom::mass).sum();
            let want = class_density(k) * volume;
            let plain: f32 = b.geoms.iter().map(|q| class_density(k) * q.volume()).sum();
            println!(
                "{k:?} seed {seed}: {} geoms, mass {:.1} g (density x volume {:.1} g, unscaled sum {:.1} g)",
                b.geoms.len(),
                mass * 1e3,
                want * 1e3,
                plain * 1e3
            );
            assert!(
                (mass / want - 1.0).abs() < 0.02,
                "{k:?}: {mass} kg vs {want} kg"
            );
        }
        println!("{k:?}: geom counts {counts:?}");
    }
}

#[test]
fn mjcf_text_is_deterministic_and_well_formed() {
    let cfg = SynthConfig {
        seed: 3,
        objects: 8,
        views: 1,
        size: 8,
        ..SynthConfig::default()
    };
    let scene = generate(&cfg).expect("scene");
    let a = scene_mjcf(&scene);
    let b = scene_mjcf(&generate(&cfg).expect("scene"));
    assert_eq!(a, b);
    assert!(a.starts_with(
        "<mujoco model=\"clipgrasp-scene-3\">\n  <compiler angle=\"radian\" autolimits=\"true\"/>\n  <option timestep=\"0.002\""
    ));
    assert!(a.ends_with("  </worldbody>\n</mujoco>\n"));
    assert_eq!(a.matches("<freejoint").count(), 8);
    assert_eq!(a.matches("<worldbody>").count(), 1);
    assert_eq!(a.matches("<default>").count(), 1);
    for absent in [
        "<actuator",
        "<equality",
        "<contact",
        "<keyframe",
        "<sensor",
        "-0.000000",
        "NaN",
        "inf",
    ] {
        assert!(!a.contains(absent), "{absent}");
    }
    // Bodies in the order of scene.json's objects, with unique geom names.
    let phys = physical_scene(&scene);
    let order: Vec<usize> = phys
        .bodies
        .iter()
        .map(|b| a.find(&format!("<body name=\"{}\"", b.name)).expect("body"))
        .collect();
    assert!(order.windows(2).all(|w| w[0] < w[1]));
    for (b, o) in phys.bodies.iter().zip(&scene.objects) {
        assert_eq!(b.name, format!("object_{}", o.id));
        assert_eq!(b.class.key(), o.class);
    }
    let mut names: Vec<&str> = a
        .split("<geom name=\"")
        .skip(1)
        .filter_map(|s| s.split('"').next())
        .collect();
    let n = names.len();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), n, "geom names are unique");
    assert_eq!(
        n,
        1 + phys.bodies.iter().map(|b| b.geoms.len()).sum::<usize>()
    );
}
