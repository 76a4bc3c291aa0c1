//! clipgrasp-grasp: from a grounded region to a Franka Panda pick.
//!
//! - [`panda`]: Franka Panda forward / inverse kinematics (FCI documentation).
//! - [`frames`]: similarity transforms (`world_from_nerf`, `world_from_base`), calibration.
//! - [`scene`]: the [`scene::SceneGeometry`] trait the planner queries (occupancy, normals,
//!   table) and an analytic implementation (boxes, cylinders) for ground truth and tests.
//! - [`field_scene`]: the trained radiance field's σ1 as a [`scene::SceneGeometry`] (occupancy
//!   by opacity per voxel, normals from ∇σ1, table plane from the σ1 surface).
//! - [`grasp`]: antipodal parallel-jaw candidates for the Franka Hand, scoring, collision and
//!   reachability checks.
//! - [`grounding`]: reader of the `grounding.json` contract.
//! - [`motion`]: pre-grasp → grasp → close → lift joint trajectory within velocity limits.
//! - [`pick`]: grasps then motion in one call (CLI and ROS node).
//!
//! Frames are named `<to>_from_<from>`; `base` is the robot's `panda_link0`, `world` the
//! metric frame shared by cameras and robot (+z up), `nerf` the run's reconstruction frame.

pub mod field_scene;
pub mod frames;
pub mod grasp;
pub mod grounding;
pub mod motion;
pub mod panda;
pub mod pick;
pub mod scene;

pub use nalgebra;
