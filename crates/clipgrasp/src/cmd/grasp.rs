//! `clipgrasp grasp`: Franka Hand grasps on a grounded region, the Panda joint solution and the
//! pick trajectory (clipgrasp_grasp::pick).
//!
//! ```text
//! clipgrasp grasp --run <RUN> --grounding <grounding.json> [--calib <calib.json|scene.json>] --out <grasp.json>
//! clipgrasp grasp --scene-geometry <geom.json> --grounding <grounding.json> --calib <calib.json> --out <grasp.json>
//! clipgrasp grasp --run <RUN> "<text>" [--minus "<text>"] --out <grasp.json>   (needs clipgrasp-query)
//! ```
//!
//! Scene geometry: with `--run`, the σ1 of the run's radiance field
//! (`clipgrasp_grasp::field_scene::FieldScene`: occupancy by opacity per voxel, normals from
//! ∇σ1, table from the calibration's `table_height` or the σ1 surface); with
//! `--scene-geometry`, an analytic file (`clipgrasp_grasp::scene::AnalyticScene` JSON: boxes and
//! cylinders in the world frame plus the table height), e.g. a generated scene's ground truth
//! from `clipgrasp grasp-gt geometry`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use clipgrasp_grasp::field_scene::{FieldGeometryConfig, FieldScene};
use clipgrasp_grasp::frames::Calibration;
use clipgrasp_grasp::grasp::Grasp;
use clipgrasp_grasp::grounding::Grounding;
use clipgrasp_grasp::pick::{plan_pick, PickConfig, PickPlan};
use clipgrasp_grasp::scene::{AnalyticScene, SceneGeometry};
use serde_json::{json, Value};

use super::panda::pose_json;

/// `clipgrasp grasp ...`
#[derive(Args, Debug)]
pub struct GraspArgs {
    /// Text query, grounded with the run's feature field (needs crate clipgrasp-query; until
    /// then pass --grounding).
    #[arg(value_name = "TEXT", conflicts_with = "grounding")]
    text: Option<String>,
    /// Part query: the text whose relevancy is subtracted (with TEXT).
    #[arg(long, requires = "text")]
    minus: Option<String>,
    /// The grounding result (`grounding.json` of `clipgrasp query`, or of `clipgrasp grasp-gt
    /// grounding`).
    #[arg(long)]
    grounding: Option<PathBuf>,
    /// Radiance-field run folder (`clipgrasp train rgb --out`): its σ1 is the scene geometry.
    #[arg(long, conflicts_with = "scene_geometry")]
    run: Option<PathBuf>,
    /// Analytic scene geometry in the world frame: `{"shapes": [{"box": {..}} | {"cylinder": {..}}], "table_z": z}`.
    #[arg(long)]
    scene_geometry: Option<PathBuf>,
    /// Calibration (or a generated scene's `scene.json`) with `world_from_base`, optional
    /// `world_from_nerf` (maps the run's and the grounding's coordinates into the world) and
    /// optional `table_height`. With --run it defaults to the `scene.json` beside the run's
    /// training data, when there is one.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Output JSON (written atomically).
    #[arg(long)]
    out: PathBuf,
    /// Number of grasps to report.
    #[arg(long, default_value_t = 5)]
    top_k: usize,
    /// Planner settings (`PickConfig` JSON: hand, grasp, motion, field); defaults otherwise.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// The scene geometry the planner uses.
pub enum Geometry {
    /// Analytic shapes from a geometry file.
    Analytic(AnalyticScene),
    /// σ1 of a radiance-field run.
    Field(Box<FieldScene>),
}

impl Geometry {
    /// As the planner's trait object.
    pub fn scene(&self) -> &dyn SceneGeometry {
        match self {
            Geometry::Analytic(a) => a,
            Geometry::Field(f) => f.as_ref(),
        }
    }

    /// What it is, for `grasp.json`.
    pub fn describe(&self) -> Value {
        match self {
            Geometry::Analytic(a) => json!({
                "source": "analytic", "shapes": a.shapes.len(), "table_z": a.table_z,
            }),
            Geometry::Field(f) => {
                let mut v = json!({"source": "run"});
                v["field"] = serde_json::to_value(f.stats()).unwrap_or(Value::Null);
                v
            }
        }
    }
}

/// The calibration file to use: `--calib`, or with `--run` the `scene.json` beside the run's
/// training data.
pub fn resolve_calib_path(calib: Option<&Path>, run: Option<&Path>) -> Result<PathBuf> {
    if let Some(c) = calib {
        return Ok(c.to_path_buf());
    }
    let Some(run) = run else {
        bail!("--calib <calib.json|scene.json> is required (it holds world_from_base)");
    };
    let cfg = clipgrasp_field::run::read_run_config(run)?;
    let scene = cfg.data.parent().map(|d| d.join("scene.json"));
    match scene {
        Some(s) if s.is_file() => {
            tracing::info!("calibration: {} (beside the run's data)", s.display());
            Ok(s)
        }
        _ => bail!(
            "--calib is required: the run {} was trained on {}, which has no scene.json beside it",
            run.display(),
            cfg.data.display()
        ),
    }
}

/// σ1 of the run in `dir` as scene geometry.
pub fn load_run_geometry(
    dir: &Path,
    calib: &Calibration,
    table_height: Option<f64>,
    cfg: &FieldGeometryConfig,
) -> Result<FieldScene> {
    let t0 = Instant::now();
    let loaded = clipgrasp_field::run::open_rgb(dir)?;
    let t_load = t0.elapsed().as_secs_f64();
    let scene = FieldScene::new(&loaded.field, calib.world_from_nerf, table_height, cfg)
        .with_context(|| format!("scene geometry from the run {}", dir.display()))?;
    let st = scene.stats();
    tracing::info!(
        "σ1 geometry of {}: grid {:?}, voxel {:.4} m, {} solid points ({} floater points removed), table {} at {}; loaded in {:.2} s, built in {:.2} s",
        dir.display(),
        scene.geom().res,
        st.voxel_world,
        st.solid_points,
        st.removed_points,
        st.table_source,
        st.table_z.map_or("-".to_string(), |z| format!("{z:.4}")),
        t_load,
        st.build_ms / 1e3
    );
    if let (Some(e), Some(z)) = (st.table_field, table_height) {
        tracing::info!(
            "σ1 table estimate {:.4} vs calibrated {z:.4} ({:+.1} mm)",
            e.z,
            (e.z - z) * 1e3
        );
    }
    Ok(scene)
}

/// Ground a text query with the run's feature field (`clipgrasp_query`, LERF score, product
/// opacity), as `clipgrasp query` does, and hand it to the planner as a grounding.
pub fn ground_text(run: Option<&Path>, text: &str, minus: Option<&str>) -> Result<Grounding> {
    let Some(run) = run else {
        bail!("a text query needs --run <RUN> with a feature field (or pass --grounding)");
    };
    let engine = clipgrasp_query::QueryEngine::open(run, None)
        .with_context(|| format!("opening {}", run.display()))?;
    ground_with_engine(&engine, text, minus)
}

/// Grounds `text` (minus `minus`) with an opened run; warns about words the text model never
/// saw in training.
pub fn ground_with_engine(
    engine: &clipgrasp_query::QueryEngine,
    text: &str,
    minus: Option<&str>,
) -> Result<Grounding> {
    for t in std::iter::once(text).chain(minus) {
        let unknown = clipgrasp_encoder::unknown_words(&engine.clip, t);
        if !unknown.is_empty() {
            tracing::warn!(
                "{t:?}: words the text model never saw in training: {}",
                unknown.join(", ")
            );
        }
    }
    let mut req = clipgrasp_query::GroundRequest::new(text);
    req.minus = minus.map(str::to_string);
    let g = engine.ground(&req)?;
    if g.clusters.is_empty() {
        bail!(
            "{text:?}: nothing relevant found in {}",
            engine.dir.display()
        );
    }
    let json = serde_json::to_string(&g)?;
    Ok(Grounding::from_json_str(
        &json,
        &engine.dir.join("grounding (in memory)"),
    )?)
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
    if args.top_k == 0 {
        bail!("--top-k must be at least 1");
    }
    if args.run.is_none() && args.scene_geometry.is_none() {
        bail!("scene geometry: pass --run <RUN> (radiance field) or --scene-geometry <geom.json>");
    }
    let (grounding, grounding_name) = match (&args.grounding, &args.text) {
        (Some(g), _) => (Grounding::load(g)?, g.display().to_string()),
        (None, Some(text)) => (
            ground_text(args.run.as_deref(), text, args.minus.as_deref())?,
            format!("{text:?}"),
        ),
        (None, None) => bail!("pass --grounding <grounding.json> (or a text query)"),
    };
    let calib_path = resolve_calib_path(args.calib.as_deref(), args.run.as_deref())?;
    let (calib, table_height) = Calibration::load_with_table(&calib_path)?;
    let mut cfg = load_config(args.config.as_deref())?;
    cfg.grasp.top_k = args.top_k;
    let target = grounding.target_points(&calib.world_from_nerf, 0.01);
    if target.is_empty() {
        bail!("grounding {grounding_name} has no points in its best cluster");
    }
    let t_geom = Instant::now();
    let geometry = match (&args.run, &args.scene_geometry) {
        (Some(run), _) => Geometry::Field(Box::new(load_run_geometry(
            run,
            &calib,
            table_height,
            &cfg.field,
        )?)),
        (None, Some(g)) => Geometry::Analytic(load_geometry(g)?),
        (None, None) => unreachable!("checked above"),
    };
    let geom_ms = t_geom.elapsed().as_secs_f64() * 1e3;
    let t_plan = Instant::now();
    let plan = plan_pick(geometry.scene(), &target, &calib, &cfg)
        .with_context(|| format!("no pick for \"{}\"", grounding.query))?;
    let plan_ms = t_plan.elapsed().as_secs_f64() * 1e3;
    let mut out = plan_json(&plan);
    out["query"] = json!(grounding.query);
    out["minus"] = json!(grounding.minus);
    out["target_points"] = json!(target.len());
    out["geometry"] = geometry.describe();
    out["timing_ms"] = json!({
        "geometry": geom_ms, "plan": plan_ms, "total": t0.elapsed().as_secs_f64() * 1e3,
    });
    write_atomic(&args.out, &serde_json::to_string_pretty(&out)?)?;
    let g = &plan.grasps[plan.chosen];
    let p = g.base_from_tcp.translation.vector;
    tracing::info!(
        "grasp at ({:.3}, {:.3}, {:.3}) in panda_link0, width {:.3} m, score {:.2}; trajectory {:.2} s; planned in {:.0} ms -> {}",
        p.x,
        p.y,
        p.z,
        g.width,
        g.score,
        plan.motion.points.last().map_or(0.0, |pt| pt.time_from_start),
        plan_ms,
        args.out.display()
    );
    Ok(())
}

/// What `clipgrasp demo` shows of the grasp it planned.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoGrasp {
    /// One line for the report.
    pub summary: String,
    /// TCP position, pre-grasp position and the two finger contacts, world frame.
    pub tcp_world: [f32; 3],
    pub pregrasp_world: [f32; 3],
    pub fingers_world: Vec<[f32; 3]>,
    /// `clipgrasp grasp-gt score` of the grasp against the ground truth of the target.
    pub checks: Value,
    /// Where `grasp.json` was written.
    pub file: PathBuf,
}

/// Plans the pick of a grounded query in a run (sigma1 geometry, the scene's calibration) and
/// scores it against the ground truth of the target objects (the first one whose box holds
/// the grasp centre, else the first).
pub fn demo_grasp(
    run: &Path,
    scene: &Path,
    gt: &clipgrasp_synth::gt::SceneGt,
    g: &clipgrasp_query::Grounding,
    targets: &[u16],
    out: &Path,
) -> Result<DemoGrasp> {
    let (calib, table_height) = Calibration::load_with_table(&scene.join("scene.json"))?;
    let cfg = PickConfig::default();
    let grounding = Grounding::from_json_str(&serde_json::to_string(g)?, &out.join("grounding"))?;
    let target = grounding.target_points(&calib.world_from_nerf, 0.01);
    if target.is_empty() {
        bail!("{:?}: the grounding has no points to grasp", g.query);
    }
    let geometry = load_run_geometry(run, &calib, table_height, &cfg.field)?;
    let plan = plan_pick(&geometry, &target, &calib, &cfg)
        .with_context(|| format!("no pick for {:?}", g.query))?;
    let mut json = plan_json(&plan);
    json["query"] = serde_json::json!(g.query);
    let file = out.join("grasp.json");
    write_atomic(&file, &serde_json::to_string_pretty(&json)?)?;
    let chosen = &plan.grasps[plan.chosen];
    let w = chosen.world_from_tcp;
    let c = w.translation.vector;
    let pre = w * clipgrasp_grasp::nalgebra::Point3::new(0.0, 0.0, -cfg.motion.pregrasp_distance);
    let f32s = |x: f64, y: f64, z: f64| [x as f32, y as f32, z as f32];
    let mut checks = Value::Null;
    for &id in targets {
        let Some(o) = gt.object(id) else { continue };
        let s = super::grasp_gt::score_plan(gt, o, None, &json, &cfg)?;
        let inside = s["inside"].as_bool().unwrap_or(false);
        if checks.is_null() || inside {
            checks = s;
        }
        if inside {
            break;
        }
    }
    let ok = checks["ok"].as_bool();
    let summary = format!(
        "{:?}: grasp centre ({:.3}, {:.3}, {:.3}) m in the world, width {:.3} m, {} joint solution, trajectory {:.1} s; against the ground truth: {}",
        g.query,
        c.x,
        c.y,
        c.z,
        chosen.width,
        if chosen.ik.q.is_empty() { "no" } else { "a" },
        plan.motion.points.last().map_or(0.0, |p| p.time_from_start),
        match ok {
            Some(true) => "inside the target box, within the hand's width, collision-free, reachable".to_string(),
            Some(false) => format!("FAILED ({})", checks["failures"]),
            None => "no target to check".to_string(),
        }
    );
    Ok(DemoGrasp {
        summary,
        tcp_world: f32s(c.x, c.y, c.z),
        pregrasp_world: f32s(pre.x, pre.y, pre.z),
        fingers_world: chosen
            .contacts
            .iter()
            .map(|p| f32s(p.x, p.y, p.z))
            .collect(),
        checks,
        file,
    })
}
