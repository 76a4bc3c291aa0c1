//! The planner's side of the pipeline: the scene geometry it plans in (σ1 of a loaded
//! radiance field, or an analytic geometry file), the calibration file to use, the planner
//! settings, and a grounding's target points in the world frame ([`target_points`]: the
//! grounding reaches the planner without a JSON round trip).

use std::path::{Path, PathBuf};

use clipgrasp_grasp::nalgebra::Point3;
use clipgrasp_grasp::{
    AnalyticScene, Calibration, FieldScene, GeometryRecord, PickConfig, SceneGeometry, TargetPoint,
};
use clipgrasp_query::Grounding;

use crate::error::{invalid, read_config, Result};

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
