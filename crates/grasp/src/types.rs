//! The planner's settings ([`GraspConfig`]) and its result ([`Grasp`]), below every module
//! that reads them (`candidates`, `hand`, `grasp`, `motion`, `pick`, `plan`).

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use crate::arm::ArmModel;
use crate::panda::{IkOptions, IkSolution};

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
    /// Maximum object width between the contacts (m, at most the hand's 0.08): a wider pair
    /// leaves the open fingers less than `(0.08 - width) / 2` each side of the object on the
    /// way in, where σ1 places a surface a few millimetres off (a mug held across a cavity σ1
    /// fills lands a finger on its rim). 0.08 by default: 0.065 held more grasps in the physics
    /// replay on the tuning seeds and fewer on five held-out seeds (docs/BENCHMARKS.md, "Grasps
    /// judged by physics").
    pub max_width: f64,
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
    /// (seeds 0, 22-24) 2 mm and 4 mm lost two of 20 object grasps (a toy airplane, a box:
    /// floaters and a bumpy table slab close to them) and gained none.
    pub collision_margin: f64,
    /// Inflation of the hand model for the clearance score (m).
    pub clearance_margin: f64,
    /// Candidates (best first by the geometric score) passed to collision and IK checks.
    pub max_checked: usize,
    /// Score weight of relevancy (normalised over the target points). 0.25 with `w_patch` 2
    /// held more object and colour grasps in the physics replay on the tuning seeds and fewer
    /// on five held-out seeds, so it stays 1 (docs/BENCHMARKS.md, "Grasps judged by physics").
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
    /// [`DEEPEN_STEPS`](crate::candidates::DEEPEN_STEPS) steps, to the depth where the contact
    /// patch is largest: a pair found at the top of a wall (a bowl's rim, a box's top edge) is
    /// then held by the pads' middle instead of their edge (0: off). 6 mm gained grasps on ten
    /// held-out seeds, 12 mm lost some (docs/history/benchmarks-log.md, "The grasp slid deeper").
    pub max_deepen: f64,
    /// Distances (m) the hand is pulled back along the approach when it collides at the
    /// contacts' depth, tried in order (0 first): a shallower grasp. At most about half the
    /// pad length, so the contacts stay on the pads.
    pub depth_backoffs: Vec<f64>,
    /// Candidates whose contact patch is below this fraction are dropped (a pinch on a thin
    /// edge or a sliver of the reconstruction).
    pub min_patch: f64,
    /// The open fingers are also checked swept back along the approach by this distance (m):
    /// the way in from the pre-grasp, where a finger would land on the object's wider part
    /// above the contacts (a ball held below its equator, a seat from the side) or push it
    /// (0, the default: only the grasp pose is checked; 0.1 with `max_width` 0.065 did not
    /// hold more grasps on held-out seeds, docs/BENCHMARKS.md).
    pub approach_sweep: f64,
    /// Each pad must press on a surface that holds: where the surface under the pad touches it
    /// (four points at this fraction of the pad's size from the contact), its normal must lie
    /// within the friction cone of the closing axis, as at the contact itself: force closure
    /// over the pad, not across an edge or a corner (0: the contact point only). Off by default:
    /// on σ1 the normals under the pad are too noisy (0.3 left no contact pair on two bowls of a
    /// tuning seed and lost grasps the physics holds).
    pub pad_normal_offset: f64,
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
            max_width: 0.08,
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
            approach_sweep: 0.0,
            pad_normal_offset: 0.0,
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
