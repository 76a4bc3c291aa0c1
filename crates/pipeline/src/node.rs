//! A long-lived query answerer: everything the ROS node does except ROS. [`Node::open`] loads
//! the run once (the feature field that grounds text, the σ1 geometry, the calibration and
//! the planner settings); [`Node::answer`] turns one query message into a pick plan. Any
//! front end (the ROS node of `clipgrasp-ros`, a server) can call it repeatedly.
//!
//! A query message is plain text, or JSON [`QueryMessage`] (`{"query": "...", "minus":
//! "..."}`). Without a feature field, an analytic geometry with object `names` (e.g.
//! `clipgrasp grasp-gt geometry` of a generated scene) is a ground-truth stand-in: the query
//! is matched against the names (no part queries).

use std::path::{Path, PathBuf};

use clipgrasp_core::Progress;
use clipgrasp_grasp::{plan_pick, AnalyticScene, Calibration, PickConfig, PickPlan};
use clipgrasp_query::QueryEngine;
use serde::Deserialize;

use crate::error::{invalid, Result};
use crate::grasp::{
    analytic_geometry, calibration_path, pick_config, target_points, Geometry, TARGET_MARGIN,
};

/// The JSON form of a query message.
#[derive(Clone, Debug, PartialEq, Eq, Deserialize)]
pub struct QueryMessage {
    /// The text ("the red mug").
    pub query: String,
    /// A part query's subtracted text ("a mug").
    #[serde(default)]
    pub minus: Option<String>,
    /// An object-conditioned part query's object ("a mug").
    #[serde(default)]
    pub within: Option<String>,
    /// A forced feature level.
    #[serde(default)]
    pub level: Option<usize>,
}

impl QueryMessage {
    /// The query to ground; a plain "grasp the red mug by the handle" becomes the part query
    /// within the object ([`crate::query::TextQuery::instruction`]).
    pub fn text_query(&self) -> crate::query::TextQuery {
        if self.minus.is_none() && self.within.is_none() {
            return crate::query::TextQuery {
                level: self.level,
                ..crate::query::TextQuery::instruction(&self.query)
            };
        }
        crate::query::TextQuery {
            text: self.query.clone(),
            minus: self.minus.clone(),
            within: self.within.clone(),
            level: self.level,
        }
    }
}

impl QueryMessage {
    /// Plain text, or JSON with `query` and optional `minus`, `within`, `level`; blank texts
    /// are refused and a blank `minus` or `within` is dropped.
    pub fn parse(data: &str) -> Result<Self, String> {
        let t = data.trim();
        if t.starts_with('{') {
            let m: QueryMessage =
                serde_json::from_str(t).map_err(|e| format!("query JSON is invalid: {e}"))?;
            if m.query.trim().is_empty() {
                return Err("query JSON has no non-empty string \"query\"".into());
            }
            return Ok(QueryMessage {
                query: m.query,
                minus: m.minus.filter(|s| !s.trim().is_empty()),
                within: m.within.filter(|s| !s.trim().is_empty()),
                level: m.level,
            });
        }
        if t.is_empty() {
            return Err("empty query".into());
        }
        Ok(QueryMessage {
            query: t.to_string(),
            minus: None,
            within: None,
            level: None,
        })
    }
}

/// How queries become target points.
pub enum Grounder {
    /// The run's feature field.
    Field(Box<QueryEngine>),
    /// Object names of an analytic scene (ground-truth stand-in).
    Names(AnalyticScene),
}

impl Grounder {
    /// For the log.
    pub fn describe(&self) -> String {
        match self {
            Grounder::Field(e) => format!("feature field of {}", e.dir.display()),
            Grounder::Names(a) => format!("{} object names", a.names.len()),
        }
    }
}

/// What the node computed for one query.
pub struct Answer {
    /// What the query was matched to (object name or best cluster).
    pub target: String,
    pub plan: PickPlan,
    /// One line for a status topic (`ok: ...`).
    pub summary: String,
}

/// What [`Node::open`] loads.
#[derive(Clone, Debug, Default)]
pub struct NodeOptions {
    /// Radiance-field run: its σ1 is the geometry; its feature field (if any) grounds text.
    pub run: Option<PathBuf>,
    /// Analytic geometry with object `names`: the grounding stand-in without a feature field,
    /// and the geometry without a run.
    pub scene_geometry: Option<PathBuf>,
    /// Calibration (see [`calibration_path`]).
    pub calib: Option<PathBuf>,
    /// Planner settings (`PickConfig` JSON).
    pub config: Option<PathBuf>,
}

/// A loaded run that answers queries.
pub struct Node {
    pub grounder: Grounder,
    pub geometry: Geometry,
    pub calib: Calibration,
    pub cfg: PickConfig,
}

impl Node {
    /// Loads what the options name (see the module header).
    pub fn open(o: &NodeOptions) -> Result<Node> {
        let analytic = o
            .scene_geometry
            .as_deref()
            .map(analytic_geometry)
            .transpose()?;
        let has_feature_field = o
            .run
            .as_ref()
            .is_some_and(|r| r.join(clipgrasp_field::FEATURE_CONFIG).is_file());
        let grounder = match (&o.run, &analytic) {
            (Some(run), _) if has_feature_field => {
                Grounder::Field(Box::new(QueryEngine::open(run, None)?))
            }
            (_, Some(a)) => {
                if a.names.is_empty() {
                    return Err(invalid!(
                        "scene geometry {} has no `names`: the node cannot match queries",
                        o.scene_geometry
                            .as_deref()
                            .unwrap_or(Path::new("?"))
                            .display()
                    ));
                }
                Grounder::Names(a.clone())
            }
            _ => return Err(invalid!(
                "queries need --run <RUN> with a feature field (`clipgrasp train feature`), or --scene-geometry with object names"
            )),
        };
        let (calib, table_height) =
            Calibration::load_with_table(&calibration_path(o.calib.as_deref(), o.run.as_deref())?)?;
        let cfg = pick_config(o.config.as_deref())?;
        let geometry =
            Geometry::load(o.run.as_deref(), analytic, &calib, table_height, &cfg.field)?;
        Ok(Node {
            grounder,
            geometry,
            calib,
            cfg,
        })
    }

    /// Answers one query message: grounds it, plans the pick. The error is one line.
    pub fn answer(&self, data: &str, progress: &dyn Progress) -> Result<Answer, String> {
        let m = QueryMessage::parse(data)?;
        let text = &m.query;
        let (name, target) = match &self.grounder {
            Grounder::Names(names) => {
                if m.minus.is_some() || m.within.is_some() || m.level.is_some() {
                    return Err(
                        "part queries (minus, within) and levels need --run with a feature field"
                            .into(),
                    );
                }
                let (object, target) = names
                    .ground_truth_target(text, 0.008)
                    .map_err(|e| e.to_string())?;
                let name = names
                    .names
                    .get(object)
                    .cloned()
                    .unwrap_or_else(|| "?".into());
                (name, target)
            }
            Grounder::Field(engine) => {
                let g = crate::grasp::ground_for_grasp(engine, &m.text_query(), progress)
                    .map_err(|e| e.to_string())?;
                let target = target_points(&g, &self.calib, TARGET_MARGIN);
                if target.is_empty() {
                    return Err(format!("{text:?}: the best cluster has no points"));
                }
                let c = g.clusters.first().map(|c| c.centroid).unwrap_or_default();
                (
                    format!("cluster at ({:.3}, {:.3}, {:.3})", c[0], c[1], c[2]),
                    target,
                )
            }
        };
        let plan = plan_pick(self.geometry.scene(), &target, &self.calib, &self.cfg)
            .map_err(|e| format!("no pick for {text:?}: {e}"))?;
        let g = &plan.grasps[plan.chosen];
        let p = g.base_from_tcp.translation.vector;
        let summary = format!(
            "ok: {text:?} -> {name}: grasp at ({:.3}, {:.3}, {:.3}) in panda_link0, width {:.3} m, trajectory {:.2} s",
            p.x,
            p.y,
            p.z,
            g.width,
            plan.motion.points.last().map_or(0.0, |pt| pt.time_from_start)
        );
        Ok(Answer {
            target: name,
            plan,
            summary,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clipgrasp_core::Silent;

    #[test]
    fn query_parsing() {
        let plain = |q: &str| QueryMessage {
            query: q.into(),
            minus: None,
            within: None,
            level: None,
        };
        assert_eq!(
            QueryMessage::parse("  the red mug \n"),
            Ok(plain("the red mug"))
        );
        assert_eq!(
            QueryMessage::parse(r#"{"query": "the handle of a mug", "minus": "a mug"}"#),
            Ok(QueryMessage {
                query: "the handle of a mug".into(),
                minus: Some("a mug".into()),
                within: None,
                level: None,
            })
        );
        let Ok(within) = QueryMessage::parse(
            r#"{"query": "the handle of a mug", "within": "a mug", "level": 1}"#,
        ) else {
            panic!("a within query parses");
        };
        assert_eq!(within.within.as_deref(), Some("a mug"));
        assert_eq!(within.text_query().level, Some(1));
        assert_eq!(
            QueryMessage::parse(r#"{"query": "a mug", "minus": " "}"#),
            Ok(plain("a mug"))
        );
        assert!(QueryMessage::parse(r#"{"query": " "}"#).is_err());
        assert!(QueryMessage::parse("").is_err());
        assert!(QueryMessage::parse("{not json").is_err());
        assert!(QueryMessage::parse(r#"{"minus": "x"}"#).is_err());
    }

    #[test]
    fn answers_known_objects_and_rejects_others() {
        let scene: AnalyticScene = serde_json::from_str(
            r#"{"table_z": 0.0, "names": ["red can", "green box"], "shapes": [
                {"cylinder": {"base": [0.05, -0.05, 0.0], "radius": 0.03, "height": 0.12}},
                {"box": {"center": [0.05, 0.08, 0.05], "half": [0.03, 0.03, 0.05]}}]}"#,
        )
        .expect("scene");
        let calib = Calibration::from_json_str(
            r#"{"world_from_base": {"rotation_xyzw": [0,0,0,1], "translation": [-0.45, 0, 0]}}"#,
            Path::new("calib.json"),
        )
        .expect("calib");
        let node = Node {
            grounder: Grounder::Names(scene.clone()),
            geometry: Geometry::Analytic(scene),
            calib,
            cfg: PickConfig::default(),
        };
        let a = node.answer("grab the green box", &Silent).expect("answer");
        assert_eq!(a.target, "green box");
        let p = a.plan.grasps[a.plan.chosen]
            .world_from_tcp
            .translation
            .vector;
        assert!(
            (p.x - 0.05).abs() <= 0.03 && (p.y - 0.08).abs() <= 0.03 && p.z <= 0.1,
            "{p}"
        );
        assert!(a.summary.starts_with("ok: "));
        assert!(node.answer("a banana", &Silent).is_err());
        assert!(node.answer("", &Silent).is_err());
        let part = r#"{"query": "the lid of a can", "minus": "a can"}"#;
        assert!(node.answer(part, &Silent).is_err());
    }
}
