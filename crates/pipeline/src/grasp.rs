//! The grasp stage: from a grounding (a `grounding.json`, or a text grounded by the run's
//! feature field) to Franka Hand grasps, the Panda joint solution and the pick trajectory, in
//! the σ1 geometry of the run's radiance field or an analytic geometry file, written as
//! `grasp.json` ([`PickPlanFile`]).
//!
//! The grounding reaches the planner as target points without a JSON round trip:
//! [`target_points`] takes the best cluster's points of a [`Grounding`] and maps them into the
//! world with the calibration's `world_from_nerf`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clipgrasp_core::Progress;
use clipgrasp_grasp::nalgebra::Point3;
use clipgrasp_grasp::{
    plan_pick, AnalyticScene, Calibration, FieldGeometryConfig, FieldScene, GeometryRecord,
    PickConfig, PickPlan, PickPlanFile, PlanTiming, SceneGeometry, TargetPoint,
};
use clipgrasp_query::{Grounding, QueryEngine};

use crate::error::{invalid, read_config, PipelineError, Result};
use crate::query::TextQuery;

/// Margin (world units) of the best cluster's box when its points become target points.
pub const TARGET_MARGIN: f64 = 0.01;

/// The grounding's target points (its best cluster's, see [`Grounding::target_points`]) in
/// the world frame of the calibration.
pub fn target_points(g: &Grounding, calib: &Calibration, margin: f64) -> Vec<TargetPoint> {
    g.target_points(margin)
        .map(|p| TargetPoint {
            position: calib.world_from_nerf.point(&Point3::new(
                p[0] as f64,
                p[1] as f64,
                p[2] as f64,
            )),
            relevancy: p[3] as f64,
        })
        .collect()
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
    pub fn record(&self) -> GeometryRecord {
        match self {
            Geometry::Analytic(a) => GeometryRecord::Analytic {
                shapes: a.shapes.len(),
                table_z: a.table_z,
            },
            Geometry::Field(f) => GeometryRecord::Run {
                field: f.stats().clone(),
            },
        }
    }

    /// The σ1 of `run` when there is one, else `analytic`.
    pub fn load(
        run: Option<&Path>,
        analytic: Option<AnalyticScene>,
        calib: &Calibration,
        table_height: Option<f64>,
        cfg: &FieldGeometryConfig,
    ) -> Result<Geometry> {
        match (run, analytic) {
            (Some(run), _) => Ok(Geometry::Field(Box::new(run_geometry(
                run,
                calib,
                table_height,
                cfg,
            )?))),
            (None, Some(a)) => Ok(Geometry::Analytic(a)),
            (None, None) => Err(invalid!(
                "scene geometry: pass --run <RUN> (radiance field) or --scene-geometry <geom.json>"
            )),
        }
    }

    /// "run" or "analytic".
    pub fn source(&self) -> &'static str {
        match self {
            Geometry::Analytic(_) => "analytic",
            Geometry::Field(_) => "run",
        }
    }
}

/// The calibration file to use: `calib`, or with a run the `scene.json` beside the run's
/// training data.
pub fn calibration_path(calib: Option<&Path>, run: Option<&Path>) -> Result<PathBuf> {
    if let Some(c) = calib {
        return Ok(c.to_path_buf());
    }
    let Some(run) = run else {
        return Err(invalid!(
            "--calib <calib.json|scene.json> is required (it holds world_from_base)"
        ));
    };
    let cfg = clipgrasp_field::read_run_config(run)?;
    match cfg.data.parent().map(|d| d.join("scene.json")) {
        Some(s) if s.is_file() => {
            tracing::info!("calibration: {} (beside the run's data)", s.display());
            Ok(s)
        }
        _ => Err(invalid!(
            "--calib is required: the run {} was trained on {}, which has no scene.json beside it",
            run.display(),
            cfg.data.display()
        )),
    }
}

/// σ1 of the run in `dir` as scene geometry.
pub fn run_geometry(
    dir: &Path,
    calib: &Calibration,
    table_height: Option<f64>,
    cfg: &FieldGeometryConfig,
) -> Result<FieldScene> {
    let t0 = Instant::now();
    let loaded = clipgrasp_field::open_rgb(dir)?;
    let t_load = t0.elapsed().as_secs_f64();
    let scene = FieldScene::new(&loaded.field, calib.world_from_nerf, table_height, cfg)?;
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

/// Reads and validates an analytic geometry file.
pub fn analytic_geometry(path: &Path) -> Result<AnalyticScene> {
    let scene: AnalyticScene = read_config(path, "scene geometry")?;
    scene
        .validate()
        .map_err(|e| invalid!("scene geometry {}: {e}", path.display()))?;
    Ok(scene)
}

/// Reads a `PickConfig` (defaults when `None`).
pub fn pick_config(path: Option<&Path>) -> Result<PickConfig> {
    path.map_or(Ok(PickConfig::default()), |p| read_config(p, "PickConfig"))
}

/// Grounds `q` in the feature field of `run`, for the planner.
pub fn ground_text(run: &Path, q: &TextQuery, progress: &dyn Progress) -> Result<Grounding> {
    let engine = QueryEngine::open(run, None)?;
    ground_for_grasp(&engine, q, progress)
}

/// Grounds `q` with an opened run; an error when nothing relevant is found.
pub fn ground_for_grasp(
    engine: &QueryEngine,
    q: &TextQuery,
    progress: &dyn Progress,
) -> Result<Grounding> {
    let g = crate::query::ground(engine, q, progress)?;
    if g.clusters.is_empty() {
        return Err(PipelineError::NothingFound {
            query: q.text.clone(),
            run: engine.dir.clone(),
        });
    }
    Ok(g)
}

/// Plans the pick of `grounding`'s target in `geometry`.
pub fn plan(
    geometry: &dyn SceneGeometry,
    grounding: &Grounding,
    calib: &Calibration,
    cfg: &PickConfig,
) -> Result<(PickPlan, usize)> {
    let target = target_points(grounding, calib, TARGET_MARGIN);
    if target.is_empty() {
        return Err(invalid!(
            "grounding {:?} has no points in its best cluster",
            grounding.query
        ));
    }
    let plan = plan_pick(geometry, &target, calib, cfg).map_err(|cause| PipelineError::NoPick {
        query: grounding.query.clone(),
        cause,
    })?;
    Ok((plan, target.len()))
}

/// Where the grounding comes from.
#[derive(Clone, Debug)]
pub enum GroundingSource {
    /// A `grounding.json`.
    File(PathBuf),
    /// A text query grounded by the run's feature field.
    Text(TextQuery),
}

/// `clipgrasp grasp`.
#[derive(Clone, Debug)]
pub struct GraspOptions {
    pub grounding: GroundingSource,
    /// Radiance-field run: its σ1 is the scene geometry (and its feature field grounds text).
    pub run: Option<PathBuf>,
    /// Analytic scene geometry in the world frame (instead of a run's σ1).
    pub scene_geometry: Option<PathBuf>,
    /// Calibration (or a generated scene's `scene.json`); see [`calibration_path`].
    pub calib: Option<PathBuf>,
    /// Output `grasp.json`.
    pub out: PathBuf,
    /// Grasps to report.
    pub top_k: usize,
    /// Planner settings (`PickConfig` JSON).
    pub config: Option<PathBuf>,
}

/// Plans a grasp (see the module header) and writes `grasp.json`.
pub fn grasp(o: &GraspOptions, progress: &dyn Progress) -> Result<PickPlanFile> {
    let t0 = Instant::now();
    if o.top_k == 0 {
        return Err(invalid!("--top-k must be at least 1"));
    }
    if o.run.is_none() && o.scene_geometry.is_none() {
        return Err(invalid!(
            "scene geometry: pass --run <RUN> (radiance field) or --scene-geometry <geom.json>"
        ));
    }
    let grounding = match (&o.grounding, &o.run) {
        (GroundingSource::File(g), _) => Grounding::load(g)?,
        (GroundingSource::Text(q), Some(run)) => ground_text(run, q, progress)?,
        (GroundingSource::Text(_), None) => {
            return Err(invalid!(
                "a text query needs --run <RUN> with a feature field (or pass --grounding)"
            ))
        }
    };
    let (calib, table_height) =
        Calibration::load_with_table(&calibration_path(o.calib.as_deref(), o.run.as_deref())?)?;
    let mut cfg = pick_config(o.config.as_deref())?;
    cfg.grasp.top_k = o.top_k;
    let t_geom = Instant::now();
    let analytic = match (&o.run, &o.scene_geometry) {
        (None, Some(g)) => Some(analytic_geometry(g)?),
        _ => None,
    };
    let geometry = Geometry::load(o.run.as_deref(), analytic, &calib, table_height, &cfg.field)?;
    let geom_ms = t_geom.elapsed().as_secs_f64() * 1e3;
    let t_plan = Instant::now();
    let (plan, targets) = plan(geometry.scene(), &grounding, &calib, &cfg)?;
    let plan_ms = t_plan.elapsed().as_secs_f64() * 1e3;
    let mut file = PickPlanFile::new(&plan, &grounding.query, grounding.minus.as_deref());
    file.target_points = Some(targets);
    file.geometry = Some(geometry.record());
    file.timing_ms = Some(PlanTiming {
        geometry: geom_ms,
        plan: plan_ms,
        total: t0.elapsed().as_secs_f64() * 1e3,
    });
    file.write(&o.out)?;
    Ok(file)
}
