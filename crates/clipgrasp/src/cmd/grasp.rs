//! `clipgrasp grasp --grounding <grounding.json> --scene-geometry <geom.json> --calib <calib.json>
//! --out <grasp.json>`: Franka Hand grasps on a grounded region, the Panda joint solution and the
//! pick trajectory (clipgrasp_grasp::pick).
//!
//! Until the radiance field lands, the scene's occupancy comes from an analytic geometry file
//! (`clipgrasp_grasp::scene::AnalyticScene` JSON: boxes and cylinders in the world frame plus the
//! table height), e.g. made from a generated scene's ground truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use clipgrasp_grasp::frames::Calibration;
use clipgrasp_grasp::grasp::Grasp;
use clipgrasp_grasp::grounding::Grounding;
use clipgrasp_grasp::pick::{plan_pick, PickConfig, PickPlan};
use clipgrasp_grasp::scene::AnalyticScene;
use serde_json::{json, Value};

use super::panda::pose_json;

/// `clipgrasp grasp ...`
#[derive(Args, Debug)]
pub struct GraspArgs {
    /// The grounding result (`grounding.json` of `clipgrasp query`).
    #[arg(long)]
    grounding: PathBuf,
    /// Scene geometry in the world frame: `{"shapes": [{"box": {..}} | {"cylinder": {..}}], "table_z": z}`.
    #[arg(long)]
    scene_geometry: PathBuf,
    /// Calibration (or a generated scene's `scene.json`) with `world_from_base` and optional
    /// `world_from_nerf` (maps the grounding's coordinates into the world).
    #[arg(long)]
    calib: PathBuf,
    /// Output JSON (written atomically).
    #[arg(long)]
    out: PathBuf,
    /// Number of grasps to report.
    #[arg(long, default_value_t = 5)]
    top_k: usize,
    /// Planner settings (`PickConfig` JSON: hand, grasp, motion); defaults otherwise.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// JSON of one grasp in both frames.
pub fn grasp_json(g: &Grasp) -> Value {
    json!({
        "base": pose_json(&g.base_from_tcp),
        "world": pose_json(&g.world_from_tcp),
        "width_m": g.width,
        "opening_m": g.opening,
        "contacts_world": g.contacts.iter().map(|c| [c.x, c.y, c.z]).collect::<Vec<_>>(),
        "score": g.score,
        "relevancy": g.relevancy,
        "antipodal": g.antipodal,
        "clearance": g.clearance,
        "top_down": g.top_down,
        "q": g.ik.q,
    })
}

/// JSON of a whole pick plan.
pub fn plan_json(plan: &PickPlan) -> Value {
    let m = &plan.motion;
    json!({
        "frame": "panda_link0",
        "grasps": plan.grasps.iter().map(grasp_json).collect::<Vec<_>>(),
        "chosen": plan.chosen,
        "joint_solution": plan.grasps[plan.chosen].ik.q,
        "skipped": plan.skipped,
        "waypoints": m.waypoints.iter().map(|w| json!({
            "name": w.name, "time": w.time, "q": w.q, "gripper_m": w.gripper, "tcp": pose_json(&w.base_from_tcp),
        })).collect::<Vec<_>>(),
        "trajectory": {
            "joint_names": m.joint_names,
            "peak_velocity_fraction": m.peak_velocity_fraction,
            "points": m.points.iter().map(|p| json!({
                "time_from_start": p.time_from_start, "positions": p.positions,
                "velocities": p.velocities, "gripper_m": p.gripper,
            })).collect::<Vec<_>>(),
        },
    })
}

/// Load the analytic geometry file.
pub fn load_geometry(path: &Path) -> Result<AnalyticScene> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scene geometry {}", path.display()))?;
    let scene: AnalyticScene = serde_json::from_str(&text)
        .with_context(|| format!("scene geometry {} is not valid", path.display()))?;
    if let Err(e) = scene.validate() {
        bail!("scene geometry {}: {e}", path.display());
    }
    Ok(scene)
}

/// Load a `PickConfig` (defaults when `None`).
pub fn load_config(path: Option<&Path>) -> Result<PickConfig> {
    let Some(path) = path else {
        return Ok(PickConfig::default());
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("config {} is not a valid PickConfig", path.display()))
}

/// Write `text` to `path` through `<path>.tmp` and a rename.
pub fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
}

/// Run `clipgrasp grasp`.
pub fn run(args: GraspArgs) -> Result<()> {
    let t0 = Instant::now();
    let grounding = Grounding::load(&args.grounding)?;
    let calib = Calibration::load(&args.calib)?;
    let scene = load_geometry(&args.scene_geometry)?;
    let mut cfg = load_config(args.config.as_deref())?;
    if args.top_k == 0 {
        bail!("--top-k must be at least 1");
    }
    cfg.grasp.top_k = args.top_k;
    let target = grounding.target_points(&calib.world_from_nerf, 0.01);
    if target.is_empty() {
        bail!(
            "grounding {} has no points in its best cluster",
            args.grounding.display()
        );
    }
    let plan = plan_pick(&scene, &target, &calib, &cfg)
        .with_context(|| format!("no pick for \"{}\"", grounding.query))?;
    let mut out = plan_json(&plan);
    out["query"] = json!(grounding.query);
    out["minus"] = json!(grounding.minus);
    out["target_points"] = json!(target.len());
    out["timing_ms"] = json!({"total": t0.elapsed().as_secs_f64() * 1e3});
    write_atomic(&args.out, &serde_json::to_string_pretty(&out)?)?;
    let g = &plan.grasps[plan.chosen];
    let p = g.base_from_tcp.translation.vector;
    tracing::info!(
        "grasp at ({:.3}, {:.3}, {:.3}) in panda_link0, width {:.3} m, score {:.2}; trajectory {:.2} s -> {}",
        p.x,
        p.y,
        p.z,
        g.width,
        g.score,
        plan.motion.points.last().map_or(0.0, |pt| pt.time_from_start),
        args.out.display()
    );
    Ok(())
}
