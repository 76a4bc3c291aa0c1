//! Two-contact force closure of a parallel-jaw grasp on a scene's true surfaces (Nguyen,
//! "Constructing force-closure grasps", IJRR 1988): from each open pad's centre a ray runs
//! along the closing line (MuJoCo's `mj_ray` on the scene's geoms); where it meets the target,
//! the surface normal must lie within the friction cone (`atan(mu)`) of the closing line. The ground-truth scoring uses it beside the physics
//! trial, so that the bench's own check and the physics agree on what a grasp is.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::PhysicsError;
use crate::hand::HandParams;
use crate::trial::{load_scene, SceneLayout, TrialPlan};

/// Where each pad first meets the target, and whether the pair holds by friction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForceClosure {
    /// Angle between each pad's first contact normal and the closing line (degrees; `None`:
    /// the pad meets nothing of the target within the jaw).
    pub normals_deg: [Option<f64>; 2],
    /// The friction cone's half angle (degrees).
    pub cone_deg: f64,
    /// A neighbour lies between a pad and the target.
    pub neighbour_in_jaw: Option<u16>,
    /// Both pads meet the target inside the cone, nothing else in the jaw.
    pub holds: bool,
    /// "force closure (normals 3 and 5 degrees off the closing line, cone 26.6)" or why not.
    pub summary: String,
}

/// The check for `plan` on the scene (see the module header).
pub fn force_closure(
    layout: &SceneLayout,
    plan: &TrialPlan,
    hand: &HandParams,
) -> Result<ForceClosure, PhysicsError> {
    let sim = load_scene(layout)?;
    let target = layout.index_of(plan.target)?;
    let target_geoms = layout.geoms[target]
        .iter()
        .map(|g| sim.geom(g))
        .collect::<Result<Vec<_>, _>>()?;
    let mut owner = std::collections::HashMap::new();
    for (i, names) in layout.geoms.iter().enumerate() {
        for g in names {
            owner.insert(sim.geom(g)?, layout.objects[i]);
        }
    }
    let pose = plan.world_from_grasp;
    let closing = pose.rotation * Vector3::y();
    let half = 0.5 * plan.opening;
    let pz = hand.pad_half[2];
    let pad_centre_z = 0.008 - pz;
    let mut normals = [None, None];
    let mut neighbour = None;
    for (k, side) in [1.0f64, -1.0].into_iter().enumerate() {
        // The pad at `side * half` along the closing axis moves toward the other: along
        // `-side * closing`; it travels at most to the TCP's plane and a little past it.
        let dir = -closing * side;
        let from = pose * Point3::new(0.0, side * half, pad_centre_z);
        let first = sim
            .ray([from.x, from.y, from.z], [dir.x, dir.y, dir.z], false)
            .filter(|hit| hit.0 <= half + 0.005);
        let Some((_, geom, n)) = first else { continue };
        if target_geoms.contains(&geom) {
            let n = Vector3::new(n[0], n[1], n[2]);
            let c = (-n.normalize()).dot(&dir).clamp(-1.0, 1.0);
            normals[k] = Some(c.acos().to_degrees());
        } else {
            neighbour = owner.get(&geom).copied();
        }
    }
    let cone = hand.friction.atan().to_degrees();
    let holds = neighbour.is_none() && normals.iter().all(|a| a.is_some_and(|a| a <= cone));
    let angle = |a: Option<f64>| a.map_or("none".to_string(), |a| format!("{a:.0}"));
    let summary = match (neighbour, holds) {
        (Some(id), _) => format!("object {id} lies between a pad and the target"),
        (None, true) => format!(
            "force closure (normals {} and {} degrees off the closing line, cone {cone:.1})",
            angle(normals[0]),
            angle(normals[1])
        ),
        (None, false) => format!(
            "no force closure on the true surfaces (normals {} and {} degrees off the closing line, cone {cone:.1})",
            angle(normals[0]),
            angle(normals[1])
        ),
    };
    Ok(ForceClosure {
        normals_deg: normals,
        cone_deg: cone,
        neighbour_in_jaw: neighbour,
        holds,
        summary,
    })
}
