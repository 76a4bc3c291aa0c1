//! Parallel-jaw grasp candidates for the Franka Hand around a grounded region.
//!
//! Antipodal sampling in the spirit of the grasp-point detection the paper's robot experiment
//! calls for (the paper hard-codes the object position and leaves automatic grasp points to
//! future work): for each target surface point `p1` with outward normal `n1`, march through
//! the occupancy along `-n1` to the far side `p2`; when `|p2 - p1|` fits the hand's 0.08 m
//! opening and both normals lie inside the friction cone, the pair is a contact pair. Around
//! the closing axis, approach directions are sampled; each candidate is scored by relevancy,
//! antipodal quality, top-down preference and clearance, then checked for collision of the
//! hand model (palm, two fingers, wrist) with the scene and the table, and for reachability by
//! the Panda's inverse kinematics.
//!
//! Hand frame = the Panda TCP frame (`panda::EndFrame::Tcp`): z is the approach direction
//! (out of the flange, toward the object), y the closing direction of the fingers.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::arm::{ArmModel, ArmSamples};
use crate::error::GraspError;
use crate::panda::{self, EndFrame, IkOptions, IkSolution, Joints};
use crate::scene::{Plane, SceneGeometry, TargetPoint};

/// Franka Hand maximum opening between the fingers (m), Franka Hand datasheet.
pub const MAX_OPENING: f64 = 0.08;

/// A box of the hand's collision model, in the TCP frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandBox {
    /// Lower corner (m, TCP frame).
    pub min: [f64; 3],
    /// Upper corner (m, TCP frame).
    pub max: [f64; 3],
}

/// Simple collision model of the Franka Hand (approximate dimensions of the hand body and the
/// standard fingers, padded a few millimetres).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct HandModel {
    /// Finger thickness along the closing axis y (m).
    pub finger_thickness: f64,
    /// Finger width along x (m).
    pub finger_width: f64,
    /// How far the fingertips reach past the TCP along z (m).
    pub finger_tip: f64,
    /// Finger length from the palm to the TCP (m).
    pub finger_length: f64,
    /// Palm (hand body) extents: x, y (across the jaw), z (height) (m).
    pub palm: [f64; 3],
    /// Wrist / flange block above the palm: half width (m) and height (m).
    pub wrist: [f64; 2],
    /// Spacing of the sample points on the boxes' surfaces (m).
    pub sample_spacing: f64,
}

impl Default for HandModel {
    fn default() -> Self {
        Self {
            finger_thickness: 0.012,
            finger_width: 0.022,
            finger_tip: 0.008,
            finger_length: 0.046,
            palm: [0.066, 0.206, 0.062],
            wrist: [0.045, 0.10],
            sample_spacing: 0.006,
        }
    }
}

impl HandModel {
    /// The boxes at a given opening (finger gap, m), inflated by `margin`.
    pub fn boxes(&self, opening: f64, margin: f64) -> Vec<HandBox> {
        let g = 0.5 * opening;
        let fx = 0.5 * self.finger_width;
        let z_palm = -self.finger_length;
        let [px, py, pz] = self.palm;
        let mut b = vec![
            // Fingers at y = +-(g .. g + thickness).
            HandBox {
                min: [-fx, g, z_palm],
                max: [fx, g + self.finger_thickness, self.finger_tip],
            },
            HandBox {
                min: [-fx, -g - self.finger_thickness, z_palm],
                max: [fx, -g, self.finger_tip],
            },
            // Palm.
            HandBox {
                min: [-0.5 * px, -0.5 * py, z_palm - pz],
                max: [0.5 * px, 0.5 * py, z_palm],
            },
            // Wrist.
            HandBox {
                min: [-self.wrist[0], -self.wrist[0], z_palm - pz - self.wrist[1]],
                max: [self.wrist[0], self.wrist[0], z_palm - pz],
            },
        ];
        for hb in &mut b {
            for k in 0..3 {
                hb.min[k] -= margin;
                hb.max[k] += margin;
            }
        }
        // Keep the inflated fingers off the object between them.
        b[0].min[1] = g;
        b[1].max[1] = -g;
        b
    }

    /// Sample points on the surfaces and through the inside of the boxes (TCP frame).
    pub fn sample_points(&self, opening: f64, margin: f64) -> Vec<Point3<f64>> {
        let samples = HandSamples::new(self, margin);
        let mut out = Vec::new();
        samples.for_each(opening, |p| {
            out.push(p);
            false
        });
        out
    }
}

/// The hand model's sample points at zero opening, split by part, so that any opening is a
/// shift of the finger points (no allocation per candidate).
#[derive(Clone, Debug)]
pub struct HandSamples {
    /// Points of the palm and wrist (TCP frame).
    pub body: Vec<Point3<f64>>,
    /// Points of the +y finger at zero opening.
    pub finger_pos: Vec<Point3<f64>>,
    /// Points of the -y finger at zero opening.
    pub finger_neg: Vec<Point3<f64>>,
}

impl HandSamples {
    /// Sample `hand` inflated by `margin`.
    pub fn new(hand: &HandModel, margin: f64) -> Self {
        let boxes = hand.boxes(0.0, margin);
        Self {
            finger_pos: box_points(&boxes[0], hand.sample_spacing),
            finger_neg: box_points(&boxes[1], hand.sample_spacing),
            body: boxes[2..]
                .iter()
                .flat_map(|b| box_points(b, hand.sample_spacing))
                .collect(),
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.body.len() + self.finger_pos.len() + self.finger_neg.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Calls `f` on every point at `opening` (TCP frame) until it returns true; returns
    /// whether it did.
    pub fn for_each(&self, opening: f64, mut f: impl FnMut(Point3<f64>) -> bool) -> bool {
        let g = Vector3::new(0.0, 0.5 * opening, 0.0);
        self.body.iter().any(|p| f(*p))
            || self.finger_pos.iter().any(|p| f(p + g))
            || self.finger_neg.iter().any(|p| f(p - g))
    }
}

fn box_points(b: &HandBox, s: f64) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    {
        let n: [usize; 3] =
            std::array::from_fn(|k| (((b.max[k] - b.min[k]) / s).ceil() as usize).max(1));
        for i in 0..=n[0] {
            for j in 0..=n[1] {
                for k in 0..=n[2] {
                    // Surface of the box plus a coarse interior lattice.
                    let on_surface =
                        i == 0 || j == 0 || k == 0 || i == n[0] || j == n[1] || k == n[2];
                    if !on_surface && (i + j + k) % 3 != 0 {
                        continue;
                    }
                    let f = |idx: usize, axis: usize| {
                        b.min[axis] + (b.max[axis] - b.min[axis]) * idx as f64 / n[axis] as f64
                    };
                    out.push(Point3::new(f(i, 0), f(j, 1), f(k, 2)));
                }
            }
        }
    }
    out
}

/// Grasp planner settings.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct GraspConfig {
    /// Number of grasps returned.
    pub top_k: usize,
    /// At most this many target points seed contact pairs (highest relevancy first).
    pub max_seed_points: usize,
    /// Approach directions sampled around each closing axis.
    pub approaches: usize,
    /// Closing directions tilted from a contact's inward normal by half the friction cone,
    /// tried besides the normal itself (and its horizontal part on side faces): 0 tries the
    /// normal only.
    pub closing_tilts: usize,
    /// When fewer target points than `max_seed_points` arrive, the surface of the scene within
    /// this distance of them (m) joins the target (see [`densify_target`]); 0 turns it off.
    pub densify_radius: f64,
    /// Lattice spacing of that surface (m).
    pub densify_spacing: f64,
    /// When the target yields no feasible grasp, the surface within this distance of it (m)
    /// joins the target and planning runs once more (0: off). A grounding that covers only
    /// the top of a low object (a banana, a toy airplane lying on the table: contact pairs
    /// across its top and the table, or across a wing) then also seeds pairs on its sides;
    /// the added points carry the relevancy of their nearest target point, so grasps near
    /// the grounding still rank first. [`plan_grasps_widened`] says when it was used.
    pub widen_radius: f64,
    /// Friction coefficient of the contacts (cone half-angle `atan(mu)`).
    pub friction: f64,
    /// Minimum object width between the contacts (m).
    pub min_width: f64,
    /// Extra opening beyond the object width when approaching (m), capped at 0.08; when the
    /// hand collides at that opening, the full 0.08 m is tried.
    pub opening_margin: f64,
    /// Step of the march through the occupancy to the far contact (m).
    pub march_step: f64,
    /// Target points are first moved along their normal onto the occupancy boundary, by at
    /// most this distance (m); points farther from it seed nothing. A grounding sampled on a
    /// surface that differs slightly from the occupancy's (σ1 iso-surface, another threshold,
    /// depth noise) still seeds contacts at the occupancy's own surface.
    pub surface_snap: f64,
    /// Fingertips must stay this far above the table (m).
    pub table_clearance: f64,
    /// Safety margin (m): the hand model is inflated by this much for the collision check, for
    /// a reconstruction that places surfaces a few millimetres off. 0 by default: the approach
    /// opening already leaves 1 cm on either side of the object, and on the grasp benchmark
    /// (seeds 0, 22-24, 2026-12-17) 2 mm and 4 mm lost two of 20 object grasps (a toy
    /// airplane, a box: floaters and a bumpy table slab close to them) and gained none.
    pub collision_margin: f64,
    /// Inflation of the hand model for the clearance score (m).
    pub clearance_margin: f64,
    /// Candidates (best first by the geometric score) passed to collision and IK checks.
    pub max_checked: usize,
    /// Score weight of relevancy (normalised over the target points).
    pub w_relevancy: f64,
    /// Score weight of antipodal quality.
    pub w_antipodal: f64,
    /// Score weight of the clearance.
    pub w_clearance: f64,
    /// Score weight of approaching from above.
    pub w_top_down: f64,
    /// Score weight of the contact patch (see `patch`).
    pub w_patch: f64,
    /// Finger pad size (m): across the finger (TCP x) and along it (TCP z), centred on the
    /// contact. The contact patch is the fraction of the pad that lies on the solid
    /// `patch_depth` inside the surface, the smaller of the two fingers'.
    pub pad: [f64; 2],
    /// Depth below the surface at which the pad's overlap with the solid is measured (m).
    pub patch_depth: f64,
    /// The TCP may slide up to this far (m) deeper along the approach, in
    /// [`DEEPEN_STEPS`] steps, to the depth where the contact patch is largest: a pair
    /// found at the top of a wall (a bowl's rim, a box's top edge) is then held by the pads'
    /// middle instead of their edge (0: off). 6 mm gained grasps on ten held-out seeds, 12 mm
    /// lost some (docs/BENCHMARKS.md, "The grasp slid deeper").
    pub max_deepen: f64,
    /// Distances (m) the hand is pulled back along the approach when it collides at the
    /// contacts' depth, tried in order (0 first): a shallower grasp. At most about half the
    /// pad length, so the contacts stay on the pads.
    pub depth_backoffs: Vec<f64>,
    /// Candidates whose contact patch is below this fraction are dropped (a pinch on a thin
    /// edge or a sliver of the reconstruction).
    pub min_patch: f64,
    /// The arm's collision model (base to flange), checked at the grasp's joint solution and
    /// along the motion; an empty `capsules` list turns the check off.
    pub arm: ArmModel,
    /// Reject approaches whose direction points upward by more than this (dot with +z).
    pub max_upward_approach: f64,
    /// Inverse kinematics settings used for reachability.
    pub ik: IkOptions,
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            top_k: 5,
            max_seed_points: 400,
            approaches: 12,
            closing_tilts: 4,
            densify_radius: 0.01,
            densify_spacing: 0.004,
            widen_radius: 0.05,
            friction: 0.5,
            min_width: 0.004,
            opening_margin: 0.02,
            march_step: 0.001,
            surface_snap: 0.01,
            table_clearance: 0.005,
            collision_margin: 0.0,
            clearance_margin: 0.01,
            max_checked: 300,
            w_relevancy: 1.0,
            w_antipodal: 1.0,
            w_clearance: 0.5,
            w_top_down: 0.5,
            w_patch: 1.0,
            pad: [0.018, 0.02],
            patch_depth: 0.002,
            max_deepen: 0.006,
            min_patch: 0.15,
            depth_backoffs: vec![0.0, 0.004, 0.008],
            arm: ArmModel::default(),
            max_upward_approach: 0.2,
            ik: IkOptions {
                seeds: 12,
                ..IkOptions::default()
            },
        }
    }
}

/// One 6-DoF grasp.
#[derive(Clone, Debug, Serialize)]
pub struct Grasp {
    /// Pose of the hand TCP in the world.
    pub world_from_tcp: Isometry3<f64>,
    /// Pose of the hand TCP in the robot base (`panda_link0`).
    pub base_from_tcp: Isometry3<f64>,
    /// Object width between the contacts (m), what the hand closes to.
    pub width: f64,
    /// Finger opening on approach (m), at most 0.08.
    pub opening: f64,
    /// The two contacts (world).
    pub contacts: [Point3<f64>; 2],
    /// Total score (higher is better).
    pub score: f64,
    /// Normalised relevancy of the seeding point, in [0, 1].
    pub relevancy: f64,
    /// Antipodal quality in [0, 1] (1: both normals along the closing axis).
    pub antipodal: f64,
    /// Fraction of the inflated hand model's samples that are free, in [0, 1].
    pub clearance: f64,
    /// How much the approach points down, in [0, 1].
    pub top_down: f64,
    /// Contact patch in [0, 1]: the fraction of the finger pads on the solid (the smaller
    /// finger's); a pinch on a thin edge scores low.
    pub patch: f64,
    /// The arm configuration reaching it (collision-free for the arm model).
    pub ik: IkSolution,
}

#[derive(Clone, Copy)]
struct Candidate {
    world_from_tcp: Isometry3<f64>,
    width: f64,
    contacts: [Point3<f64>; 2],
    relevancy: f64,
    antipodal: f64,
    top_down: f64,
    patch: f64,
    pre_score: f64,
}

/// Whether the hand at `world_from_tcp` with the given opening collides with the scene or the
/// table. `ignore` skips occupied samples inside a box (used for the grasped object on lift).
pub fn hand_collides(
    scene: &dyn SceneGeometry,
    hand: &HandSamples,
    opening: f64,
    world_from_tcp: &Isometry3<f64>,
    table_clearance: f64,
    ignore: Option<&(Point3<f64>, Point3<f64>)>,
) -> bool {
    let table = scene.table();
    hand.for_each(opening, |p| {
        let w = world_from_tcp * p;
        if let Some(t) = &table {
            if t.height(&w) < table_clearance {
                return true;
            }
        }
        if let Some((lo, hi)) = ignore {
            if (0..3).all(|k| w[k] >= lo[k] && w[k] <= hi[k]) {
                return false;
            }
        }
        scene.occupied(&w)
    })
}

fn free_fraction(
    scene: &dyn SceneGeometry,
    hand: &HandSamples,
    opening: f64,
    pose: &Isometry3<f64>,
    table_clearance: f64,
) -> f64 {
    if hand.is_empty() {
        return 1.0;
    }
    let table = scene.table();
    let mut free = 0usize;
    hand.for_each(opening, |p| {
        let w = pose * p;
        if table
            .as_ref()
            .is_none_or(|t| t.height(&w) >= table_clearance)
            && !scene.occupied(&w)
        {
            free += 1;
        }
        false
    });
    free as f64 / hand.len() as f64
}

/// The TCP pose with approach `z` and closing axis `y` (orthonormalised) at `center`.
fn tcp_pose(center: &Point3<f64>, y: &Vector3<f64>, z: &Vector3<f64>) -> Isometry3<f64> {
    let x = y.cross(z).normalize();
    let z = x.cross(y).normalize();
    let rot = Rotation3::from_basis_unchecked(&[x, *y, z]);
    Isometry3::from_parts(
        Translation3::from(center.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Occupied and above the table plane: the solid of the objects. A radiance field's occupancy
/// holds the table slab too, and an object lying on it must not seem to continue into it
/// (a march from a banana's top would close the jaw on banana plus table). "Above" is more
/// than `above` (the fingertips' table clearance): the reconstructed slab's top lies a few
/// millimetres off the calibrated plane, and nothing that low can be pinched anyway.
fn object_solid(
    scene: &dyn SceneGeometry,
    table: Option<&Plane>,
    above: f64,
    p: &Point3<f64>,
) -> bool {
    table.is_none_or(|t| t.height(p) > above) && scene.occupied(p)
}

/// Moves `p` along its outward normal `n` onto the occupancy boundary (the midpoint of the
/// last occupied and the first free step), at most `cfg.surface_snap` away.
fn snap_to_surface(
    scene: &dyn SceneGeometry,
    p: &Point3<f64>,
    n: &Vector3<f64>,
    cfg: &GraspConfig,
) -> Option<Point3<f64>> {
    let table = scene.table();
    let inside = object_solid(scene, table.as_ref(), cfg.table_clearance, p);
    // Inside: walk out along n until free; outside: walk in along -n until occupied.
    let dir = if inside { *n } else { -n };
    let steps = (cfg.surface_snap / cfg.march_step).ceil() as usize;
    (1..=steps.max(1)).find_map(|k| {
        let q = p + dir * (k as f64 * cfg.march_step);
        (object_solid(scene, table.as_ref(), cfg.table_clearance, &q) != inside)
            .then(|| p + dir * ((k as f64 - 0.5) * cfg.march_step))
    })
}

fn candidates_from(
    scene: &dyn SceneGeometry,
    p0: &Point3<f64>,
    relevancy: f64,
    cfg: &GraspConfig,
    out: &mut Vec<Candidate>,
) {
    let Some(n0) = scene.surface_normal(p0) else {
        return;
    };
    if n0.norm() < 0.5 {
        return;
    }
    let Some(p1) = snap_to_surface(scene, p0, &n0.normalize(), cfg) else {
        return;
    };
    let p1 = &p1;
    let Some(n1) = scene.surface_normal(p1) else {
        return;
    };
    if n1.norm() < 0.5 {
        return;
    }
    let a = -n1.normalize();
    // March inside the solid along a until it is left: the far contact. A surface known to a
    // voxel has noisy normals, and its chord along one of them may run into the table or
    // past the hand's opening: the other closing directions (see `closing_directions`) give
    // the same contact more chances; `push_pair` still checks both friction cones.
    let table = scene.table();
    for (k, a) in closing_directions(&a, cfg).into_iter().enumerate() {
        if k > 0 {
            if let March::Exit(p2) = march_through(scene, table.as_ref(), p1, &a, cfg) {
                push_pair(scene, p1, &p2, relevancy, cfg, out);
            }
        }
    }
    match march_through(scene, table.as_ref(), p1, &a, cfg) {
        March::Exit(p2) => push_pair(scene, p1, &p2, relevancy, cfg, out),
        March::Table(depth) => {
            // An object lying on the table, seen from above: the jaw cannot close through
            // it and the table. Close across it instead, at half its height under the
            // point, along directions perpendicular to the normal.
            if depth < 2.0 * cfg.table_clearance {
                return;
            }
            let mid = p1 + a * (0.5 * depth);
            let (u, v) = perpendicular_basis(&a);
            for i in 0..ACROSS_DIRECTIONS {
                let th = i as f64 / ACROSS_DIRECTIONS as f64 * std::f64::consts::PI;
                let d = u * th.cos() + v * th.sin();
                let (March::Exit(q1), March::Exit(q2)) = (
                    march_through(scene, table.as_ref(), &mid, &-d, cfg),
                    march_through(scene, table.as_ref(), &mid, &d, cfg),
                ) else {
                    continue;
                };
                push_pair(scene, &q1, &q2, relevancy, cfg, out);
            }
        }
        March::Nothing => {}
    }
}

/// Whether the hand of `c` clears the table (by `cfg.table_clearance`) at some depth back-off
/// and opening that the collision check tries: the table test of [`hand_collides`] on the
/// corners of the hand's boxes, which are among its sample points.
fn clears_table(hand: &HandModel, c: &Candidate, table: &Plane, cfg: &GraspConfig) -> bool {
    let nominal = approach_opening(c.width, cfg);
    cfg.depth_backoffs.iter().any(|&d| {
        let pose = c.world_from_tcp * Translation3::new(0.0, 0.0, -d);
        [nominal, MAX_OPENING]
            .into_iter()
            .filter(|&o| o >= nominal)
            .any(|o| {
                hand.boxes(o, cfg.collision_margin).iter().all(|b| {
                    (0..8).all(|k| {
                        let corner = Point3::new(
                            if k & 1 == 0 { b.min[0] } else { b.max[0] },
                            if k & 2 == 0 { b.min[1] } else { b.max[1] },
                            if k & 4 == 0 { b.min[2] } else { b.max[2] },
                        );
                        table.height(&(pose * corner)) >= cfg.table_clearance
                    })
                })
            })
    })
}

/// The closing directions tried from one contact whose inward normal is `a` (unit): `a`
/// itself first, then, for a side face (`a` within 45 degrees of horizontal), `a` made
/// horizontal (an upright object is held across, and the approach from above stays free),
/// then `cfg.closing_tilts` directions tilted from `a` by half the friction cone.
fn closing_directions(a: &Vector3<f64>, cfg: &GraspConfig) -> Vec<Vector3<f64>> {
    let mut dirs = vec![*a];
    let flat = Vector3::new(a.x, a.y, 0.0);
    if a.z.abs() < std::f64::consts::FRAC_1_SQRT_2 && flat.norm() > 1e-6 {
        let flat = flat.normalize();
        if flat.dot(a) < 1.0 - 1e-6 {
            dirs.push(flat);
        }
    }
    let tilt = 0.5 * cfg.friction.atan();
    let (u, v) = perpendicular_basis(a);
    for i in 0..cfg.closing_tilts {
        let th = i as f64 / cfg.closing_tilts as f64 * std::f64::consts::TAU;
        let off = u * th.cos() + v * th.sin();
        dirs.push((a * tilt.cos() + off * tilt.sin()).normalize());
    }
    dirs
}

/// Two unit vectors perpendicular to the unit vector `a` and to each other.
fn perpendicular_basis(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if a.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let u = a.cross(&helper).normalize();
    (u, a.cross(&u).normalize())
}

/// Closing directions tried across an object lying on the table (half a turn).
const ACROSS_DIRECTIONS: usize = 8;

/// How a march through the solid ended.
enum March {
    /// Left the solid here (the far contact).
    Exit(Point3<f64>),
    /// Ran into the table after this distance inside the object.
    Table(f64),
    /// Not in a solid, or no exit within the hand's opening.
    Nothing,
}

/// Marches from `p` along `a` through the objects' solid until it is left. A start that is not
/// in the solid within three steps, a march that runs into the table, or one longer than the
/// hand's opening gives no exit.
fn march_through(
    scene: &dyn SceneGeometry,
    table: Option<&Plane>,
    p: &Point3<f64>,
    a: &Vector3<f64>,
    cfg: &GraspConfig,
) -> March {
    let max_steps = ((MAX_OPENING + 0.01) / cfg.march_step).ceil() as usize;
    let mut inside_seen = false;
    for k in 1..=max_steps {
        let q = p + a * (k as f64 * cfg.march_step);
        if object_solid(scene, table, cfg.table_clearance, &q) {
            inside_seen = true;
        } else if scene.occupied(&q) {
            // The object rests on the table: the jaw cannot close there.
            return March::Table(k as f64 * cfg.march_step);
        } else if inside_seen {
            return March::Exit(p + a * ((k as f64 - 0.5) * cfg.march_step));
        } else if k > 3 {
            return March::Nothing; // the normal does not point out of a solid here
        }
    }
    March::Nothing
}

/// The candidates of the contact pair `p1`, `p2` (the jaw closing from `p1` toward `p2`): width
/// and friction-cone checks on the surface normals there, then approach directions around the
/// closing axis, each with its contact patch.
fn push_pair(
    scene: &dyn SceneGeometry,
    p1: &Point3<f64>,
    p2: &Point3<f64>,
    relevancy: f64,
    cfg: &GraspConfig,
    out: &mut Vec<Candidate>,
) {
    let width = (p2 - p1).norm();
    if width < cfg.min_width || width > MAX_OPENING {
        return;
    }
    let a = (p2 - p1) / width;
    let (Some(n1), Some(n2)) = (scene.surface_normal(p1), scene.surface_normal(p2)) else {
        return;
    };
    if n1.norm() < 0.5 || n2.norm() < 0.5 {
        return;
    }
    // Friction cone: the closing axis must lie within atan(mu) of both normals.
    let cone = cfg.friction.atan();
    let ang1 = (-n1.normalize()).dot(&a).clamp(-1.0, 1.0).acos();
    let ang2 = n2.normalize().dot(&a).clamp(-1.0, 1.0).acos();
    let worst = ang1.max(ang2);
    if worst > cone {
        return;
    }
    let antipodal = 1.0 - worst / cone;
    let center = Point3::from((p1.coords + p2.coords) * 0.5);
    // Approach directions perpendicular to the closing axis.
    let (u, v) = perpendicular_basis(&a);
    for i in 0..cfg.approaches {
        let th = i as f64 / cfg.approaches as f64 * std::f64::consts::TAU;
        let z = u * th.cos() + v * th.sin();
        if z.z > cfg.max_upward_approach {
            continue;
        }
        let top_down = (-z.z).max(0.0);
        let (pose, patch) = deepen(scene, &tcp_pose(&center, &a, &z), [p1, p2], cfg);
        if patch < cfg.min_patch {
            continue;
        }
        let pre_score = cfg.w_relevancy * relevancy
            + cfg.w_antipodal * antipodal
            + cfg.w_top_down * top_down
            + cfg.w_patch * patch;
        out.push(Candidate {
            world_from_tcp: pose,
            width,
            contacts: [*p1, *p2],
            relevancy,
            antipodal,
            top_down,
            patch,
            pre_score,
        });
    }
}

/// Depths tried between 0 and [`GraspConfig::max_deepen`] (the first at a third of it).
pub const DEEPEN_STEPS: usize = 3;

/// The grasp at `world_from_tcp` slid deeper along its approach (the TCP's z) by up to
/// [`GraspConfig::max_deepen`], to the depth of [`DEEPEN_STEPS`] with the largest
/// [`contact_patch`] (the shallowest of equals); returns the pose and its patch. A pair found
/// at the top edge of a wall has half the pad above it; a few millimetres deeper the pad's
/// middle holds the wall. The hand's collision check comes later and backs off as needed.
pub fn deepen(
    scene: &dyn SceneGeometry,
    world_from_tcp: &Isometry3<f64>,
    contacts: [&Point3<f64>; 2],
    cfg: &GraspConfig,
) -> (Isometry3<f64>, f64) {
    let mut best = (
        *world_from_tcp,
        contact_patch(scene, world_from_tcp, contacts, cfg),
    );
    if !(cfg.max_deepen > 0.0 && cfg.max_deepen.is_finite()) {
        return best;
    }
    let z = world_from_tcp.rotation * Vector3::z();
    for k in 1..=DEEPEN_STEPS {
        if best.1 >= 1.0 {
            break;
        }
        let d = cfg.max_deepen * k as f64 / DEEPEN_STEPS as f64;
        let deeper = Translation3::from(z * d) * world_from_tcp;
        let patch = contact_patch(scene, &deeper, contacts, cfg);
        if patch > best.1 {
            best = (deeper, patch);
        }
    }
    best
}

/// Samples per side of the pad lattice of [`contact_patch`].
const PAD_SAMPLES: usize = 6;

/// The contact patch of a grasp at `world_from_tcp` with contacts `[p1, p2]` (either order): for each contact, the pad (`cfg.pad`, spanned by the TCP's
/// x and z axes) is moved `cfg.patch_depth` into the solid along the closing axis and sampled
/// on a lattice; the patch is the smaller of the two occupied fractions, in [0, 1]. A flat face
/// under the whole pad gives 1; a rod or an edge as thin as a fifth of the pad about 0.2.
pub fn contact_patch(
    scene: &dyn SceneGeometry,
    world_from_tcp: &Isometry3<f64>,
    contacts: [&Point3<f64>; 2],
    cfg: &GraspConfig,
) -> f64 {
    let x = world_from_tcp.rotation * Vector3::x();
    let z = world_from_tcp.rotation * Vector3::z();
    let centre = world_from_tcp.translation.vector;
    let n = PAD_SAMPLES;
    let at = |i: usize| (i as f64 + 0.5) / n as f64 - 0.5;
    let mut worst: f64 = 1.0;
    for c in contacts {
        // The pad is fixed to the finger: centred at the TCP's depth along the approach, at
        // the contact's place across it; into the solid is toward the TCP across the jaw.
        let along = z * (centre - c.coords).dot(&z);
        let inward = centre - c.coords - along;
        let len = inward.norm();
        if len < 1e-9 {
            return 0.0;
        }
        let base = c + along + inward * (cfg.patch_depth.min(len) / len);
        let mut hits = 0usize;
        for i in 0..n {
            for j in 0..n {
                let p = base + x * (at(i) * cfg.pad[0]) + z * (at(j) * cfg.pad[1]);
                if scene.occupied(&p) {
                    hits += 1;
                }
            }
        }
        worst = worst.min(hits as f64 / (n * n) as f64);
    }
    worst
}

/// Seeds of the inverse kinematics tried when the first arm configuration collides: the ready
/// pose with the elbow swung to either side (another branch of the redundant arm).
fn arm_seeds() -> [Joints; 3] {
    let mut a = panda::Q_READY;
    a[0] -= 0.5;
    a[2] += 0.9;
    let mut b = panda::Q_READY;
    b[0] += 0.5;
    b[2] -= 0.9;
    [panda::Q_READY, a, b]
}

/// The finger opening used to approach an object of `width`.
pub fn approach_opening(width: f64, cfg: &GraspConfig) -> f64 {
    (width + cfg.opening_margin).min(MAX_OPENING)
}

/// Plan the top-K grasps on `target` (world frame), collision-free with `scene` and its table
/// and reachable by the Panda mounted at `world_from_base`; best first.
pub fn plan_grasps(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    world_from_base: &Isometry3<f64>,
    hand: &HandModel,
    cfg: &GraspConfig,
) -> Result<Vec<Grasp>, GraspError> {
    plan_grasps_widened(scene, target, world_from_base, hand, cfg).map(|(g, _)| g)
}

/// [`plan_grasps`], also saying whether the target had to be widened by
/// [`GraspConfig::widen_radius`] (the error is the one of the target as given).
pub fn plan_grasps_widened(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    world_from_base: &Isometry3<f64>,
    hand: &HandModel,
    cfg: &GraspConfig,
) -> Result<(Vec<Grasp>, bool), GraspError> {
    if target.is_empty() {
        return Err(GraspError::NoTargetPoints);
    }
    let dense;
    let target = if target.len() < cfg.max_seed_points && cfg.densify_radius > 0.0 {
        dense = densify_target(scene, target, cfg, cfg.densify_radius);
        &dense[..]
    } else {
        target
    };
    let first = match plan_on(scene, target, world_from_base, hand, cfg) {
        Ok(g) => return Ok((g, false)),
        Err(e) => e,
    };
    if !(cfg.widen_radius > cfg.densify_radius && cfg.widen_radius.is_finite()) {
        return Err(first);
    }
    let wide = densify_target(scene, target, cfg, cfg.widen_radius);
    if wide.len() == target.len() {
        return Err(first);
    }
    plan_on(scene, &wide, world_from_base, hand, cfg)
        .map(|g| (g, true))
        .map_err(|_| first)
}

/// The planner proper on a target already densified.
fn plan_on(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    world_from_base: &Isometry3<f64>,
    hand: &HandModel,
    cfg: &GraspConfig,
) -> Result<Vec<Grasp>, GraspError> {
    let (rmin, rmax) = target
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
            (lo.min(t.relevancy), hi.max(t.relevancy))
        });
    let norm = |r: f64| {
        if rmax - rmin > 1e-12 {
            (r - rmin) / (rmax - rmin)
        } else {
            1.0
        }
    };
    let mut order: Vec<usize> = (0..target.len()).collect();
    order.sort_by(|&a, &b| target[b].relevancy.total_cmp(&target[a].relevancy));
    // Spread the seeds over the region: a stride through the relevancy ranking.
    let keep = (target.len() as f64 * 0.5)
        .ceil()
        .max(cfg.max_seed_points.min(target.len()) as f64) as usize;
    let pool = &order[..keep.min(order.len())];
    let stride = (pool.len() as f64 / cfg.max_seed_points.max(1) as f64).max(1.0);
    let seeds: Vec<usize> = (0..cfg.max_seed_points.min(pool.len()))
        .map(|i| pool[((i as f64 * stride) as usize).min(pool.len() - 1)])
        .collect();
    let mut cands: Vec<Candidate> = seeds
        .par_iter()
        .fold(Vec::new, |mut acc, &i| {
            candidates_from(
                scene,
                &target[i].position,
                norm(target[i].relevancy),
                cfg,
                &mut acc,
            );
            acc
        })
        .flatten()
        .collect();
    if cands.is_empty() {
        return Err(GraspError::NoContactPairs {
            seeds: seeds.len(),
            max_opening: MAX_OPENING,
        });
    }
    // The table part of the hand check, exact on the boxes' corners and cheap: candidates
    // whose hand reaches under the table at every depth and opening the check would try are
    // dropped before the best are chosen for the full check (a plate lying flat seeds hundreds
    // of pairs through itself, each with a finger under it, which would crowd out the pairs
    // across its edges).
    let before = cands.len();
    if let Some(table) = scene.table() {
        cands.retain(|c| clears_table(hand, c, &table, cfg));
    }
    let under_table = before - cands.len();
    if cands.is_empty() {
        return Err(GraspError::NoneFeasible {
            candidates: before,
            colliding: before,
            arm_colliding: 0,
            unreachable: 0,
        });
    }
    cands.sort_by(|a, b| b.pre_score.total_cmp(&a.pre_score));
    cands.truncate(cfg.max_checked);
    let base_from_world = world_from_base.inverse();
    let flip = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    let body = HandSamples::new(hand, cfg.collision_margin);
    let halo = HandSamples::new(hand, cfg.clearance_margin);
    let arm = ArmSamples::new(&cfg.arm);
    let seeds_ik = arm_seeds();
    enum Outcome {
        Collides,
        ArmCollides,
        Unreachable,
        Ok(Box<Grasp>),
    }
    let check = |c: &Candidate| -> Outcome {
        // The nominal opening first; when the fingers touch something there, the hand's full
        // opening (more room on both sides, for surfaces known only to a few millimetres);
        // then the same hand pulled back along the approach (a shallower grasp: an object
        // lying low on the table is held higher up, the fingertips clear of the table).
        let nominal = approach_opening(c.width, cfg);
        let Some((opening, world_from_tcp)) = cfg
            .depth_backoffs
            .iter()
            .map(|&d| c.world_from_tcp * Translation3::new(0.0, 0.0, -d))
            .flat_map(|pose| {
                [nominal, MAX_OPENING]
                    .into_iter()
                    .filter(move |&o| o >= nominal)
                    .map(move |o| (o, pose))
            })
            .find(|(o, pose)| !hand_collides(scene, &body, *o, pose, cfg.table_clearance, None))
        else {
            return Outcome::Collides;
        };
        let c = &Candidate {
            patch: if world_from_tcp == c.world_from_tcp {
                c.patch
            } else {
                contact_patch(
                    scene,
                    &world_from_tcp,
                    [&c.contacts[0], &c.contacts[1]],
                    cfg,
                )
            },
            world_from_tcp,
            ..*c
        };
        if c.patch < cfg.min_patch {
            return Outcome::Collides;
        }
        let clearance = free_fraction(
            scene,
            &halo,
            opening,
            &c.world_from_tcp,
            cfg.table_clearance,
        );
        // The hand is symmetric under a half turn about the approach: try both. When the
        // arm collides at a solution, other IK seeds (other branches) are tried.
        let mut best: Option<(Isometry3<f64>, IkSolution)> = None;
        let mut arm_hit = false;
        for pose in [c.world_from_tcp, c.world_from_tcp * flip] {
            let base_from_tcp = base_from_world * pose;
            for seed in &seeds_ik {
                let s = panda::ik(&base_from_tcp, EndFrame::Tcp, Some(seed), &cfg.ik);
                if !s.reachable {
                    // Every seed's search already ran through the same fallback seeds.
                    break;
                }
                if arm
                    .contact(scene, &s.q, world_from_base, cfg.table_clearance, None)
                    .is_some()
                {
                    arm_hit = true;
                    continue;
                }
                let cost = joint_distance(&s.q, &panda::Q_READY);
                if best
                    .as_ref()
                    .is_none_or(|(_, b)| cost < joint_distance(&b.q, &panda::Q_READY))
                {
                    best = Some((pose, s));
                }
                break;
            }
        }
        let Some((pose, ik)) = best else {
            return if arm_hit {
                Outcome::ArmCollides
            } else {
                Outcome::Unreachable
            };
        };
        Outcome::Ok(Box::new(Grasp {
            world_from_tcp: pose,
            base_from_tcp: base_from_world * pose,
            width: c.width,
            opening,
            contacts: c.contacts,
            score: c.pre_score + cfg.w_clearance * clearance,
            relevancy: c.relevancy,
            antipodal: c.antipodal,
            clearance,
            top_down: c.top_down,
            patch: c.patch,
            ik,
        }))
    };
    // Check in chunks, best geometric score first; stop once no remaining candidate can beat
    // the k-th feasible grasp (its final score is at most pre_score + w_clearance).
    let k = cfg.top_k.max(1);
    let (mut colliding, mut arm_colliding, mut unreachable, mut checked) =
        (under_table, 0, 0, under_table);
    let mut grasps: Vec<Grasp> = Vec::new();
    for chunk in cands.chunks(32) {
        if grasps.len() >= k {
            grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
            if chunk[0].pre_score + cfg.w_clearance.max(0.0) < grasps[k - 1].score {
                break;
            }
        }
        let outcomes: Vec<Outcome> = chunk.par_iter().map(&check).collect();
        checked += chunk.len();
        for o in outcomes {
            match o {
                Outcome::Collides => colliding += 1,
                Outcome::ArmCollides => arm_colliding += 1,
                Outcome::Unreachable => unreachable += 1,
                Outcome::Ok(g) => grasps.push(*g),
            }
        }
    }
    if grasps.is_empty() {
        return Err(GraspError::NoneFeasible {
            candidates: checked,
            colliding,
            arm_colliding,
            unreachable,
        });
    }
    grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
    grasps.truncate(cfg.top_k.max(1));
    Ok(grasps)
}

/// `target` plus the surface points of `scene` (occupied, with a free neighbour one
/// `cfg.densify_spacing` away) on a lattice of that spacing within `radius` of a
/// target point, each with the relevancy of its nearest target point. (Keeping the lattice
/// inside the target's bounding box instead lost one part grasp of 12 and the red mug on one
/// of three captured fields: `clipgrasp bench grasp`, docs/BENCHMARKS.md.) A grounding sampled
/// sparsely (a few dozen points) then seeds contact pairs all over its surface.
pub fn densify_target(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    cfg: &GraspConfig,
    radius: f64,
) -> Vec<TargetPoint> {
    let (h, r) = (cfg.densify_spacing, radius);
    let usable = |v: f64| v.is_finite() && v > 0.0;
    if target.is_empty() || !usable(h) || !usable(r) {
        return target.to_vec();
    }
    let (mut lo, mut hi) = (target[0].position, target[0].position);
    for t in target {
        for k in 0..3 {
            lo[k] = lo[k].min(t.position[k] - r);
            hi[k] = hi[k].max(t.position[k] + r);
        }
    }
    let n: [usize; 3] = std::array::from_fn(|k| ((hi[k] - lo[k]) / h).floor() as usize + 1);
    // Guard against a target spread over metres: at most about 2 million lattice points.
    if n.iter().map(|&v| v as f64).product::<f64>() > 2.0e6 {
        return target.to_vec();
    }
    let table = scene.table();
    let solid = |p: &Point3<f64>| object_solid(scene, table.as_ref(), cfg.table_clearance, p);
    let steps = [
        Vector3::x() * h,
        -Vector3::x() * h,
        Vector3::y() * h,
        -Vector3::y() * h,
        Vector3::z() * h,
        -Vector3::z() * h,
    ];
    let r2 = r * r;
    let added: Vec<TargetPoint> = (0..n[0])
        .into_par_iter()
        .flat_map_iter(|i| {
            let mut out = Vec::new();
            for j in 0..n[1] {
                for k in 0..n[2] {
                    let p = lo + Vector3::new(i as f64, j as f64, k as f64) * h;
                    // The cheap test first: most lattice points are empty space.
                    if !solid(&p) {
                        continue;
                    }
                    let nearest = target
                        .iter()
                        .map(|t| ((t.position - p).norm_squared(), t.relevancy))
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    let Some((d2, relevancy)) = nearest else {
                        continue;
                    };
                    if d2 > r2 || steps.iter().all(|s| solid(&(p + s))) {
                        continue;
                    }
                    out.push(TargetPoint {
                        position: p,
                        relevancy,
                    });
                }
            }
            out
        })
        .collect();
    let mut all = target.to_vec();
    all.extend(added);
    all
}

/// Half side of the cube around a grasp that [`held_object_bounds`] searches (m): the hand
/// holds nothing wider than its 8 cm opening, and objects on a table are seldom taller.
pub const HELD_OBJECT_REACH: f64 = 0.12;

/// Bounds (world, min/max) of the solid the grasp `g` holds: the occupancy (table excluded)
/// connected to its contacts on a lattice of `spacing` (6-neighbour flood fill), within
/// [`HELD_OBJECT_REACH`] of the grasp centre. A grounding that covers a small patch of an
/// object still lifts the whole object. `None` when no lattice point next to a contact is
/// solid.
pub fn held_object_bounds(
    scene: &dyn SceneGeometry,
    g: &Grasp,
    spacing: f64,
    table_clearance: f64,
) -> Option<(Point3<f64>, Point3<f64>)> {
    if !(spacing > 0.0 && spacing.is_finite()) {
        return None;
    }
    let table = scene.table();
    let centre = g.world_from_tcp.translation.vector;
    let n = (HELD_OBJECT_REACH / spacing).ceil() as i64;
    let side = (2 * n + 1) as usize;
    let at = |i: i64, j: i64, k: i64| {
        Point3::from(centre + Vector3::new(i as f64, j as f64, k as f64) * spacing)
    };
    let index = |i: i64, j: i64, k: i64| {
        ((i + n) as usize * side + (j + n) as usize) * side + (k + n) as usize
    };
    let mut seen = vec![false; side * side * side];
    let mut stack = Vec::new();
    // Seeds: the solid lattice points within one step of each contact.
    for c in &g.contacts {
        let rel = (c.coords - centre) / spacing;
        for di in -1..=1 {
            for dj in -1..=1 {
                for dk in -1..=1 {
                    let (i, j, k) = (
                        rel.x.round() as i64 + di,
                        rel.y.round() as i64 + dj,
                        rel.z.round() as i64 + dk,
                    );
                    if [i, j, k].iter().any(|v| v.abs() > n) || seen[index(i, j, k)] {
                        continue;
                    }
                    if object_solid(scene, table.as_ref(), table_clearance, &at(i, j, k)) {
                        seen[index(i, j, k)] = true;
                        stack.push((i, j, k));
                    }
                }
            }
        }
    }
    if stack.is_empty() {
        return None;
    }
    let (mut lo, mut hi) = ([n; 3], [-n; 3]);
    while let Some((i, j, k)) = stack.pop() {
        for (v, q) in [i, j, k].into_iter().enumerate() {
            lo[v] = lo[v].min(q);
            hi[v] = hi[v].max(q);
        }
        for (di, dj, dk) in [
            (1, 0, 0),
            (-1, 0, 0),
            (0, 1, 0),
            (0, -1, 0),
            (0, 0, 1),
            (0, 0, -1),
        ] {
            let (a, b, c) = (i + di, j + dj, k + dk);
            if [a, b, c].iter().any(|v| v.abs() > n) || seen[index(a, b, c)] {
                continue;
            }
            seen[index(a, b, c)] = true;
            if object_solid(scene, table.as_ref(), table_clearance, &at(a, b, c)) {
                stack.push((a, b, c));
            }
        }
    }
    Some((at(lo[0], lo[1], lo[2]), at(hi[0], hi[1], hi[2])))
}

/// Largest absolute joint difference.
pub fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Solid below z = 0, nothing else.
    struct HalfSpace;
    impl SceneGeometry for HalfSpace {
        fn occupied(&self, p: &Point3<f64>) -> bool {
            p.z < 0.0
        }
        fn surface_normal(&self, _p: &Point3<f64>) -> Option<Vector3<f64>> {
            Some(Vector3::z())
        }
    }

    #[test]
    fn densify_adds_the_surface_layer_within_the_radius() {
        let cfg = GraspConfig {
            densify_spacing: 0.004,
            ..GraspConfig::default()
        };
        let target = [TargetPoint {
            position: Point3::origin(),
            relevancy: 0.7,
        }];
        // Lattice from -9 mm in steps of 4 mm: -9, -5, -1, 3, 7 mm per axis. Solid with a free
        // neighbour: the layer z = -1 mm. Within 9 mm of the origin there: x^2 + y^2 <= 80
        // mm^2 with x, y in {-5, -1, 3, 7} (not -9: 81 + 1 > 81), all 16 pairs but (7, 7): 15.
        let d = densify_target(&HalfSpace, &target, &cfg, 0.009);
        assert_eq!(d.len(), 1 + 15);
        for t in &d[1..] {
            assert!((t.position.z + 0.001).abs() < 1e-12, "{:?}", t.position);
            assert_eq!(t.relevancy, 0.7);
        }
        // Turned off: the target alone.
        assert_eq!(densify_target(&HalfSpace, &target, &cfg, 0.0).len(), 1);
    }

    #[test]
    fn closing_directions_are_the_normal_its_horizontal_part_and_tilts() {
        let cfg = GraspConfig::default();
        let tilt = 0.5 * cfg.friction.atan();
        // A side face whose inward normal points 30 deg below the horizontal, along +x.
        let a = Vector3::new(30f64.to_radians().cos(), 0.0, -30f64.to_radians().sin());
        let d = closing_directions(&a, &cfg);
        assert_eq!(d.len(), 2 + cfg.closing_tilts);
        assert!((d[0] - a).norm() < 1e-12);
        assert!((d[1] - Vector3::x()).norm() < 1e-12, "{:?}", d[1]);
        for t in &d[2..] {
            assert!((t.norm() - 1.0).abs() < 1e-12);
            assert!((t.dot(&a).acos() - tilt).abs() < 1e-9);
        }
        // A top face (normal straight down): no horizontal part, the tilts only.
        let down = -Vector3::z();
        assert_eq!(closing_directions(&down, &cfg).len(), 1 + cfg.closing_tilts);
        // Already horizontal: not repeated.
        assert_eq!(
            closing_directions(
                &Vector3::y(),
                &GraspConfig {
                    closing_tilts: 0,
                    ..cfg.clone()
                }
            )
            .len(),
            1
        );
    }
}
