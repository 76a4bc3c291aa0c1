//! Ground-truth tools of generated scenes, as files (`clipgrasp grasp-gt`): a ground-truth
//! grounding of an object or part (`clipgrasp_eval::ground_truth_grounding`), the analytic
//! geometry of the scene (`clipgrasp_eval::analytic_scene`), a `grasp.json` scored against
//! the truth (`clipgrasp_eval::score_plan`), and a run's σ1 occupancy against the true
//! surfaces (`clipgrasp_eval::occupancy_agreement`).

use std::path::Path;

use clipgrasp_core::write_json_atomic;
use clipgrasp_eval::{
    analytic_scene, ground_truth_grounding, occupancy_agreement, score_plan, GraspCheck,
    GtGroundingParams, OccupancyRow,
};
use clipgrasp_grasp::{AnalyticScene, OccupancyMode, PickPlanFile};
use clipgrasp_query::Grounding;
use clipgrasp_synth::read_scene;

use crate::error::Result;

/// Writes the ground-truth grounding of object `object` (or its `part`) of the scene to `out`.
pub fn grounding(
    scene: &Path,
    object: u16,
    part: Option<&str>,
    params: &GtGroundingParams,
    out: &Path,
) -> Result<Grounding> {
    let gt = read_scene(scene)?;
    let o = gt.find_object(object)?;
    let g = ground_truth_grounding(scene, &gt, o, part, params)?;
    write_json_atomic(out, &g)?;
    Ok(g)
}

/// Writes the analytic geometry of the scene to `out`.
pub fn geometry(scene: &Path, out: &Path) -> Result<(AnalyticScene, usize)> {
    let gt = read_scene(scene)?;
    let a = analytic_scene(&gt)?;
    write_json_atomic(out, &a)?;
    Ok((a, gt.objects.len()))
}

/// Scores the chosen grasp of the `grasp.json` at `plan` against object `object` (or its
/// `part`), with the hand model of the `PickConfig` at `config` (defaults otherwise).
pub fn score(
    scene: &Path,
    object: u16,
    part: Option<&str>,
    plan: &Path,
    config: Option<&Path>,
) -> Result<GraspCheck> {
    let gt = read_scene(scene)?;
    let o = gt.find_object(object)?;
    let plan = PickPlanFile::load(plan)?;
    let cfg = crate::planner::pick_config(config)?;
    Ok(score_plan(&gt, o, part, &plan, &cfg.hand, &cfg.grasp.arm)?)
}

/// The σ1 occupancy of the run against the scene's true surfaces, per threshold.
pub fn occupancy(
    scene: &Path,
    run: &Path,
    mode: OccupancyMode,
    thresholds: &[f32],
    pixel_stride: u32,
    config: Option<&Path>,
) -> Result<Vec<OccupancyRow>> {
    let gt = read_scene(scene)?;
    let loaded = clipgrasp_field::open_rgb(run)?;
    let base = crate::planner::pick_config(config)?.field;
    Ok(occupancy_agreement(
        scene,
        &gt,
        &loaded.field,
        &base,
        mode,
        thresholds,
        pixel_stride,
    )?)
}
