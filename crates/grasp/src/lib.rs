//! clipgrasp-grasp: from a grounded region to a Franka Panda pick.
//!
//! - [`panda`] (public): Franka Panda forward / inverse kinematics (FCI documentation).
//! - `frames`: similarity transforms (`world_from_nerf`, `world_from_base`), calibration.
//! - `scene`: the [`SceneGeometry`] trait the planner queries (occupancy, normals,
//!   table) and an analytic implementation (boxes, cylinders) for ground truth and tests.
//! - `field_scene`: the trained radiance field's σ1 as a [`SceneGeometry`] (occupancy
//!   by opacity per voxel, normals from ∇σ1, table plane from the σ1 surface).
//! - `hand`: the Franka Hand's collision model ([`HandModel`], sampled as [`HandSamples`]),
//!   its collision check ([`hand_collides`]) and the bounds of the object a grasp holds.
//! - `candidates`: antipodal contact pairs in the friction cone and the parallel-jaw poses
//!   around them (closing directions, contact patch, [`deepen`], [`densify_target`]).
//! - `grasp`: the planner ([`plan_grasps`], [`GraspConfig`], [`Grasp`]): candidates scored
//!   (relevancy, antipodality, contact patch, clearance, top-down), collision and
//!   reachability checks.
//! - `arm`: the Panda's links as capsules ([`ArmModel`]), checked against the occupancy and
//!   the table at a joint configuration; used by `grasp` and `motion`.
//! - `motion`: pre-grasp → grasp → close → lift joint trajectory within velocity limits.
//! - `pick`: grasps then motion in one call ([`plan_pick`]); `plan`: the plan as a file
//!   (`grasp.json`, [`PickPlanFile`]).
//! - `handeye`: the wrist camera's `flange_from_camera` file ([`HandEye`]) and the eye-in-hand
//!   `AX = XB` solver ([`solve_hand_eye`], Park & Martin 1994).
//! - `scan`: open-world capture, N reachable Panda poses whose wrist camera looks at a target
//!   from many directions, joined into one joint trajectory ([`plan_scan`], [`ScanPlanFile`]).
//!
//! Scoring a plan against a generated scene's ground truth lives in `clipgrasp-eval`.
//!
//! The grasp stage takes target points ([`TargetPoint`], world frame); turning a grounding
//! into them is the pipeline's job (`clipgrasp-pipeline`), so this crate does not depend on
//! the query stage. Modules are private except [`panda`]; the root re-exports the surface.
//!
//! Frames are named `<to>_from_<from>`; `base` is the robot's `panda_link0`, `world` the
//! metric frame shared by cameras and robot (+z up), `nerf` the run's reconstruction frame.

mod arm;
mod candidates;
mod error;
mod field_scene;
mod frames;
mod grasp;
mod hand;
mod handeye;
mod motion;
pub mod panda;
mod pick;
mod plan;
mod scan;
mod scene;
mod types;

pub use arm::{chain_frames, ArmContact, ArmModel, ArmSamples, Capsule};
pub use candidates::{contact_patch, deepen, densify_target};
pub use error::GraspError;
pub use field_scene::{
    FieldGeometryConfig, FieldScene, FieldSceneStats, OccupancyMode, TableEstimate, TableSource,
};
pub use frames::{Calibration, Similarity, SimilarityJson};
pub use grasp::{joint_distance, plan_grasps, plan_grasps_widened, Grasp, GraspConfig};
pub use hand::{
    approach_opening, hand_collides, held_object_bounds, HandBox, HandModel, HandSamples,
    MAX_OPENING,
};
pub use handeye::{
    load_pairs, pairs_from_json_value, rigid_from_json, solve_hand_eye, HandEye, HandEyePair,
    HandEyeResiduals, HandEyeSolution, CAMERA_CONVENTION, FLANGE_FROM_CAMERA_KEY,
    MIN_AXIS_SPREAD_DEG, MIN_POSES, MIN_ROTATION_DEG,
};
pub use motion::{plan_motion, Motion, MotionConfig, TrajectoryPoint, Waypoint, JOINT_NAMES};
pub use nalgebra;
pub use pick::{plan_pick, PickConfig, PickPlan};
pub use plan::{
    GeometryRecord, GraspRecord, PickPlanFile, PlanTiming, PoseRecord, TrajectoryPointRecord,
    TrajectoryRecord, WaypointRecord,
};
pub use scan::{
    isometry_rows, plan_scan, ScanConfig, ScanCounts, ScanPlanFile, ScanTrajectory,
    ScanTrajectoryPoint, ScanView,
};
pub use scene::{AnalyticScene, Plane, SceneGeometry, Shape, TargetPoint};
