//! The scene as a MuJoCo model (`scene.xml` beside `scene.json`), for the physics judge that
//! splices a robot hand into it and simulates grasps.
//!
//! MuJoCo collides convex geoms only: its primitives (sphere, ellipsoid, cylinder, box,
//! capsule) are convex and a mesh collides as its convex hull (MuJoCo documentation,
//! "Computation: Collision detection",
//! <https://mujoco.readthedocs.io/en/stable/computation/index.html#collision>, and the MJCF
//! reference of `geom`, <https://mujoco.readthedocs.io/en/stable/XMLreference.html#body-geom>).
//! So the generator's primitives are decomposed ([`convex`]): the hollow mug, cup and bowl
//! become unions of convex pieces that leave their insides empty (a finger can go into a cup),
//! the mug handle a chain of capsules. For every class of the catalogue the union's outer
//! surface lies within 1 mm of the modelled surface (measured in the tests).
//!
//! [`physical_scene`] gives the decomposition as data (one free body per object, in the order
//! of `scene.json`'s `objects`, so `qpos` holds 7 numbers per object in that order: position,
//! then the quaternion w x y z); [`scene_mjcf`] writes it as MJCF text, [`write_scene_mjcf`](crate::write_scene_mjcf)
//! writes `scene.xml` for an existing scene folder. Masses: MuJoCo gives each geom its density
//! times its volume, and pieces overlap (the bottle's shoulder sinks into its body, the
//! handle's capsules into each other, the bowl's boxes inside the shell), so every geom of an
//! object carries its class density ([`class_density`]) times the object's modelled volume
//! over the summed volume of its pieces: the object then weighs its class density times its
//! modelled volume.

mod convex;
#[cfg(test)]
mod tests;

use std::fmt::Write as _;

use glam::{Affine3A, Quat, Vec3};

use crate::objects::ClassKind;
use crate::rng::Rng;
use crate::scene::{Placement, Scene};
use crate::shapes::{placed_box, union};

/// File name of the MuJoCo model in a scene folder.
pub const SCENE_XML: &str = "scene.xml";

/// Density of each class in kg/m^3: a typical object's mass over its modelled (solid or
/// walled) volume; a filled bottle or can, a hollow ball and an empty box weigh what they
/// would. The table is repeated in docs/synth.md.
pub fn class_density(class: ClassKind) -> f32 {
    match class {
        ClassKind::Mug => 1400.0,
        ClassKind::Cup => 1200.0,
        ClassKind::Bottle => 700.0,
        ClassKind::Bowl => 1400.0,
        ClassKind::Can => 900.0,
        ClassKind::Box => 250.0,
        ClassKind::Ball => 300.0,
        ClassKind::Banana => 950.0,
        ClassKind::Airplane => 600.0,
        ClassKind::Chair => 700.0,
    }
}

/// MuJoCo geom types used here.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GeomKind {
    Sphere,
    Ellipsoid,
    Cylinder,
    Box,
    Capsule,
}

impl GeomKind {
    /// The MJCF `type` attribute.
    pub fn mjcf_type(self) -> &'static str {
        match self {
            GeomKind::Sphere => "sphere",
            GeomKind::Ellipsoid => "ellipsoid",
            GeomKind::Cylinder => "cylinder",
            GeomKind::Box => "box",
            GeomKind::Capsule => "capsule",
        }
    }

    /// How many of `size` MJCF reads: sphere 1, cylinder and capsule 2, box and ellipsoid 3.
    pub fn size_count(self) -> usize {
        match self {
            GeomKind::Sphere => 1,
            GeomKind::Cylinder | GeomKind::Capsule => 2,
            GeomKind::Ellipsoid | GeomKind::Box => 3,
        }
    }
}

/// One MuJoCo geom.
#[derive(Clone, Debug, PartialEq)]
pub struct PhysGeom {
    /// `object_<id>_<part>_<k>` (k counts the object's geoms from 0), or `table`.
    pub name: String,
    pub kind: GeomKind,
    /// MuJoCo's meaning: sphere radius; ellipsoid radii; cylinder radius and half-height; box
    /// half-sizes; capsule radius and half-length of its segment. Unused entries are 0.
    pub size: [f32; 3],
    /// Centre in the body frame (the object frame; world for the table).
    pub pos: [f32; 3],
    /// Orientation in the body frame, w x y z (the geom's z is the cylinder/capsule axis).
    pub quat: [f32; 4],
    /// kg/m^3: the class density scaled for the overlaps of the object's pieces (see the
    /// module doc); 0 for the static table.
    pub density: f32,
    /// sRGB colour of the part, alpha 1.
    pub rgba: [f32; 4],
}

impl PhysGeom {
    /// Volume (m^3) as MuJoCo computes it for the mass.
    pub fn volume(&self) -> f32 {
        let [a, b, c] = self.size;
        let pi = std::f32::consts::PI;
        match self.kind {
            GeomKind::Sphere => 4.0 / 3.0 * pi * a * a * a,
            GeomKind::Ellipsoid => 4.0 / 3.0 * pi * a * b * c,
            GeomKind::Cylinder => pi * a * a * 2.0 * b,
            GeomKind::Box => 8.0 * a * b * c,
            GeomKind::Capsule => pi * a * a * 2.0 * b + 4.0 / 3.0 * pi * a * a * a,
        }
    }

    /// Mass (kg) MuJoCo gives the geom.
    pub fn mass(&self) -> f32 {
        self.density * self.volume()
    }

    fn body_from_geom(&self) -> Affine3A {
        let [w, x, y, z] = self.quat;
        Affine3A::from_rotation_translation(
            Quat::from_xyzw(x, y, z, w).normalize(),
            Vec3::from(self.pos),
        )
    }

    /// Whether the body-frame point `p` lies in the geom (boundary included).
    pub fn contains(&self, p: Vec3) -> bool {
        self.contains_local(self.body_from_geom().inverse().transform_point3(p))
    }

    /// Whether the geom-frame point `q` lies in the geom.
    fn contains_local(&self, q: Vec3) -> bool {
        let [a, b, c] = self.size;
        match self.kind {
            GeomKind::Sphere => q.length_squared() <= a * a,
            GeomKind::Ellipsoid => (q / Vec3::new(a, b, c)).length_squared() <= 1.0,
            GeomKind::Cylinder => q.z.abs() <= b && q.x * q.x + q.y * q.y <= a * a,
            GeomKind::Box => q.abs().cmple(Vec3::new(a, b, c)).all(),
            GeomKind::Capsule => {
                (q - Vec3::new(0.0, 0.0, q.z.clamp(-b, b))).length_squared() <= a * a
            }
        }
    }

    /// Axis-aligned box of the geom in the body frame (min, max).
    pub fn body_box(&self) -> (Vec3, Vec3) {
        let [a, b, c] = self.size;
        let m = self.body_from_geom();
        let c3 = Vec3::from(m.translation);
        let rot = glam::Mat3::from(m.matrix3);
        let r = rot.transpose();
        let e = match self.kind {
            GeomKind::Sphere => Vec3::splat(a),
            GeomKind::Ellipsoid => {
                let h = Vec3::new(a, b, c);
                Vec3::new(
                    (r.x_axis * h).length(),
                    (r.y_axis * h).length(),
                    (r.z_axis * h).length(),
                )
            }
            GeomKind::Box => {
                let h = Vec3::new(a, b, c);
                Vec3::new(
                    r.x_axis.abs().dot(h),
                    r.y_axis.abs().dot(h),
                    r.z_axis.abs().dot(h),
                )
            }
            // A disc of radius `a` swept along the axis `d` (plus the caps for a capsule).
            GeomKind::Cylinder => {
                let d = rot.z_axis;
                d.abs() * b + (Vec3::ONE - d * d).max(Vec3::ZERO).powf(0.5) * a
            }
            GeomKind::Capsule => rot.z_axis.abs() * b + Vec3::splat(a),
        };
        (c3 - e, c3 + e)
    }
}

/// One object: a free body.
#[derive(Clone, Debug, PartialEq)]
pub struct PhysBody {
    /// `object_<id>`; also the name of its free joint.
    pub name: String,
    /// Instance id, as in `scene.json`.
    pub id: u16,
    pub class: ClassKind,
    /// World position of the object frame (origin at the bottom centre, on the table).
    pub pos: [f32; 3],
    /// World orientation of the object frame, w x y z.
    pub quat: [f32; 4],
    pub geoms: Vec<PhysGeom>,
}

/// The physical scene: the static table and one free body per object, in `scene.json` order.
#[derive(Clone, Debug, PartialEq)]
pub struct PhysScene {
    pub seed: u64,
    /// Static box in the world body, its top face at `table_height`.
    pub table: PhysGeom,
    pub bodies: Vec<PhysBody>,
}

/// w x y z of a rotation, w >= 0.
fn wxyz(q: Quat) -> [f32; 4] {
    let q = q.normalize();
    let q = if q.w < 0.0 { -q } else { q };
    [q.w, q.x, q.y, q.z]
}

fn rgba(c: [f32; 3]) -> [f32; 4] {
    [c[0], c[1], c[2], 1.0]
}

/// sRGB of the table geom (the mean of the renderer's wood tones).
const TABLE_RGBA: [f32; 4] = [0.74, 0.555, 0.375, 1.0];
/// Jittered samples per axis when measuring an object's volume.
const VOLUME_SAMPLES: usize = 40;

/// Scale of the class density that makes the summed masses of the pieces (which overlap)
/// equal density times the modelled object's volume: hits inside the object over hits inside
/// each piece, counted per piece, on one set of jittered samples.
fn density_scale(pl: &Placement, geoms: &[PhysGeom]) -> f32 {
    let boxes: Vec<(Vec3, Vec3)> = geoms.iter().map(PhysGeom::body_box).collect();
    let frames: Vec<Affine3A> = geoms.iter().map(|g| g.body_from_geom().inverse()).collect();
    let Some(mut bound) = pl
        .geoms
        .iter()
        .map(|g| placed_box(&g.outer, &g.object_from_local))
        .reduce(|a, b| union(&a, &b))
    else {
        return 1.0;
    };
    for &(lo, hi) in &boxes {
        bound = union(&bound, &clipgrasp_core::Aabb::new(lo, hi));
    }
    let locals: Vec<Affine3A> = pl
        .geoms
        .iter()
        .map(|g| g.object_from_local.inverse())
        .collect();
    let n = VOLUME_SAMPLES;
    let mut rng = Rng::new(0x6D6A_6366);
    let (mut object, mut pieces) = (0u64, 0u64);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let t = Vec3::new(
                    i as f32 + rng.f32(),
                    j as f32 + rng.f32(),
                    k as f32 + rng.f32(),
                ) / n as f32;
                let p = bound.min + (bound.max - bound.min) * t;
                let inside = pl.geoms.iter().zip(&locals).any(|(g, m)| {
                    let q = m.transform_point3(p);
                    g.outer.contains(q) && !g.inner.is_some_and(|s| s.contains(q))
                });
                object += u64::from(inside);
                pieces += geoms
                    .iter()
                    .zip(&boxes)
                    .zip(&frames)
                    .filter(|((g, (lo, hi)), m)| {
                        p.cmpge(*lo).all()
                            && p.cmple(*hi).all()
                            && g.contains_local(m.transform_point3(p))
                    })
                    .count() as u64;
            }
        }
    }
    if pieces == 0 {
        1.0
    } else {
        object as f32 / pieces as f32
    }
}

/// The physical body of one placement (instance id `id`).
fn body(id: u16, pl: &Placement) -> PhysBody {
    let parts = pl.class.parts();
    let mut geoms = Vec::new();
    for index in 0..pl.geoms.len() {
        let part = pl.geoms[index].part;
        let part_name = parts.get(part).map_or("part", |d| d.name);
        let colour = rgba(pl.part_colour(part).srgb());
        for p in convex::pieces(&pl.geoms, index) {
            let (_, rot, pos) = p.object_from_geom.to_scale_rotation_translation();
            geoms.push(PhysGeom {
                name: format!("object_{id}_{part_name}_{}", geoms.len()),
                kind: p.kind,
                size: p.size,
                pos: pos.to_array(),
                quat: wxyz(rot),
                density: 0.0,
                rgba: colour,
            });
        }
    }
    let density = class_density(pl.class) * density_scale(pl, &geoms);
    for g in &mut geoms {
        g.density = density;
    }
    let (_, rot, pos) = pl.world_from_object.to_scale_rotation_translation();
    PhysBody {
        name: format!("object_{id}"),
        id,
        class: pl.class,
        pos: pos.to_array(),
        quat: wxyz(rot),
        geoms,
    }
}

/// The scene's table and objects as MuJoCo bodies and convex geoms (see the module doc).
pub fn physical_scene(scene: &Scene) -> PhysScene {
    let t = &scene.table.aabb;
    let table = PhysGeom {
        name: "table".into(),
        kind: GeomKind::Box,
        size: (t.size() * 0.5).to_array(),
        pos: t.center().to_array(),
        quat: [1.0, 0.0, 0.0, 0.0],
        density: 0.0,
        rgba: TABLE_RGBA,
    };
    let bodies = scene
        .objects
        .iter()
        .zip(&scene.placements)
        .map(|(o, pl)| body(o.id, pl))
        .collect();
    PhysScene {
        seed: scene.seed,
        table,
        bodies,
    }
}

/// Fixed-point text of a number (6 decimals, no negative zero).
fn num(x: f32) -> String {
    let s = format!("{x:.6}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

fn nums(xs: &[f32]) -> String {
    xs.iter().map(|&x| num(x)).collect::<Vec<_>>().join(" ")
}

fn geom_xml(g: &PhysGeom) -> String {
    let mut s = format!(
        "<geom name=\"{}\" type=\"{}\" size=\"{}\" pos=\"{}\" quat=\"{}\"",
        g.name,
        g.kind.mjcf_type(),
        nums(&g.size[..g.kind.size_count()]),
        nums(&g.pos),
        nums(&g.quat),
    );
    if g.density > 0.0 {
        let _ = write!(s, " density=\"{}\"", num(g.density));
    }
    let _ = write!(s, " rgba=\"{}\"/>", nums(&g.rgba));
    s
}

/// The banana lies as drawn on its two thickest segments only, its centre of mass beside that
/// support (the arc curves away from it), so in MuJoCo it would tip over by about 2 mm. Its
/// `<inertial>` puts the centre of mass over the support, the mass and the inertia of its
/// bounding box unchanged in size, so that it rests as drawn (the one object whose mass
/// distribution the file does not take from its pieces; docs/synth.md).
fn balanced_inertial(b: &PhysBody) -> Option<String> {
    if b.class != ClassKind::Banana {
        return None;
    }
    let boxes: Vec<(Vec3, Vec3)> = b.geoms.iter().map(PhysGeom::body_box).collect();
    let low = boxes.iter().map(|bx| bx.0.z).fold(f32::INFINITY, f32::min);
    let support: Vec<Vec3> = b
        .geoms
        .iter()
        .zip(&boxes)
        .filter(|(_, bx)| bx.0.z < low + 5e-4)
        .map(|(g, _)| Vec3::from_array(g.pos))
        .collect();
    if support.is_empty() {
        return None;
    }
    let mass: f32 = b.geoms.iter().map(PhysGeom::mass).sum();
    let z = b.geoms.iter().map(|g| g.mass() * g.pos[2]).sum::<f32>() / mass.max(1e-9);
    let c = support.iter().copied().sum::<Vec3>() / support.len() as f32;
    let (lo, hi) = boxes.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(l, h), bx| (l.min(bx.0), h.max(bx.1)),
    );
    let h = (hi - lo) * 0.5;
    let i = Vec3::new(
        h.y * h.y + h.z * h.z,
        h.x * h.x + h.z * h.z,
        h.x * h.x + h.y * h.y,
    ) * (mass / 3.0);
    Some(format!(
        "<inertial pos=\"{}\" mass=\"{}\" diaginertia=\"{}\"/>",
        nums(&[c.x, c.y, z]),
        nums(&[mass]),
        nums(&i.to_array())
    ))
}

/// The scene as a complete MJCF file: compiler, option and default sections, then the world
/// body with a light, the table and one free body per object. The text depends only on the
/// scene. A hand and its `<actuator>`/`<equality>` sections can be spliced in before
/// `</worldbody>` and `</mujoco>`.
pub fn scene_mjcf(scene: &Scene) -> String {
    let phys = physical_scene(scene);
    let mut s = String::new();
    let mut line = |indent: usize, text: &str| {
        s.push_str(&"  ".repeat(indent));
        s.push_str(text);
        s.push('\n');
    };
    line(
        0,
        &format!("<mujoco model=\"clipgrasp-scene-{}\">", phys.seed),
    );
    line(1, "<compiler angle=\"radian\" autolimits=\"true\"/>");
    line(
        1,
        "<option timestep=\"0.002\" cone=\"elliptic\" impratio=\"10\" integrator=\"implicitfast\"/>",
    );
    line(
        1,
        "<default><geom friction=\"0.5 0.005 0.0001\" condim=\"4\" solref=\"0.004 1\" solimp=\"0.95 0.99 0.001\"/></default>",
    );
    line(1, "<worldbody>");
    let d = scene.light.direction_to_light.normalize_or(Vec3::Z);
    line(
        2,
        &format!(
            "<light name=\"sun\" directional=\"true\" castshadow=\"true\" pos=\"{}\" dir=\"{}\"/>",
            nums(&(d * 2.0).to_array()),
            nums(&(-d).to_array())
        ),
    );
    line(2, &geom_xml(&phys.table));
    for b in &phys.bodies {
        line(
            2,
            &format!(
                "<body name=\"{}\" pos=\"{}\" quat=\"{}\">",
                b.name,
                nums(&b.pos),
                nums(&b.quat)
            ),
        );
        line(3, &format!("<freejoint name=\"{}\"/>", b.name));
        if let Some(i) = balanced_inertial(b) {
            line(3, &i);
        }
        for g in &b.geoms {
            line(3, &geom_xml(g));
        }
        line(2, "</body>");
    }
    line(1, "</worldbody>");
    line(0, "</mujoco>");
    s
}
