//! Procedural object catalogue: ten tabletop classes with real-world sizes (metres), built as
//! unions of analytic primitives in the object frame (z up, origin at the centre of the
//! object's bottom, resting on the table at z = 0), each primitive tagged with a named part.
//!
//! The classes follow the kinds of objects in ToyBox-style scenes (NeSF, Vora et al. 2021)
//! and the paper's tabletop examples (mugs, bottles, toys).

use glam::{Affine3A, Quat, Vec3};
use serde::{Deserialize, Serialize};

use crate::palette::Colour;
use crate::rng::Rng;
use crate::shapes::{Shape, Solid};

/// Object classes. The serde name is the key used on the command line and in `scene.json`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassKind {
    Mug,
    Cup,
    Bottle,
    Bowl,
    Can,
    Box,
    Ball,
    Banana,
    Airplane,
    Chair,
}

/// How a part is coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tone {
    /// The object's main colour.
    Main,
    /// The object's second colour when the object is two-toned, else the main colour.
    Accent,
    /// Always this colour (a banana's stem).
    Fixed(Colour),
}

/// A named part of a class.
#[derive(Clone, Copy, Debug)]
pub struct PartDef {
    pub name: &'static str,
    /// The part that stands for the whole object in descriptions ("a red mug", not "the body
    /// of a mug").
    pub main: bool,
    pub tone: Tone,
}

const fn part(name: &'static str, main: bool, tone: Tone) -> PartDef {
    PartDef { name, main, tone }
}

const BODY: &[PartDef] = &[part("body", true, Tone::Main)];
const MUG_PARTS: &[PartDef] = &[
    part("body", true, Tone::Main),
    part("handle", false, Tone::Accent),
];
const BOTTLE_PARTS: &[PartDef] = &[
    part("body", true, Tone::Main),
    part("neck", false, Tone::Main),
    part("cap", false, Tone::Accent),
];
const BANANA_PARTS: &[PartDef] = &[
    part("body", true, Tone::Main),
    part("stem", false, Tone::Fixed(Colour::Brown)),
];
const AIRPLANE_PARTS: &[PartDef] = &[
    part("fuselage", true, Tone::Main),
    part("wings", false, Tone::Accent),
    part("tail", false, Tone::Accent),
];
const CHAIR_PARTS: &[PartDef] = &[
    part("seat", true, Tone::Main),
    part("back", false, Tone::Main),
    part("legs", false, Tone::Accent),
];

impl ClassKind {
    /// Every class in the order of their ids.
    pub const ALL: [ClassKind; 10] = [
        ClassKind::Mug,
        ClassKind::Cup,
        ClassKind::Bottle,
        ClassKind::Bowl,
        ClassKind::Can,
        ClassKind::Box,
        ClassKind::Ball,
        ClassKind::Banana,
        ClassKind::Airplane,
        ClassKind::Chair,
    ];

    /// Key on the command line and in `scene.json`.
    pub fn key(self) -> &'static str {
        match self {
            ClassKind::Mug => "mug",
            ClassKind::Cup => "cup",
            ClassKind::Bottle => "bottle",
            ClassKind::Bowl => "bowl",
            ClassKind::Can => "can",
            ClassKind::Box => "box",
            ClassKind::Ball => "ball",
            ClassKind::Banana => "banana",
            ClassKind::Airplane => "airplane",
            ClassKind::Chair => "chair",
        }
    }

    /// Noun used in descriptions.
    pub fn noun(self) -> &'static str {
        match self {
            ClassKind::Airplane => "toy airplane",
            ClassKind::Can => "can",
            k => k.key(),
        }
    }

    /// Class id in the class maps: 0 = nothing, 1 = table, objects from 2 in [`ClassKind::ALL`]
    /// order.
    pub fn id(self) -> u16 {
        ClassKind::ALL
            .iter()
            .position(|&k| k == self)
            .map_or(0, |i| i as u16 + 2)
    }

    pub fn from_key(key: &str) -> Option<ClassKind> {
        ClassKind::ALL.into_iter().find(|k| k.key() == key)
    }

    pub fn from_id(id: u16) -> Option<ClassKind> {
        ClassKind::ALL.get((id as usize).checked_sub(2)?).copied()
    }

    /// Named parts, in the order of their part ids.
    pub fn parts(self) -> &'static [PartDef] {
        match self {
            ClassKind::Mug => MUG_PARTS,
            ClassKind::Bottle => BOTTLE_PARTS,
            ClassKind::Banana => BANANA_PARTS,
            ClassKind::Airplane => AIRPLANE_PARTS,
            ClassKind::Chair => CHAIR_PARTS,
            _ => BODY,
        }
    }

    /// Colours this class may take as its main colour.
    pub fn colours(self) -> &'static [Colour] {
        match self {
            ClassKind::Banana => &[Colour::Yellow, Colour::Green],
            _ => &Colour::ALL,
        }
    }

    /// Probability that an object of this class is two-toned (accent parts differ).
    pub fn two_tone_probability(self) -> f32 {
        match self {
            ClassKind::Bottle => 0.8,
            ClassKind::Mug | ClassKind::Airplane | ClassKind::Chair => 0.5,
            _ => 0.0,
        }
    }

    /// Global part id of `part_index` of this class: 0 = nothing, 1 = table top, then the
    /// parts of each class in [`ClassKind::ALL`] order.
    pub fn part_id(self, part_index: usize) -> u16 {
        let mut id = 2u16;
        for k in ClassKind::ALL {
            if k == self {
                return id + part_index as u16;
            }
            id += k.parts().len() as u16;
        }
        0
    }

    /// Inverse of [`ClassKind::part_id`].
    pub fn from_part_id(id: u16) -> Option<(ClassKind, usize)> {
        let mut next = 2u16;
        for k in ClassKind::ALL {
            let n = k.parts().len() as u16;
            if id >= next && id < next + n {
                return Some((k, (id - next) as usize));
            }
            next += n;
        }
        None
    }
}

/// One primitive of an object, in the object frame.
#[derive(Clone, Copy, Debug)]
pub struct PartGeom {
    /// Index into [`ClassKind::parts`].
    pub part: usize,
    pub outer: Solid,
    pub inner: Option<Solid>,
    pub object_from_local: Affine3A,
}

fn at(x: f32, y: f32, z: f32) -> Affine3A {
    Affine3A::from_translation(Vec3::new(x, y, z))
}

fn posed(rot: Quat, x: f32, y: f32, z: f32) -> Affine3A {
    Affine3A::from_rotation_translation(rot, Vec3::new(x, y, z))
}

fn g(part: usize, shape: Shape, object_from_local: Affine3A) -> PartGeom {
    PartGeom {
        part,
        outer: Solid::new(shape),
        inner: None,
        object_from_local,
    }
}

/// Builds the primitives of one object of `class` with a random size variation.
pub fn build(class: ClassKind, rng: &mut Rng) -> Vec<PartGeom> {
    use std::f32::consts::FRAC_PI_2;
    let s = rng.range(0.9, 1.1);
    match class {
        ClassKind::Mug => {
            let (r, h) = (0.04 * s, 0.095 * s);
            let mut v = vec![PartGeom {
                part: 0,
                outer: Solid::new(Shape::Cylinder {
                    radius: r,
                    z0: 0.0,
                    z1: h,
                }),
                inner: Some(Solid::new(Shape::Cylinder {
                    radius: r - 0.005,
                    z0: 0.008,
                    z1: h + 0.01,
                })),
                object_from_local: Affine3A::IDENTITY,
            }];
            // Half ring in the object's xz plane, its ends sunk into the wall.
            v.push(g(
                1,
                Shape::TorusSegment {
                    major: 0.028 * s,
                    minor: 0.007 * s,
                    x_min: -0.004 * s,
                },
                posed(Quat::from_rotation_x(FRAC_PI_2), r - 0.001, 0.0, 0.52 * h),
            ));
            v
        }
        ClassKind::Cup => {
            let (r, h) = (0.036 * s, 0.085 * s);
            vec![PartGeom {
                part: 0,
                outer: Solid::new(Shape::Cylinder {
                    radius: r,
                    z0: 0.0,
                    z1: h,
                }),
                inner: Some(Solid::new(Shape::Cylinder {
                    radius: r - 0.004,
                    z0: 0.006,
                    z1: h + 0.01,
                })),
                object_from_local: Affine3A::IDENTITY,
            }]
        }
        ClassKind::Bottle => {
            let (r, hb) = (0.032 * s, 0.15 * s);
            vec![
                g(
                    0,
                    Shape::Cylinder {
                        radius: r,
                        z0: 0.0,
                        z1: hb,
                    },
                    Affine3A::IDENTITY,
                ),
                PartGeom {
                    part: 0,
                    outer: Solid::clipped(
                        Shape::Ellipsoid {
                            radii: Vec3::new(r, r, 0.035 * s),
                        },
                        0.0,
                        1.0,
                    ),
                    inner: None,
                    object_from_local: at(0.0, 0.0, hb),
                },
                g(
                    1,
                    Shape::Cylinder {
                        radius: 0.012 * s,
                        z0: hb + 0.02 * s,
                        z1: hb + 0.075 * s,
                    },
                    Affine3A::IDENTITY,
                ),
                g(
                    2,
                    Shape::Cylinder {
                        radius: 0.0135 * s,
                        z0: hb + 0.075 * s,
                        z1: hb + 0.095 * s,
                    },
                    Affine3A::IDENTITY,
                ),
            ]
        }
        ClassKind::Bowl => {
            // Spherical shell cut to a foot (z = 0) and a rim (z = 0.052 s).
            let c = 0.075 * s;
            vec![PartGeom {
                part: 0,
                outer: Solid::clipped(Shape::Sphere { radius: 0.08 * s }, -c, 0.052 * s - c),
                inner: Some(Solid::new(Shape::Sphere { radius: 0.071 * s })),
                object_from_local: at(0.0, 0.0, c),
            }]
        }
        ClassKind::Can => vec![g(
            0,
            Shape::Cylinder {
                radius: 0.033 * s,
                z0: 0.0,
                z1: 0.122 * s,
            },
            Affine3A::IDENTITY,
        )],
        ClassKind::Box => {
            let half = Vec3::new(
                rng.range(0.04, 0.075),
                rng.range(0.03, 0.05),
                rng.range(0.02, 0.05),
            );
            vec![g(0, Shape::Cuboid { half }, at(0.0, 0.0, half.z))]
        }
        ClassKind::Ball => {
            let r = rng.range(0.03, 0.045);
            vec![g(0, Shape::Sphere { radius: r }, at(0.0, 0.0, r))]
        }
        ClassKind::Banana => {
            // Ellipsoid segments along an arc of radius 0.11 s, thickest in the middle.
            let rb = 0.11 * s;
            let mut v = Vec::new();
            let n = 6;
            let span = 0.6f32;
            let arc = |a: f32| (-rb + rb * a.cos(), rb * a.sin());
            let radius_of = |k: usize| {
                let e = (k as f32 - (n - 1) as f32 / 2.0) / ((n - 1) as f32 / 2.0);
                0.018 * s * (1.0 - 0.45 * e * e)
            };
            // The thickest segments rest on the table.
            let zc = (0..n).map(radius_of).fold(0.0f32, f32::max);
            for k in 0..n {
                let a = -span + 2.0 * span * k as f32 / (n - 1) as f32;
                let rk = radius_of(k);
                let (x, y) = arc(a);
                v.push(g(
                    0,
                    Shape::Ellipsoid {
                        radii: Vec3::new(rk, 0.026 * s, rk),
                    },
                    posed(Quat::from_rotation_z(a), x, y, zc),
                ));
            }
            let (x, y) = arc(span);
            let t = Vec3::new(-span.sin(), span.cos(), 0.0);
            let start = Vec3::new(x, y, zc) + t * 0.02 * s;
            v.push(g(
                1,
                Shape::Capsule {
                    radius: 0.0045 * s,
                    z0: 0.0,
                    z1: 0.016 * s,
                },
                posed(
                    Quat::from_rotation_z(span) * Quat::from_rotation_x(-FRAC_PI_2),
                    start.x,
                    start.y,
                    start.z,
                ),
            ));
            v
        }
        ClassKind::Airplane => {
            let rf = 0.016 * s;
            vec![
                g(
                    0,
                    Shape::Capsule {
                        radius: rf,
                        z0: -0.07 * s,
                        z1: 0.07 * s,
                    },
                    posed(Quat::from_rotation_y(FRAC_PI_2), 0.0, 0.0, rf),
                ),
                g(
                    1,
                    Shape::Cuboid {
                        half: Vec3::new(0.025, 0.09, 0.003) * s,
                    },
                    at(0.01 * s, 0.0, rf),
                ),
                g(
                    2,
                    Shape::Cuboid {
                        half: Vec3::new(0.012, 0.035, 0.0025) * s,
                    },
                    at(-0.07 * s, 0.0, rf + 0.004 * s),
                ),
                g(
                    2,
                    Shape::Cuboid {
                        half: Vec3::new(0.014, 0.0025, 0.022) * s,
                    },
                    at(-0.072 * s, 0.0, rf + 0.02 * s),
                ),
            ]
        }
        ClassKind::Chair => {
            let mut v = vec![
                g(
                    0,
                    Shape::Cuboid {
                        half: Vec3::new(0.045, 0.045, 0.005) * s,
                    },
                    at(0.0, 0.0, 0.085 * s),
                ),
                g(
                    1,
                    Shape::Cuboid {
                        half: Vec3::new(0.005, 0.045, 0.045) * s,
                    },
                    at(-0.04 * s, 0.0, 0.135 * s),
                ),
            ];
            for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                v.push(g(
                    2,
                    Shape::Cylinder {
                        radius: 0.0045 * s,
                        z0: 0.0,
                        z1: 0.082 * s,
                    },
                    at(0.036 * s * sx, 0.036 * s * sy, 0.0),
                ));
            }
            v
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_round_trip() {
        let mut seen = std::collections::HashSet::new();
        for k in ClassKind::ALL {
            assert_eq!(ClassKind::from_id(k.id()), Some(k));
            assert_eq!(ClassKind::from_key(k.key()), Some(k));
            for p in 0..k.parts().len() {
                let id = k.part_id(p);
                assert!(id >= 2 && seen.insert(id));
                assert_eq!(ClassKind::from_part_id(id), Some((k, p)));
            }
            assert_eq!(k.parts().iter().filter(|p| p.main).count(), 1);
        }
        assert_eq!(ClassKind::from_id(1), None);
        assert_eq!(ClassKind::from_part_id(1), None);
    }

    #[test]
    fn every_class_builds_every_part_and_rests_on_the_table() {
        let mut rng = Rng::new(3);
        for k in ClassKind::ALL {
            let geoms = build(k, &mut rng);
            for p in 0..k.parts().len() {
                assert!(geoms.iter().any(|g| g.part == p), "{k:?} lacks part {p}");
            }
            let lo = geoms
                .iter()
                .map(|g| {
                    crate::shapes::placed_box(&g.outer, &g.object_from_local)
                        .min
                        .z
                })
                .fold(f32::INFINITY, f32::min);
            assert!(lo.abs() < 1e-4, "{k:?} bottom at {lo}");
        }
    }
}
