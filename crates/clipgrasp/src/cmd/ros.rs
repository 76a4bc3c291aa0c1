//! `clipgrasp ros`: a ROS1 node (rosrust) that answers text queries with a grasp.
//!
//! Subscribes `/clipgrasp/query` (std_msgs/String: plain text, or JSON
//! `{"query": "...", "minus": "..."}`); publishes `/clipgrasp/grasp_pose`
//! (geometry_msgs/PoseStamped, frame `panda_link0`), `/clipgrasp/trajectory`
//! (trajectory_msgs/JointTrajectory, joints `panda_joint1..7`), `/clipgrasp/markers`
//! (visualization_msgs/MarkerArray for RViz) and `/clipgrasp/status` (std_msgs/String, `ok: ...`
//! or `error: ...`). All four outputs are latched. A bad query gives an error status
//! and the node keeps serving; a master that is not up yet is retried with a log line.
//!
//! Scene geometry: with `--run <RUN>`, the σ1 of the run's radiance field
//! (`clipgrasp_grasp::field_scene::FieldScene`, built once at start); otherwise the analytic
//! `--scene-geometry`.
//!
//! Grounding: with `--run` of a run that has a feature field, the text (and `minus`) is grounded
//! by the feature field exactly as `clipgrasp query` does (`clipgrasp_query::QueryEngine`,
//! opened once at start). Without a feature field, `--scene-geometry` with object `names` (e.g.
//! `clipgrasp grasp-gt geometry` of a generated scene) is a ground-truth stand-in: the query is
//! matched against the names (no part queries).
//!
//! Built only with `--features ros` (needs `ROSRUST_MSG_PATH`, see `.ci/ros-setup.sh`);
//! otherwise the subcommand says how to get it.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use clipgrasp_grasp::frames::Calibration;
use clipgrasp_grasp::pick::{plan_pick, PickConfig, PickPlan};
use clipgrasp_grasp::scene::{AnalyticScene, SceneGeometry};

use super::grasp::Geometry;

/// `clipgrasp ros ...`
#[derive(Args, Debug)]
pub struct RosArgs {
    /// Radiance-field run folder: its σ1 is the scene geometry.
    #[arg(long)]
    run: Option<PathBuf>,
    /// Scene geometry with object `names` (world frame): the ground-truth grounding stand-in
    /// when the run has no feature field, and the geometry when no --run is given.
    #[arg(long)]
    scene_geometry: Option<PathBuf>,
    /// Calibration with `world_from_base` (and optional `world_from_nerf`, `table_height`);
    /// with --run it defaults to the `scene.json` beside the run's training data.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Planner settings (`PickConfig` JSON).
    #[arg(long)]
    config: Option<PathBuf>,
    /// ROS node name.
    #[arg(long, default_value = "clipgrasp")]
    name: String,
    /// Seconds between attempts to reach the ROS master.
    #[arg(long, default_value_t = 1.0)]
    retry_s: f64,
    /// Give up when no master answered for this many seconds (0: keep trying).
    #[arg(long, default_value_t = 0.0)]
    max_wait_s: f64,
    /// Exit after answering this many queries (0: serve until shut down).
    #[arg(long, default_value_t = 0)]
    max_queries: usize,
}

/// How queries become target points.
pub enum Grounder {
    /// The run's feature field.
    Field(Box<clipgrasp_query::QueryEngine>),
    /// Object names of an analytic scene (ground-truth stand-in).
    Names(AnalyticScene),
}

impl Grounder {
    /// For the log line.
    #[cfg_attr(not(feature = "ros"), allow(dead_code))]
    pub fn describe(&self) -> String {
        match self {
            Grounder::Field(e) => format!("feature field of {}", e.dir.display()),
            Grounder::Names(a) => format!("{} object names", a.names.len()),
        }
    }
}

/// What the node computed for one query.
#[cfg_attr(not(feature = "ros"), allow(dead_code))]
pub struct Answer {
    /// What the query was matched to (object name or best cluster).
    pub target: String,
    /// The plan.
    pub plan: PickPlan,
    /// One-line summary for the status topic.
    pub summary: String,
}

/// Parse a query message: plain text, or JSON with `query` and optional `minus`.
#[cfg_attr(not(feature = "ros"), allow(dead_code))]
pub fn parse_query(data: &str) -> Result<(String, Option<String>), String> {
    let t = data.trim();
    if t.starts_with('{') {
        let v: serde_json::Value =
            serde_json::from_str(t).map_err(|e| format!("query JSON is invalid: {e}"))?;
        let q = v
            .get("query")
            .and_then(|q| q.as_str())
            .filter(|q| !q.trim().is_empty())
            .map(String::from)
            .ok_or_else(|| "query JSON has no non-empty string \"query\"".to_string())?;
        let minus = v
            .get("minus")
            .and_then(|m| m.as_str())
            .filter(|m| !m.trim().is_empty())
            .map(String::from);
        return Ok((q, minus));
    }
    if t.is_empty() {
        return Err("empty query".into());
    }
    Ok((t.to_string(), None))
}

/// Answer one query (no ROS involved): ground it with `grounder`, plan the pick in `geometry`.
#[cfg_attr(not(feature = "ros"), allow(dead_code))]
pub fn answer(
    grounder: &Grounder,
    geometry: &dyn SceneGeometry,
    calib: &Calibration,
    cfg: &PickConfig,
    data: &str,
) -> Result<Answer, String> {
    let (text, minus) = parse_query(data)?;
    let (name, target) = match grounder {
        Grounder::Names(names) => {
            if minus.is_some() {
                return Err("part queries (minus) need --run with a feature field".into());
            }
            let (object, target) = names.ground_truth_target(&text, 0.008)?;
            (
                names
                    .names
                    .get(object)
                    .cloned()
                    .unwrap_or_else(|| "?".into()),
                target,
            )
        }
        Grounder::Field(engine) => {
            let g = super::grasp::ground_with_engine(engine, &text, minus.as_deref())
                .map_err(|e| format!("{e:#}"))?;
            let target = g.target_points(&calib.world_from_nerf, 0.01);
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
    let plan = plan_pick(geometry, &target, calib, cfg)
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

/// Run `clipgrasp ros`.
pub fn run(args: RosArgs) -> Result<()> {
    let analytic = match &args.scene_geometry {
        Some(p) => Some(super::grasp::load_geometry(p)?),
        None => None,
    };
    let has_feature_field = args.run.as_ref().is_some_and(|r| {
        r.join(clipgrasp_field::feature_run::FEATURE_CONFIG)
            .is_file()
    });
    let grounder = match (&args.run, &analytic) {
        (Some(run), _) if has_feature_field => Grounder::Field(Box::new(
            clipgrasp_query::QueryEngine::open(run, None)
                .map_err(|e| anyhow::anyhow!("opening {}: {e}", run.display()))?,
        )),
        (_, Some(a)) => {
            if a.names.is_empty() {
                anyhow::bail!(
                    "scene geometry {} has no `names`: the node cannot match queries",
                    args.scene_geometry.as_deref().unwrap_or(std::path::Path::new("?")).display()
                );
            }
            Grounder::Names(a.clone())
        }
        _ => anyhow::bail!(
            "queries need --run <RUN> with a feature field (`clipgrasp train feature`), or --scene-geometry with object names"
        ),
    };
    if !(args.retry_s.is_finite() && args.retry_s > 0.0) {
        anyhow::bail!(
            "--retry-s must be a positive number of seconds, got {}",
            args.retry_s
        );
    }
    let calib_path = super::grasp::resolve_calib_path(args.calib.as_deref(), args.run.as_deref())?;
    let (calib, table_height) = Calibration::load_with_table(&calib_path)?;
    let cfg = super::grasp::load_config(args.config.as_deref())?;
    let geometry = match (&args.run, analytic) {
        (Some(run), _) => Geometry::Field(Box::new(super::grasp::load_run_geometry(
            run,
            &calib,
            table_height,
            &cfg.field,
        )?)),
        (None, Some(a)) => Geometry::Analytic(a),
        (None, None) => anyhow::bail!("scene geometry: pass --run <RUN> or --scene-geometry"),
    };
    serve(args, grounder, geometry, calib, cfg)
}

#[cfg(not(feature = "ros"))]
fn serve(
    _args: RosArgs,
    _grounder: Grounder,
    _geometry: Geometry,
    _calib: Calibration,
    _cfg: PickConfig,
) -> Result<()> {
    anyhow::bail!(
        "this clipgrasp was built without ROS support: `source .ci/ros-setup.sh && cargo build --release -p clipgrasp --features ros`"
    )
}

#[cfg(feature = "ros")]
fn serve(
    args: RosArgs,
    grounder: Grounder,
    geometry: Geometry,
    calib: Calibration,
    cfg: PickConfig,
) -> Result<()> {
    node::serve(args, grounder, geometry, calib, cfg)
}

#[cfg(feature = "ros")]
mod node {
    use std::sync::mpsc;
    use std::time::{Duration, Instant};

    use anyhow::{bail, Result};
    use clipgrasp_grasp::frames::Calibration;
    use clipgrasp_grasp::nalgebra::{Isometry3, Point3};
    use clipgrasp_grasp::panda::{self, EndFrame};
    use clipgrasp_grasp::pick::PickConfig;
    use rosrust_msg::{geometry_msgs, std_msgs, trajectory_msgs, visualization_msgs};

    use super::{answer, Answer, Geometry, Grounder, RosArgs};

    const BASE_FRAME: &str = "panda_link0";

    fn connect(args: &RosArgs) -> Result<()> {
        let master = std::env::var("ROS_MASTER_URI")
            .unwrap_or_else(|_| "http://localhost:11311 (default)".into());
        let start = Instant::now();
        loop {
            match rosrust::try_init_with_options(&args.name, true) {
                Ok(()) => {
                    tracing::info!("connected to the ROS master at {master} as /{}", args.name);
                    return Ok(());
                }
                Err(e) => {
                    let waited = start.elapsed().as_secs_f64();
                    if args.max_wait_s > 0.0 && waited >= args.max_wait_s {
                        bail!("no ROS master at {master} after {waited:.0} s: {e}");
                    }
                    tracing::warn!(
                        "ROS master at {master} not reachable ({e}); retrying in {:.1} s",
                        args.retry_s
                    );
                    std::thread::sleep(Duration::from_secs_f64(args.retry_s));
                }
            }
        }
    }

    fn header(stamp: rosrust::Time, seq: u32) -> std_msgs::Header {
        std_msgs::Header {
            seq,
            stamp,
            frame_id: BASE_FRAME.into(),
        }
    }

    fn pose_msg(p: &Isometry3<f64>) -> geometry_msgs::Pose {
        let t = p.translation.vector;
        let q = p.rotation.coords;
        geometry_msgs::Pose {
            position: geometry_msgs::Point {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            orientation: geometry_msgs::Quaternion {
                x: q.x,
                y: q.y,
                z: q.z,
                w: q.w,
            },
        }
    }

    fn point_msg(p: &Point3<f64>) -> geometry_msgs::Point {
        geometry_msgs::Point {
            x: p.x,
            y: p.y,
            z: p.z,
        }
    }

    fn color(r: f32, g: f32, b: f32, a: f32) -> std_msgs::ColorRGBA {
        std_msgs::ColorRGBA { r, g, b, a }
    }

    fn trajectory_msg(a: &Answer, h: std_msgs::Header) -> trajectory_msgs::JointTrajectory {
        let m = &a.plan.motion;
        trajectory_msgs::JointTrajectory {
            header: h,
            joint_names: m.joint_names.iter().map(|s| s.to_string()).collect(),
            points: m
                .points
                .iter()
                .map(|p| trajectory_msgs::JointTrajectoryPoint {
                    positions: p.positions.to_vec(),
                    velocities: p.velocities.to_vec(),
                    accelerations: Vec::new(),
                    effort: Vec::new(),
                    time_from_start: rosrust::Duration::from_nanos(
                        (p.time_from_start * 1e9).round() as i64,
                    ),
                })
                .collect(),
        }
    }

    fn markers_msg(
        a: &Answer,
        calib: &Calibration,
        h: &std_msgs::Header,
    ) -> visualization_msgs::MarkerArray {
        use visualization_msgs::Marker;
        let base_from_world = calib.world_from_base.inverse();
        let mut markers = vec![Marker {
            header: h.clone(),
            ns: "clipgrasp".into(),
            action: i32::from(Marker::DELETEALL),
            ..Default::default()
        }];
        for (i, g) in a.plan.grasps.iter().enumerate() {
            let best = i == a.plan.chosen;
            // An arrow along the approach ending at the TCP.
            let tip = Point3::from(g.base_from_tcp.translation.vector);
            let tail = g.base_from_tcp * Point3::new(0.0, 0.0, -0.1);
            markers.push(Marker {
                header: h.clone(),
                ns: "grasps".into(),
                id: i as i32,
                type_: i32::from(Marker::ARROW),
                action: i32::from(Marker::ADD),
                pose: geometry_msgs::Pose {
                    orientation: geometry_msgs::Quaternion {
                        w: 1.0,
                        ..Default::default()
                    },
                    ..Default::default()
                },
                points: vec![point_msg(&tail), point_msg(&tip)],
                scale: geometry_msgs::Vector3 {
                    x: 0.008,
                    y: 0.016,
                    z: 0.02,
                },
                color: if best {
                    color(0.1, 0.9, 0.2, 1.0)
                } else {
                    color(0.9, 0.7, 0.1, 0.6)
                },
                ..Default::default()
            });
        }
        let g = &a.plan.grasps[a.plan.chosen];
        markers.push(Marker {
            header: h.clone(),
            ns: "contacts".into(),
            id: 0,
            type_: i32::from(Marker::SPHERE_LIST),
            action: i32::from(Marker::ADD),
            pose: geometry_msgs::Pose {
                orientation: geometry_msgs::Quaternion {
                    w: 1.0,
                    ..Default::default()
                },
                ..Default::default()
            },
            points: g
                .contacts
                .iter()
                .map(|c| point_msg(&(base_from_world * c)))
                .collect(),
            scale: geometry_msgs::Vector3 {
                x: 0.012,
                y: 0.012,
                z: 0.012,
            },
            color: color(0.9, 0.1, 0.1, 1.0),
            ..Default::default()
        });
        markers.push(Marker {
            header: h.clone(),
            ns: "tcp_path".into(),
            id: 0,
            type_: i32::from(Marker::LINE_STRIP),
            action: i32::from(Marker::ADD),
            pose: geometry_msgs::Pose {
                orientation: geometry_msgs::Quaternion {
                    w: 1.0,
                    ..Default::default()
                },
                ..Default::default()
            },
            points: a
                .plan
                .motion
                .points
                .iter()
                .map(|p| {
                    let t = panda::fk(&p.positions, EndFrame::Tcp).translation.vector;
                    geometry_msgs::Point {
                        x: t.x,
                        y: t.y,
                        z: t.z,
                    }
                })
                .collect(),
            scale: geometry_msgs::Vector3 {
                x: 0.004,
                ..Default::default()
            },
            color: color(0.2, 0.4, 1.0, 1.0),
            ..Default::default()
        });
        visualization_msgs::MarkerArray { markers }
    }

    pub(super) fn serve(
        args: RosArgs,
        grounder: Grounder,
        geometry: Geometry,
        calib: Calibration,
        cfg: PickConfig,
    ) -> Result<()> {
        connect(&args)?;
        let ros = |e: rosrust::error::Error| anyhow::anyhow!("{e}");
        let mut pose_pub =
            rosrust::publish::<geometry_msgs::PoseStamped>("/clipgrasp/grasp_pose", 10)
                .map_err(ros)?;
        let mut traj_pub =
            rosrust::publish::<trajectory_msgs::JointTrajectory>("/clipgrasp/trajectory", 10)
                .map_err(ros)?;
        let mut marker_pub =
            rosrust::publish::<visualization_msgs::MarkerArray>("/clipgrasp/markers", 10)
                .map_err(ros)?;
        let mut status_pub =
            rosrust::publish::<std_msgs::String>("/clipgrasp/status", 10).map_err(ros)?;
        pose_pub.set_latching(true);
        traj_pub.set_latching(true);
        status_pub.set_latching(true);
        marker_pub.set_latching(true);
        let (tx, rx) = mpsc::channel::<String>();
        let _sub = rosrust::subscribe("/clipgrasp/query", 10, move |m: std_msgs::String| {
            // The receiver only goes away when the node shuts down.
            let _ = tx.send(m.data);
        })
        .map_err(ros)?;
        let send_status = |text: String| {
            if let Err(e) = status_pub.send(std_msgs::String { data: text }) {
                tracing::warn!("cannot publish /clipgrasp/status: {e}");
            }
        };
        send_status("ok: ready".into());
        tracing::info!(
            "serving /clipgrasp/query (grounding: {}, geometry: {})",
            grounder.describe(),
            geometry.describe()["source"]
        );
        let mut answered = 0usize;
        let mut seq = 0u32;
        while rosrust::is_ok() {
            let data = match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(d) => d,
                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            tracing::info!("query {data:?}");
            match answer(&grounder, geometry.scene(), &calib, &cfg, &data) {
                Ok(a) => {
                    seq = seq.wrapping_add(1);
                    let h = header(rosrust::now(), seq);
                    let g = &a.plan.grasps[a.plan.chosen];
                    let sent = pose_pub
                        .send(geometry_msgs::PoseStamped {
                            header: h.clone(),
                            pose: pose_msg(&g.base_from_tcp),
                        })
                        .and_then(|()| traj_pub.send(trajectory_msg(&a, h.clone())))
                        .and_then(|()| marker_pub.send(markers_msg(&a, &calib, &h)));
                    match sent {
                        Ok(()) => {
                            tracing::info!("{}: {}", a.target, a.summary);
                            send_status(a.summary);
                        }
                        Err(e) => send_status(format!("error: publishing failed: {e}")),
                    }
                }
                Err(e) => {
                    tracing::warn!("query {data:?}: {e}");
                    send_status(format!("error: {e}"));
                }
            }
            answered += 1;
            if args.max_queries > 0 && answered >= args.max_queries {
                // Give latched subscribers a moment to receive the last messages.
                std::thread::sleep(Duration::from_millis(500));
                break;
            }
        }
        tracing::info!("shutting down after {answered} queries");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_parsing() {
        assert_eq!(
            parse_query("  the red mug \n"),
            Ok(("the red mug".to_string(), None))
        );
        assert_eq!(
            parse_query(r#"{"query": "the handle of a mug", "minus": "a mug"}"#),
            Ok(("the handle of a mug".to_string(), Some("a mug".to_string())))
        );
        assert!(parse_query(r#"{"query": " "}"#).is_err());
        assert!(parse_query("").is_err());
        assert!(parse_query("{not json").is_err());
        assert!(parse_query(r#"{"minus": "x"}"#).is_err());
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
            std::path::Path::new("calib.json"),
        )
        .expect("calib");
        let cfg = PickConfig::default();
        let names = Grounder::Names(scene.clone());
        let a = answer(&names, &scene, &calib, &cfg, "grab the green box").expect("answer");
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
        assert!(answer(&names, &scene, &calib, &cfg, "a banana").is_err());
        assert!(answer(&names, &scene, &calib, &cfg, "").is_err());
        let part = r#"{"query": "the lid of a can", "minus": "a can"}"#;
        assert!(answer(&names, &scene, &calib, &cfg, part).is_err());
    }
}
