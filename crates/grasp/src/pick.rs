//! The whole grasp stage in one call: grasps on the target region, then the pick motion of the
//! best grasp whose motion is feasible. Used by `clipgrasp grasp` and the ROS node.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::GraspError;
use crate::field_scene::FieldGeometryConfig;
use crate::frames::Calibration;
use crate::grasp::{plan_grasps_widened, Grasp, GraspConfig};
use crate::hand::{held_object_bounds, HandModel};
use crate::motion::{plan_motion, Motion, MotionConfig};
use crate::panda::Q_READY;
use crate::scene::{SceneGeometry, TargetPoint};

/// Settings of [`plan_pick`].
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct PickConfig {
    /// Hand collision model.
    pub hand: HandModel,
    /// Grasp planner.
    pub grasp: GraspConfig,
    /// Motion planner.
    pub motion: MotionConfig,
    /// The radiance field as scene geometry (`--run`): occupancy threshold, floaters, normals,
    /// table.
    pub field: FieldGeometryConfig,
}

/// Grasps plus the motion of the chosen one.
#[derive(Clone, Debug, Serialize)]
pub struct PickPlan {
    /// The top grasps, best first.
    pub grasps: Vec<Grasp>,
    /// Index in `grasps` of the one the motion picks.
    pub chosen: usize,
    /// The motion.
    pub motion: Motion,
    /// Why better-scored grasps were passed over (their motion failed).
    pub skipped: Vec<String>,
    /// Whether no grasp came from the target as given, so that the surface within
    /// `GraspConfig::widen_radius` of it joined the target.
    pub widened: bool,
}

/// Lattice spacing of the held object's flood fill (m, see [`held_object_bounds`]).
const HELD_OBJECT_SPACING: f64 = 0.004;

/// Plan the pick of `target` (world frame) in `scene`, robot placed by `calib`.
pub fn plan_pick(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    calib: &Calibration,
    cfg: &PickConfig,
) -> Result<PickPlan, GraspError> {
    let (grasps, widened) =
        plan_grasps_widened(scene, target, &calib.world_from_base, &cfg.hand, &cfg.grasp)?;
    // Bounds of the grasped object, for the lift check: the high-relevancy half of the region.
    let mut rel: Vec<f64> = target.iter().map(|t| t.relevancy).collect();
    rel.sort_by(f64::total_cmp);
    let cut = rel[rel.len() / 2];
    let (mut lo, mut hi) = (
        Point3::from(Vector3::repeat(f64::INFINITY)),
        Point3::from(Vector3::repeat(f64::NEG_INFINITY)),
    );
    for t in target.iter().filter(|t| t.relevancy >= cut) {
        lo = lo.inf(&t.position);
        hi = hi.sup(&t.position);
    }
    let mut skipped = Vec::new();
    let mut first_err = None;
    for (i, g) in grasps.iter().enumerate() {
        // The region's box always holds the contacts, and the solid connected to them (the
        // whole object, when the grounding covers a patch of it).
        let (mut blo, mut bhi) = (
            lo.inf(&g.contacts[0]).inf(&g.contacts[1]),
            hi.sup(&g.contacts[0]).sup(&g.contacts[1]),
        );
        if let Some((olo, ohi)) =
            held_object_bounds(scene, g, HELD_OBJECT_SPACING, cfg.grasp.table_clearance)
        {
            blo = blo.inf(&olo);
            bhi = bhi.sup(&ohi);
        }
        let b = (blo, bhi);
        match plan_motion(
            scene,
            g,
            &calib.world_from_base,
            &Q_READY,
            &b,
            &cfg.hand,
            &cfg.grasp,
            &cfg.motion,
        ) {
            Ok(motion) => {
                return Ok(PickPlan {
                    grasps,
                    chosen: i,
                    motion,
                    skipped,
                    widened,
                })
            }
            Err(e) => {
                skipped.push(format!("grasp {i}: {e}"));
                first_err.get_or_insert(e);
            }
        }
    }
    Err(GraspError::NoFeasibleMotion {
        grasps: grasps.len(),
        first: Box::new(first_err.unwrap_or(GraspError::Discontinuous {
            segment: "none",
            jump: 0.0,
        })),
    })
}
