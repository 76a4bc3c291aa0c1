//! The grasp stage: from a grounding (a `grounding.json`, or a text grounded by the run's
//! feature field) to Franka Hand grasps, the Panda joint solution and the pick trajectory, in
//! the σ1 geometry of the run's radiance field or an analytic geometry file, written as
//! `grasp.json` ([`PickPlanFile`]).
//!
//! Both go through the run's [`Service`]: the radiance field is read once, and the grounding
//! reaches the planner as target points without a JSON round trip
//! ([`crate::planner::target_points`]).

use std::path::PathBuf;
use std::time::Instant;

use clipgrasp_core::Progress;
use clipgrasp_grasp::{PickPlanFile, PlanTiming};
use clipgrasp_query::Grounding;

use crate::error::{invalid, Result};
use crate::planner::pick_config;
use crate::query::Query;
use crate::service::{Queries, Service, ServiceOptions};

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
    /// Calibration (or a generated scene's `scene.json`); see
    /// [`crate::planner::calibration_path`].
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
        queries: match o.grounding {
            GroundingSource::File(_) => Queries::None,
            GroundingSource::Text(_) => Queries::Required,
        },
        // An analytic geometry is the planner's only without a run.
        scene_geometry: o.run.is_none().then(|| o.scene_geometry.clone()).flatten(),
        calib: o.calib.clone(),
        pick,
    })?;
    let answer = match &o.grounding {
        GroundingSource::File(g) => service.plan(&Grounding::load(g)?)?,
        GroundingSource::Text(q) => service.answer(&service.read(q.clone())?, progress)?,
    };
    let geom_ms = service.planner()?.build_ms;
    let mut file = answer.file;
    file.timing_ms = Some(PlanTiming {
        geometry: geom_ms,
        plan: answer.plan_ms,
        total: t0.elapsed().as_secs_f64() * 1e3,
    });
    file.write(&o.out)?;
    Ok(file)
}
