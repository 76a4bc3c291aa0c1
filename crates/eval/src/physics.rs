//! A plan judged by physics: `grasp.json` replayed on the generated scene's `scene.xml` in
//! MuJoCo ([`clipgrasp_physics::run_trial`]), beside the ground-truth checks of
//! [`crate::score_plan`]. The plan's poses are in the world frame of the run, which for a
//! generated scene is the scene's world frame.

use std::path::{Path, PathBuf};

use clipgrasp_grasp::PickPlanFile;
use clipgrasp_physics::{
    force_closure, run_trial, HandParams, SceneLayout, Trial, TrialConfig, TrialPlan,
};
use clipgrasp_synth::SceneGt;
use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use crate::error::EvalError;
use crate::grasp::GraspCheck;

/// The scene file beside `scene.json` in a generated scene folder.
pub fn scene_xml(scene_dir: &Path) -> PathBuf {
    scene_dir.join("scene.xml")
}

/// Distance from `p` to the oriented box of an object (0 inside).
fn box_distance(o: &clipgrasp_synth::ObjectGt, p: &Point3<f64>) -> f64 {
    let b = &o.obb;
    let d = p.coords - Vector3::new(b.center.x as f64, b.center.y as f64, b.center.z as f64);
    let mut out = Vector3::zeros();
    for k in 0..3 {
        let ax = Vector3::new(b.axes[k].x as f64, b.axes[k].y as f64, b.axes[k].z as f64);
        out[k] = (d.dot(&ax).abs() - b.half_extents[k] as f64).max(0.0);
    }
    out.norm()
}

/// The object a plan grasps: `target` when given, else the object whose box is nearest the
/// grasp's centre (within 3 cm); a plan whose grasp is at no object of the scene (a plan for
/// another scene) is an error.
pub fn plan_target(
    gt: &SceneGt,
    scene_dir: &Path,
    plan: &PickPlanFile,
    target: Option<u16>,
) -> Result<u16, EvalError> {
    let g = chosen(plan)?;
    let c = Point3::from(g.world.isometry().translation.vector);
    if let Some(t) = target {
        gt.find_object(t)?;
        return Ok(t);
    }
    let nearest = gt
        .objects
        .iter()
        .map(|o| (box_distance(o, &c), o.id))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    match nearest {
        Some((d, id)) if d <= 0.03 => Ok(id),
        _ => Err(EvalError::Scene {
            scene: scene_dir.to_path_buf(),
            message: format!(
                "the plan's grasp at ({:.3}, {:.3}, {:.3}) m is at no object of this scene (nearest {:.0} mm away): is it a plan for another scene?",
                c.x,
                c.y,
                c.z,
                nearest.map_or(f64::INFINITY, |n| n.0 * 1e3)
            ),
        }),
    }
}

fn chosen(plan: &PickPlanFile) -> Result<&clipgrasp_grasp::GraspRecord, EvalError> {
    plan.chosen_grasp().ok_or_else(|| {
        EvalError::Invalid(format!(
            "the plan's `chosen` {} is not an index of its {} grasps",
            plan.chosen,
            plan.grasps.len()
        ))
    })
}

/// The trial's view of a plan: the chosen grasp in the world, its pre-grasp (the plan's
/// `pregrasp` waypoint, mapped to the world by the grasp's own base and world poses; 10 cm back
/// along the approach when the plan has none) and the opening.
pub fn trial_plan(plan: &PickPlanFile, target: u16) -> Result<TrialPlan, EvalError> {
    let g = chosen(plan)?;
    let world_from_grasp = g.world.isometry();
    let world_from_base: Isometry3<f64> = world_from_grasp * g.base.isometry().inverse();
    let world_from_pregrasp = match plan.waypoints.iter().find(|w| w.name == "pregrasp") {
        Some(w) => world_from_base * w.tcp.isometry(),
        None => {
            let back = world_from_grasp.rotation * Vector3::new(0.0, 0.0, -0.10);
            Isometry3::from_parts(
                Translation3::from(world_from_grasp.translation.vector + back),
                world_from_grasp.rotation,
            )
        }
    };
    let finite = |p: &Isometry3<f64>| p.to_homogeneous().iter().all(|v| v.is_finite());
    if !finite(&world_from_grasp) || !finite(&world_from_pregrasp) || !g.opening_m.is_finite() {
        return Err(EvalError::Invalid(
            "the plan's grasp or pre-grasp pose is not finite".into(),
        ));
    }
    Ok(TrialPlan {
        target,
        world_from_pregrasp,
        world_from_grasp,
        opening: g.opening_m,
    })
}

/// Records the two-contact force closure on the scene's true surfaces in `check` (the chosen
/// grasp of `plan` on `check.object`, pads of `hand`). It is reported beside the checks, not
/// among them: at the pads' centres it disagrees with the physics on thin walls and rims,
/// where a flat pad pressing an edge holds (docs/BENCHMARKS.md, "Grasps judged by physics").
pub fn add_force_closure(
    check: &mut GraspCheck,
    scene_dir: &Path,
    plan: &PickPlanFile,
    hand: &HandParams,
) -> Result<(), EvalError> {
    let layout = read_layout(scene_dir)?;
    check.force_closure = Some(force_closure(
        &layout,
        &trial_plan(plan, check.object)?,
        hand,
    )?);
    Ok(())
}

fn read_layout(scene_dir: &Path) -> Result<SceneLayout, EvalError> {
    let path = scene_xml(scene_dir);
    if !path.is_file() {
        return Err(EvalError::Scene {
            scene: scene_dir.to_path_buf(),
            message: "no scene.xml (the MuJoCo model of the scene) beside scene.json: the scene was generated before it existed; `clipgrasp synth` writes it".into(),
        });
    }
    Ok(SceneLayout::read(&path)?)
}

/// Replays the chosen grasp of `plan` on the scene in `scene_dir` (`scene.json` read as `gt`,
/// `scene.xml` beside it); `target` as in [`plan_target`].
pub fn judge_plan(
    gt: &SceneGt,
    scene_dir: &Path,
    plan: &PickPlanFile,
    target: Option<u16>,
    cfg: &TrialConfig,
) -> Result<Trial, EvalError> {
    let layout = read_layout(scene_dir)?;
    let ids: Vec<u16> = gt.objects.iter().map(|o| o.id).collect();
    if layout.objects != ids {
        return Err(EvalError::Scene {
            scene: scene_dir.to_path_buf(),
            message: format!(
                "scene.xml has objects {:?} and scene.json {ids:?}: they are not of the same scene",
                layout.objects
            ),
        });
    }
    let target = plan_target(gt, scene_dir, plan, target)?;
    Ok(run_trial(&layout, &trial_plan(plan, target)?, cfg)?)
}
