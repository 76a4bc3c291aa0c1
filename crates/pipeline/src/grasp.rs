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
    AnalyticScene, Calibration, FieldScene, GeometryRecord, PickConfig, PickPlanFile, PlanTiming,
    SceneGeometry, TargetPoint,
};
use clipgrasp_query::Grounding;

use crate::error::{invalid, read_config, PipelineError, Result};
use crate::query::Query;
use crate::service::{Service, ServiceOptions};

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

/// Where the grounding comes from.
#[derive(Clone, Debug)]
pub enum GroundingSource {
    /// A `grounding.json`.
    File(PathBuf),
    /// A text query grounded by the run's feature field (read with the model's nouns,
    /// [`Query::read`]).
    Text(Query),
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
    if matches!(o.grounding, GroundingSource::Text(_)) && o.run.is_none() {
        return Err(invalid!(
            "a text query needs --run <RUN> with a feature field (or pass --grounding)"
        ));
    }
    let mut pick = pick_config(o.config.as_deref())?;
    pick.grasp.top_k = o.top_k;
    let service = Service::open(&ServiceOptions {
        run: o.run.clone(),
        model: None,
        geometry_only: matches!(o.grounding, GroundingSource::File(_)),
        // An analytic geometry is the planner's only without a run.
        scene_geometry: o.run.is_none().then(|| o.scene_geometry.clone()).flatten(),
        calib: o.calib.clone(),
        pick,
    })?;
    let grounding = match &o.grounding {
        GroundingSource::File(g) => Grounding::load(g)?,
        GroundingSource::Text(q) => {
            let g = service.ground(&service.read(q.clone())?, progress)?;
            if g.clusters.is_empty() {
                return Err(PipelineError::NothingFound {
                    query: q.text.clone(),
                    run: o.run.clone().unwrap_or_default(),
                });
            }
            g
        }
    };
    let geom_ms = service.planner()?.build_ms;
    let answer = service.plan(&grounding)?;
    let mut file = answer.file;
    file.timing_ms = Some(PlanTiming {
        geometry: geom_ms,
        plan: answer.plan_ms,
        total: t0.elapsed().as_secs_f64() * 1e3,
    });
    file.write(&o.out)?;
    Ok(file)
}
