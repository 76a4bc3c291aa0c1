//! The Franka Hand as the planner sees it: its opening ([`MAX_OPENING`], Franka Hand
//! datasheet), a collision model of boxes ([`HandModel`]: two fingers, palm, wrist, padded a
//! few millimetres) sampled as points ([`HandSamples`]), the collision and clearance checks of
//! those points against the scene and the table ([`hand_collides`]), the opening on approach
//! ([`approach_opening`]) and the bounds of the object a grasp holds ([`held_object_bounds`],
//! a flood fill of the occupancy from the contacts).
//!
//! Hand frame = the Panda TCP frame (`panda::EndFrame::Tcp`): z is the approach direction
//! (out of the flange, toward the object), y the closing direction of the fingers.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::scene::{object_solid, SceneGeometry};
use crate::types::{Grasp, GraspConfig};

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

/// Fraction of the hand's samples at `pose` that are free of the scene and above the table.
pub(crate) fn free_fraction(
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

/// The finger opening used to approach an object of `width`.
pub fn approach_opening(width: f64, cfg: &GraspConfig) -> f64 {
    (width + cfg.opening_margin).min(MAX_OPENING)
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
