//! Whole-arm collision model of the Franka Panda: capsules on the links, checked against the
//! scene's occupancy and the table at any joint configuration.
//!
//! The hand (fingers, palm, the wrist block up to ~0.2 m behind the TCP) is the job of
//! [`crate::HandModel`]; this module covers the arm from the base to the flange. Each capsule
//! is a segment with a radius in one frame of the kinematic chain (`panda::link_frames`, index
//! 0 = `panda_link0`, k = the frame of joint k, 8 = the flange). The default segments run
//! along the modified-DH skeleton of the FCI table: the next joint's origin, seen from frame
//! `i`, is the constant `(a, -d sin(alpha), d cos(alpha))` of row `i + 1`, so every link is a
//! fixed segment in its own frame; the shoulder, elbow and wrist housings are short capsules
//! along their joint axes. Radii follow the outline of the Panda datasheet (links 0.06-0.09 m
//! thick), padded by [`ArmModel::margin`]; it is a conservative stand-in for the meshes, not
//! the meshes.
//!
//! Checking samples each capsule's volume on a lattice (`sample_spacing`, interior included,
//! so an object smaller than the capsule is still seen) in its own frame once; a configuration
//! costs one forward kinematics and one transform per sample, with an early exit on the first
//! occupied sample.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::panda::{self, Joints, DH, DOF, FLANGE_D};
use crate::scene::SceneGeometry;

/// One capsule of the arm model: the segment `a`-`b` (m) in frame `frame`, radius `radius`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Capsule {
    /// Name in reports ("forearm").
    pub name: String,
    /// Frame of the chain the segment is fixed in: 0 = `panda_link0` (the base), k = 1..=7 the
    /// frame of joint k, 8 = the flange (`panda_link8`).
    pub frame: usize,
    /// One end of the segment (m, in `frame`).
    pub a: [f64; 3],
    /// The other end (m, in `frame`).
    pub b: [f64; 3],
    /// Radius (m), before the model's margin.
    pub radius: f64,
    /// Mounted on the table (the base column): not checked against the table plane.
    #[serde(default)]
    pub on_table: bool,
}

/// The arm's collision model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ArmModel {
    /// The capsules; [`ArmModel::default`] covers the Panda from its base to the flange.
    pub capsules: Vec<Capsule>,
    /// Safety margin added to every radius (m).
    pub margin: f64,
    /// Lattice spacing of the samples inside each capsule (m).
    pub sample_spacing: f64,
}

/// The origin of joint frame `i + 1` in frame `i` (i = 0..7; 7 is the flange in frame 7).
fn next_origin(i: usize) -> [f64; 3] {
    if i == DOF {
        return [0.0, 0.0, FLANGE_D];
    }
    let r = &DH[i];
    [r.a, -r.d * r.alpha.sin(), r.d * r.alpha.cos()]
}

impl Default for ArmModel {
    fn default() -> Self {
        let seg = |name: &str, frame: usize, a: [f64; 3], b: [f64; 3], radius: f64| Capsule {
            name: name.into(),
            frame,
            a,
            b,
            radius,
            on_table: false,
        };
        let o = [0.0; 3];
        let axis = |h: f64| ([0.0, 0.0, -h], [0.0, 0.0, h]);
        let (s0, s1) = axis(0.07);
        let (e0, e1) = axis(0.07);
        let (w0, w1) = axis(0.06);
        // The base column starts one radius (plus margin) above the mounting plane, so that its
        // round end does not reach into the table it stands on.
        let mut column = seg(
            "base and shoulder column",
            0,
            [0.0, 0.0, 0.1],
            next_origin(0),
            0.09,
        );
        column.on_table = true;
        Self {
            capsules: vec![
                // Nearest the hand first: most collisions are found there.
                seg("wrist offset (link 6)", 6, o, next_origin(6), 0.055),
                seg("wrist housing (joint 6)", 6, w0, w1, 0.06),
                seg("forearm (link 4-5)", 4, o, next_origin(4), 0.06),
                seg("elbow housing (joint 4)", 4, e0, e1, 0.065),
                seg("elbow offset (link 3)", 3, o, next_origin(3), 0.065),
                seg("upper arm (link 2)", 2, o, next_origin(2), 0.065),
                seg("shoulder housing (joint 2)", 2, s0, s1, 0.07),
                column,
            ],
            margin: 0.01,
            sample_spacing: 0.012,
        }
    }
}

/// Where the arm touches something.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArmContact {
    /// The capsule's name.
    pub link: String,
    /// The occupied sample (world).
    pub position: [f64; 3],
    /// The table, not an object.
    pub table: bool,
}

/// An [`ArmModel`] sampled once: each capsule's lattice points in its own frame.
#[derive(Clone, Debug)]
pub struct ArmSamples {
    capsules: Vec<(Capsule, Vec<Point3<f64>>)>,
}

impl ArmSamples {
    /// Sample `model` (radii + margin). A spacing below 1 mm is raised to 1 mm.
    pub fn new(model: &ArmModel) -> Self {
        let s = model.sample_spacing.max(1e-3);
        let capsules = model
            .capsules
            .iter()
            .map(|c| (c.clone(), capsule_points(c, c.radius + model.margin, s)))
            .collect();
        Self { capsules }
    }

    /// Samples in all.
    pub fn len(&self) -> usize {
        self.capsules.iter().map(|(_, p)| p.len()).sum()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The first contact of the arm at `q` (base mounted at `world_from_base`) with the scene's
    /// occupancy or its table (samples below `table_clearance` above it; the base column is
    /// exempt). Occupancy inside `ignore` (world min/max: the grasped object) does not count.
    pub fn contact(
        &self,
        scene: &dyn SceneGeometry,
        q: &Joints,
        world_from_base: &Isometry3<f64>,
        table_clearance: f64,
        ignore: Option<&(Point3<f64>, Point3<f64>)>,
    ) -> Option<ArmContact> {
        let frames = chain_frames(q, world_from_base);
        let table = scene.table();
        for (cap, pts) in &self.capsules {
            let f = frames.get(cap.frame)?;
            for p in pts {
                let w = f * p;
                if !cap.on_table {
                    if let Some(t) = &table {
                        if t.height(&w) < table_clearance {
                            return Some(ArmContact {
                                link: cap.name.clone(),
                                position: [w.x, w.y, w.z],
                                table: true,
                            });
                        }
                    }
                }
                if ignore.is_some_and(|(lo, hi)| (0..3).all(|k| w[k] >= lo[k] && w[k] <= hi[k])) {
                    continue;
                }
                if scene.occupied(&w) {
                    return Some(ArmContact {
                        link: cap.name.clone(),
                        position: [w.x, w.y, w.z],
                        table: false,
                    });
                }
            }
        }
        None
    }
}

/// `world_from_frame` for the chain's frames: 0 the base, 1..=7 the joints, 8 the flange.
pub fn chain_frames(q: &Joints, world_from_base: &Isometry3<f64>) -> [Isometry3<f64>; DOF + 2] {
    let links = panda::link_frames(q);
    let mut out = [*world_from_base; DOF + 2];
    for (k, l) in links.iter().enumerate() {
        out[k + 1] = world_from_base * l;
    }
    out
}

/// Lattice points at spacing `s` inside the capsule `c` with radius `r` (its frame).
fn capsule_points(c: &Capsule, r: f64, s: f64) -> Vec<Point3<f64>> {
    let a = Vector3::from(c.a);
    let b = Vector3::from(c.b);
    let lo = a.inf(&b) - Vector3::repeat(r);
    let hi = a.sup(&b) + Vector3::repeat(r);
    let n: [usize; 3] = std::array::from_fn(|k| ((hi[k] - lo[k]) / s).ceil() as usize);
    let ab = b - a;
    let len2 = ab.norm_squared();
    let mut out = Vec::new();
    for i in 0..=n[0] {
        for j in 0..=n[1] {
            for k in 0..=n[2] {
                let p = lo + Vector3::new(i as f64, j as f64, k as f64) * s;
                let t = if len2 > 0.0 {
                    ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                if (p - (a + ab * t)).norm() <= r {
                    out.push(Point3::from(p));
                }
            }
        }
    }
    // The segment itself, so a capsule thinner than the spacing is still sampled.
    let steps = (ab.norm() / s).ceil().max(1.0) as usize;
    out.extend((0..=steps).map(|i| Point3::from(a + ab * (i as f64 / steps as f64))));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{AnalyticScene, Shape};

    fn scene(shapes: Vec<Shape>, table_z: Option<f64>) -> AnalyticScene {
        AnalyticScene {
            names: shapes.iter().map(|_| "x".into()).collect(),
            shapes,
            table_z,
        }
    }

    #[test]
    fn skeleton_ends_meet_the_next_joint_origin() {
        // The segment end in frame i, mapped by frame i, is frame i+1's origin.
        let q = [0.3, -0.5, 0.2, -2.0, 0.4, 1.9, 0.7];
        let f = chain_frames(&q, &Isometry3::identity());
        for i in 0..=DOF {
            let p = f[i] * Point3::from(next_origin(i));
            let o = f[i + 1].translation.vector;
            assert!((p.coords - o).norm() < 1e-12, "frame {i}: {p} vs {o}");
        }
    }

    #[test]
    fn capsule_lattice_stays_inside_and_fills_it() {
        let c = Capsule {
            name: "c".into(),
            frame: 0,
            a: [0.0, 0.0, 0.0],
            b: [0.0, 0.0, 0.2],
            radius: 0.05,
            on_table: false,
        };
        let pts = capsule_points(&c, 0.05, 0.01);
        assert!(pts.iter().all(|p| {
            let t = p.z.clamp(0.0, 0.2);
            (p.coords - Vector3::new(0.0, 0.0, t)).norm() <= 0.05 + 1e-12
        }));
        // Volume pi r^2 h + 4/3 pi r^3 = 2.09e-3 m^3 at 1e-6 m^3 per sample: about 2094.
        let n = pts.len() as f64;
        assert!((1700.0..2600.0).contains(&n), "{n} samples");
    }

    #[test]
    fn ready_pose_is_free_and_a_box_at_the_elbow_is_found() {
        let arm = ArmSamples::new(&ArmModel::default());
        let q = panda::Q_READY;
        let base = Isometry3::identity();
        let empty = scene(vec![], Some(0.0));
        assert_eq!(arm.contact(&empty, &q, &base, 0.0, None), None);
        // A 4 cm cube around the elbow joint's origin (frame 4).
        let elbow = chain_frames(&q, &base)[4].translation.vector;
        let blocked = scene(
            vec![Shape::Box {
                center: Point3::from(elbow),
                half: Vector3::repeat(0.02),
                yaw: 0.0,
            }],
            Some(0.0),
        );
        let c = arm
            .contact(&blocked, &q, &base, 0.0, None)
            .expect("contact");
        assert!(!c.table);
        assert!(
            c.link.contains("elbow") || c.link.contains("forearm"),
            "{}",
            c.link
        );
        // The same box 0.3 m away from every link is not.
        let away = scene(
            vec![Shape::Box {
                center: Point3::new(0.0, 0.6, 0.1),
                half: Vector3::repeat(0.02),
                yaw: 0.0,
            }],
            Some(0.0),
        );
        assert_eq!(arm.contact(&away, &q, &base, 0.0, None), None);
        // Ignoring the box around the elbow frees it again.
        let lo = Point3::from(elbow - Vector3::repeat(0.03));
        let hi = Point3::from(elbow + Vector3::repeat(0.03));
        assert_eq!(arm.contact(&blocked, &q, &base, 0.0, Some(&(lo, hi))), None);
    }

    #[test]
    fn the_column_stands_on_the_table_but_a_low_wrist_hits_it() {
        let arm = ArmSamples::new(&ArmModel::default());
        let base = Isometry3::identity();
        let t = scene(vec![], Some(0.0));
        // Ready: the column touches z = 0 (exempt), nothing else is below 0.2 m.
        assert_eq!(arm.contact(&t, &panda::Q_READY, &base, 0.0, None), None);
        // The same arm with the table raised to the wrist's height.
        let wrist_z = chain_frames(&panda::Q_READY, &base)[6].translation.z;
        let high = scene(vec![], Some(wrist_z));
        let c = arm
            .contact(&high, &panda::Q_READY, &base, 0.0, None)
            .expect("table");
        assert!(c.table, "{c:?}");
    }
}
