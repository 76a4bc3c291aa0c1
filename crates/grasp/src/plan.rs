//! `grasp.json`, the pick plan as a file: the one type of it, written by `clipgrasp grasp`, the
//! demo and the ROS node's callers, and read back by the ground-truth scorer
//! (`clipgrasp_eval::score_plan`). Poses are given in both frames (`base` = `panda_link0`, `world`),
//! each as position, unit quaternion (x, y, z, w) and row-major homogeneous matrix.

use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::error::GraspError;
use crate::field_scene::FieldSceneStats;
use crate::panda::Joints;
use crate::pick::PickPlan;
use crate::types::Grasp;

/// A pose as `grasp.json` writes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    pub position: [f64; 3],
    pub quaternion_xyzw: [f64; 4],
    /// Row-major 4x4 homogeneous matrix (derived; not read back).
    #[serde(default)]
    pub matrix: [[f64; 4]; 4],
}

impl PoseRecord {
    pub fn new(p: &Isometry3<f64>) -> Self {
        let t = p.translation.vector;
        let q = p.rotation.coords;
        let m = p.to_homogeneous();
        Self {
            position: [t.x, t.y, t.z],
            quaternion_xyzw: [q.x, q.y, q.z, q.w],
            matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
        }
    }

    /// The pose (the quaternion normalised).
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.position;
        let [qx, qy, qz, qw] = self.quaternion_xyzw;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)),
        )
    }
}

/// One grasp of the plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspRecord {
    /// TCP pose in `panda_link0`.
    pub base: PoseRecord,
    /// TCP pose in the world.
    pub world: PoseRecord,
    /// Object width between the contacts (m).
    pub width_m: f64,
    /// Finger opening on approach (m).
    pub opening_m: f64,
    pub contacts_world: Vec<[f64; 3]>,
    pub score: f64,
    pub relevancy: f64,
    pub antipodal: f64,
    pub clearance: f64,
    pub top_down: f64,
    /// Contact patch in [0, 1] (fraction of the finger pads on the solid); absent in plans
    /// written before it existed.
    #[serde(default)]
    pub patch: Option<f64>,
    /// The arm configuration reaching it.
    pub q: Joints,
}

impl GraspRecord {
    pub fn new(g: &Grasp) -> Self {
        Self {
            base: PoseRecord::new(&g.base_from_tcp),
            world: PoseRecord::new(&g.world_from_tcp),
            width_m: g.width,
            opening_m: g.opening,
            contacts_world: g.contacts.iter().map(|c| [c.x, c.y, c.z]).collect(),
            score: g.score,
            relevancy: g.relevancy,
            antipodal: g.antipodal,
            clearance: g.clearance,
            top_down: g.top_down,
            patch: Some(g.patch),
            q: g.ik.q,
        }
    }
}

/// A named waypoint of the pick motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WaypointRecord {
    pub name: String,
    pub time: f64,
    pub q: Joints,
    pub gripper_m: f64,
    /// TCP pose in `panda_link0`.
    pub tcp: PoseRecord,
}

/// One point of the timed joint trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPointRecord {
    pub time_from_start: f64,
    pub positions: Joints,
    pub velocities: Joints,
    pub gripper_m: f64,
}

/// The timed joint trajectory (`panda_joint1..7`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    pub joint_names: Vec<String>,
    pub peak_velocity_fraction: f64,
    pub points: Vec<TrajectoryPointRecord>,
}

/// The scene geometry the plan was made in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "lowercase")]
pub enum GeometryRecord {
    /// Analytic shapes of a geometry file.
    Analytic { shapes: usize, table_z: Option<f64> },
    /// σ1 of a radiance-field run.
    Run { field: FieldSceneStats },
}

/// Timings of `clipgrasp grasp`, in milliseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanTiming {
    pub geometry: f64,
    pub plan: f64,
    pub total: f64,
}

/// `grasp.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PickPlanFile {
    /// Always `panda_link0`: the frame of `base` poses and of the trajectory.
    pub frame: String,
    /// The query the target came from.
    #[serde(default)]
    pub query: String,
    #[serde(default)]
    pub minus: Option<String>,
    /// Best first.
    pub grasps: Vec<GraspRecord>,
    /// Index in `grasps` of the grasp the motion picks.
    pub chosen: usize,
    /// Its joint solution.
    pub joint_solution: Joints,
    /// Why better-scored grasps were passed over.
    #[serde(default)]
    pub skipped: Vec<String>,
    /// The target as given yielded no grasp; these come from the surface within
    /// `grasp.widen_radius` of it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub widened: bool,
    pub waypoints: Vec<WaypointRecord>,
    pub trajectory: TrajectoryRecord,
    /// Target points the grasps were planned on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_points: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometry: Option<GeometryRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing_ms: Option<PlanTiming>,
}

impl PickPlanFile {
    /// The file of a plan for `query` (`minus`: the subtracted text of a part query).
    pub fn new(plan: &PickPlan, query: &str, minus: Option<&str>) -> Self {
        let m = &plan.motion;
        Self {
            frame: "panda_link0".into(),
            query: query.into(),
            minus: minus.map(str::to_string),
            grasps: plan.grasps.iter().map(GraspRecord::new).collect(),
            chosen: plan.chosen,
            joint_solution: plan.grasps[plan.chosen].ik.q,
            skipped: plan.skipped.clone(),
            widened: plan.widened,
            waypoints: m
                .waypoints
                .iter()
                .map(|w| WaypointRecord {
                    name: w.name.clone(),
                    time: w.time,
                    q: w.q,
                    gripper_m: w.gripper,
                    tcp: PoseRecord::new(&w.base_from_tcp),
                })
                .collect(),
            trajectory: TrajectoryRecord {
                joint_names: m.joint_names.iter().map(|s| s.to_string()).collect(),
                peak_velocity_fraction: m.peak_velocity_fraction,
                points: m
                    .points
                    .iter()
                    .map(|p| TrajectoryPointRecord {
                        time_from_start: p.time_from_start,
                        positions: p.positions,
                        velocities: p.velocities,
                        gripper_m: p.gripper,
                    })
                    .collect(),
            },
            target_points: None,
            geometry: None,
            timing_ms: None,
        }
    }

    /// Parses `grasp.json` text; `path` names the source in errors.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Self, GraspError> {
        let p: PickPlanFile = serde_json::from_str(text).map_err(|cause| GraspError::PlanJson {
            path: path.to_path_buf(),
            cause,
        })?;
        if p.chosen >= p.grasps.len() {
            return Err(GraspError::PlanChosen {
                path: path.to_path_buf(),
                chosen: p.chosen,
                grasps: p.grasps.len(),
            });
        }
        Ok(p)
    }

    /// Reads a `grasp.json`.
    pub fn load(path: &Path) -> Result<Self, GraspError> {
        let text = std::fs::read_to_string(path).map_err(|cause| GraspError::PlanRead {
            path: path.to_path_buf(),
            cause,
        })?;
        Self::from_json_str(&text, path)
    }

    /// Writes it atomically (pretty JSON).
    pub fn write(&self, path: &Path) -> Result<(), clipgrasp_core::CoreError> {
        clipgrasp_core::write_json_atomic(path, self)
    }

    /// The chosen grasp (`chosen` is checked on reading; a plan built here always has it).
    pub fn chosen_grasp(&self) -> Option<&GraspRecord> {
        self.grasps.get(self.chosen)
    }

    /// Duration of the trajectory (s).
    pub fn duration(&self) -> f64 {
        self.trajectory
            .points
            .last()
            .map_or(0.0, |p| p.time_from_start)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn poses_round_trip_and_bad_files_name_themselves() {
        let iso = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.1, 1.2)),
        );
        let r = PoseRecord::new(&iso);
        let back = r.isometry();
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-15);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
        assert!((r.matrix[0][3] - 0.1).abs() < 1e-15 && r.matrix[3][3] == 1.0);
        let path = Path::new("plan.json");
        let e = PickPlanFile::from_json_str("{\"frame\": 1}", path).expect_err("not a plan");
        assert!(
            e.to_string()
                .starts_with("plan.json is not a valid grasp.json"),
            "{e}"
        );
    }
}
