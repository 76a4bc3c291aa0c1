//! The one answering service: a run loaded once (its radiance field, and its feature field
//! with the text tower when it has one), the planner's geometry built from that same field,
//! and text -> grounding -> grasp with one summary line. The ROS node and the web viewer each
//! hold a [`Service`]; the CLI's `query` and `grasp` stages, the demo and the grasp
//! benchmark make the same calls.
//!
//! Reading the radiance field is the expensive part of opening a run, and it happens once:
//! the feature field's [`QueryEngine`] carries the radiance field it was trained against, and
//! the planner's σ1 geometry ([`FieldScene`]) is built from that, not read again.
//!
//! Without a feature field, an analytic geometry with object `names` (e.g. `clipgrasp grasp-gt
//! geometry` of a generated scene) is a ground-truth stand-in for grounding: a query is matched
//! against the names (no part queries).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use clipgrasp_core::Progress;
use clipgrasp_field::{open_rgb, LoadedRgb, FEATURE_CONFIG};
use clipgrasp_grasp::{
    plan_pick, AnalyticScene, Calibration, FieldScene, PickConfig, PickPlan, PickPlanFile,
    TargetPoint,
};
use clipgrasp_query::{Grounding, QueryEngine};

use crate::error::{invalid, PipelineError, Result};
use crate::planner::{analytic_geometry, calibration_path, target_points, Geometry, TARGET_MARGIN};
use crate::query::Query;

/// What [`Service::open`] loads.
#[derive(Clone, Debug, Default)]
pub struct ServiceOptions {
    /// Run folder: its radiance field's σ1 is the geometry; its feature field (if any)
    /// grounds text.
    pub run: Option<PathBuf>,
    /// Text encoder of the feature field (default: the model the feature maps were made
    /// with).
    pub model: Option<String>,
    /// Whether text queries must be answerable (see [`Queries`]).
    pub queries: Queries,
    /// Analytic geometry with object `names`: the grounding stand-in without a feature field,
    /// and the geometry without a run.
    pub scene_geometry: Option<PathBuf>,
    /// Calibration (see [`calibration_path`]).
    pub calib: Option<PathBuf>,
    /// Planner settings.
    pub pick: PickConfig,
}

/// Whether a service must ground text.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Queries {
    /// When the run has a feature field (the viewer: a radiance field alone still renders).
    #[default]
    Optional,
    /// Always: opening fails without a feature field or object names (the ROS node, the
    /// query stage, the grasp stage with a text).
    Required,
    /// Never: only the radiance field is read (the grasp stage with a `grounding.json`).
    None,
}

/// How queries are grounded.
enum Grounder {
    /// The run's feature field.
    Field(Box<QueryEngine>),
    /// Object names of an analytic scene (ground-truth stand-in).
    Names(AnalyticScene),
    /// Nothing to ground with (a run without a feature field).
    None,
}

/// The planner's side: geometry, calibration, settings.
pub struct Planner {
    pub geometry: Geometry,
    pub calib: Calibration,
    pub cfg: PickConfig,
    /// Time to build the geometry (ms).
    pub build_ms: f64,
}

/// One query grounded and planned.
pub struct Answer {
    /// What the query was matched to (object name, or the best cluster).
    pub target: String,
    /// The grounding (absent when an object name was matched).
    pub grounding: Option<Grounding>,
    pub plan: PickPlan,
    /// The plan as `grasp.json` (target points and geometry recorded).
    pub file: PickPlanFile,
    /// One line for a status topic or a page (`ok: ...`).
    pub summary: String,
    /// Planning time, grounding excluded (ms).
    pub plan_ms: f64,
}

/// A loaded run that answers queries (see the module header).
pub struct Service {
    run: Option<PathBuf>,
    grounder: Grounder,
    /// The radiance field of a run whose feature field is not loaded.
    rgb_only: Option<LoadedRgb>,
    analytic: Option<AnalyticScene>,
    calib: Option<PathBuf>,
    pick: PickConfig,
    planner: OnceLock<std::result::Result<Planner, String>>,
}

impl Service {
    /// Loads what the options name (see the module header); the planner is built on first
    /// use ([`Service::planner`]).
    pub fn open(o: &ServiceOptions) -> Result<Service> {
        let analytic = o
            .scene_geometry
            .as_deref()
            .map(analytic_geometry)
            .transpose()?;
        let has_feature_field = o
            .run
            .as_ref()
            .is_some_and(|r| r.join(FEATURE_CONFIG).is_file());
        let names = analytic.as_ref().filter(|a| !a.names.is_empty());
        let (grounder, rgb_only) = match (&o.run, o.queries) {
            (Some(run), Queries::Optional | Queries::Required) if has_feature_field => (
                Grounder::Field(Box::new(QueryEngine::open(run, o.model.as_deref())?)),
                None,
            ),
            (run, q) => {
                let grounder = match (names, q) {
                    (Some(a), Queries::Optional | Queries::Required) => Grounder::Names(a.clone()),
                    (None, Queries::Required) => match run {
                        Some(run) => {
                            return Err(clipgrasp_field::FieldError::NoFeatureField {
                                dir: run.clone(),
                            }
                            .into())
                        }
                        None => return Err(invalid!(
                            "queries need --run <RUN> with a feature field (`clipgrasp train feature`), or --scene-geometry with object names"
                        )),
                    },
                    _ => Grounder::None,
                };
                (grounder, run.as_deref().map(open_rgb).transpose()?)
            }
        };
        if o.run.is_none() && analytic.is_none() {
            return Err(invalid!(
                "scene geometry: pass --run <RUN> (radiance field) or --scene-geometry <geom.json>"
            ));
        }
        Ok(Service {
            run: o.run.clone(),
            grounder,
            rgb_only,
            analytic,
            calib: o.calib.clone(),
            pick: o.pick.clone(),
            planner: OnceLock::new(),
        })
    }

    /// A service over a run folder alone (its calibration found beside its data); text is
    /// grounded when the run has a feature field.
    pub fn open_run(run: &Path, model: Option<&str>) -> Result<Service> {
        Self::open_run_with(run, model, Queries::Optional)
    }

    /// [`Service::open_run`], saying whether text must be grounded.
    pub fn open_run_with(run: &Path, model: Option<&str>, queries: Queries) -> Result<Service> {
        Self::open(&ServiceOptions {
            run: Some(run.to_path_buf()),
            model: model.map(str::to_string),
            queries,
            ..ServiceOptions::default()
        })
    }

    /// The feature field's engine, when the run has one.
    pub fn engine(&self) -> Option<&QueryEngine> {
        match &self.grounder {
            Grounder::Field(e) => Some(e),
            _ => None,
        }
    }

    /// The engine, or why text cannot be grounded.
    pub fn require_engine(&self) -> Result<&QueryEngine> {
        self.engine().ok_or_else(|| match &self.run {
            Some(run) => invalid!(
                "{} has no feature field: train one with `clipgrasp train feature` to query it",
                run.display()
            ),
            None => invalid!(
                "queries need --run <RUN> with a feature field (`clipgrasp train feature`), or --scene-geometry with object names"
            ),
        })
    }

    /// The radiance field of the run (the feature field's own when it is loaded).
    pub fn rgb(&self) -> Option<&LoadedRgb> {
        match (&self.grounder, &self.rgb_only) {
            (Grounder::Field(e), _) => Some(&e.run.rgb),
            (_, r) => r.as_ref(),
        }
    }

    /// The model's multi-word nouns, for reading instructions ([`Query::read`]).
    pub fn nouns(&self) -> &[String] {
        self.engine().map_or(&[], |e| &e.defaults.nouns)
    }

    /// Reads a message (JSON or free text) as a query with this model's nouns.
    pub fn parse(&self, message: &str) -> Result<Query> {
        Query::parse(message, self.nouns())
    }

    /// [`Query::read`] with this model's nouns.
    pub fn read(&self, q: Query) -> Result<Query> {
        q.read(self.nouns())
    }

    /// The planner: σ1 of the loaded radiance field (or the analytic geometry), the
    /// calibration, the settings; built once, on first use.
    pub fn planner(&self) -> Result<&Planner> {
        self.planner
            .get_or_init(|| self.build_planner().map_err(|e| e.to_string()))
            .as_ref()
            .map_err(|why| PipelineError::GraspsOff(why.clone()))
    }

    fn build_planner(&self) -> Result<Planner> {
        let (calib, table_height) = Calibration::load_with_table(&calibration_path(
            self.calib.as_deref(),
            self.run.as_deref(),
        )?)?;
        let t = Instant::now();
        let geometry = match (self.rgb(), &self.analytic) {
            (Some(rgb), _) => {
                let scene = FieldScene::new(
                    &rgb.field,
                    calib.world_from_nerf,
                    table_height,
                    &self.pick.field,
                )?;
                log_geometry(self.run.as_deref(), &scene, table_height);
                Geometry::Field(Box::new(scene))
            }
            (None, Some(a)) => Geometry::Analytic(a.clone()),
            (None, None) => {
                return Err(invalid!(
                "scene geometry: pass --run <RUN> (radiance field) or --scene-geometry <geom.json>"
            ))
            }
        };
        Ok(Planner {
            geometry,
            calib,
            cfg: self.pick.clone(),
            build_ms: t.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// Grounds `q` in the feature field (the model's score, the query's opacity) and logs the
    /// words the text model never saw in training.
    pub fn ground(&self, q: &Query, progress: &dyn Progress) -> Result<Grounding> {
        let engine = self.require_engine()?;
        if let Some(level) = q.level {
            engine.check_level(level)?;
        }
        crate::query::ground(engine, q, progress)
    }

    /// Plans the pick of `grounding`'s best cluster.
    pub fn plan(&self, grounding: &Grounding) -> Result<Answer> {
        let c = grounding
            .clusters
            .first()
            .map(|c| c.centroid)
            .unwrap_or_default();
        let target = format!("cluster at ({:.3}, {:.3}, {:.3})", c[0], c[1], c[2]);
        let p = self.planner()?;
        let points = target_points(grounding, &p.calib, TARGET_MARGIN);
        if points.is_empty() {
            return Err(invalid!(
                "grounding {:?} has no points in its best cluster",
                grounding.query
            ));
        }
        self.plan_points(
            &grounding.query,
            grounding.minus.as_deref(),
            target,
            Some(grounding.clone()),
            &points,
        )
    }

    fn plan_points(
        &self,
        text: &str,
        minus: Option<&str>,
        target: String,
        grounding: Option<Grounding>,
        points: &[TargetPoint],
    ) -> Result<Answer> {
        let p = self.planner()?;
        let t = Instant::now();
        let plan = plan_pick(p.geometry.scene(), points, &p.calib, &p.cfg).map_err(|cause| {
            PipelineError::NoPick {
                query: text.to_string(),
                cause: Box::new(cause),
            }
        })?;
        let plan_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut file = PickPlanFile::new(&plan, text, minus);
        file.target_points = Some(points.len());
        file.geometry = Some(p.geometry.record());
        let g = &plan.grasps[plan.chosen];
        let b = g.base_from_tcp.translation.vector;
        let summary = format!(
            "ok: {text:?} -> {target}: grasp at ({:.3}, {:.3}, {:.3}) in panda_link0, width {:.3} m, trajectory {:.2} s",
            b.x,
            b.y,
            b.z,
            g.width,
            plan.motion.points.last().map_or(0.0, |pt| pt.time_from_start)
        );
        Ok(Answer {
            target,
            grounding,
            plan,
            file,
            summary,
            plan_ms,
        })
    }

    /// Answers one query: grounds it (feature field, or the object names), plans the pick.
    pub fn answer(&self, q: &Query, progress: &dyn Progress) -> Result<Answer> {
        match &self.grounder {
            Grounder::Names(names) => {
                if q.minus.is_some() || q.within.is_some() || q.level.is_some() {
                    return Err(invalid!(
                        "part queries (minus, within) and levels need --run with a feature field"
                    ));
                }
                let (object, points) = names.ground_truth_target(&q.text, 0.008)?;
                let name = names
                    .names
                    .get(object)
                    .cloned()
                    .unwrap_or_else(|| "?".into());
                self.plan_points(&q.text, None, name, None, &points)
            }
            _ => {
                let g = self.ground(q, progress)?;
                if g.clusters.is_empty() {
                    return Err(PipelineError::NothingFound {
                        query: q.text.clone(),
                        run: self.run.clone().unwrap_or_default(),
                    });
                }
                self.plan(&g)
            }
        }
    }

    /// For the log: what grounds queries and what the planner plans in.
    pub fn describe(&self) -> String {
        let grounder = match &self.grounder {
            Grounder::Field(e) => format!("feature field of {}", e.dir.display()),
            Grounder::Names(a) => format!("{} object names", a.names.len()),
            Grounder::None => "nothing (no feature field)".into(),
        };
        let geometry = if self.rgb().is_some() {
            "run"
        } else {
            "analytic"
        };
        format!("queries grounded by {grounder}, grasps planned in the {geometry} geometry")
    }
}

fn log_geometry(run: Option<&Path>, scene: &FieldScene, table_height: Option<f64>) {
    let st = scene.stats();
    tracing::info!(
        "σ1 geometry of {}: grid {:?}, voxel {:.4} m, {} solid points ({} floater points removed), table {} at {}; built in {:.2} s",
        run.map_or_else(|| "?".into(), |r| r.display().to_string()),
        scene.geom().res,
        st.voxel_world,
        st.solid_points,
        st.removed_points,
        st.table_source,
        st.table_z.map_or("-".to_string(), |z| format!("{z:.4}")),
        st.build_ms / 1e3
    );
    if let (Some(e), Some(z)) = (st.table_field, table_height) {
        tracing::info!(
            "σ1 table estimate {:.4} vs calibrated {z:.4} ({:+.1} mm)",
            e.z,
            (e.z - z) * 1e3
        );
    }
}
