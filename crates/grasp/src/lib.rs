//! clipgrasp-grasp: from a grounded region to a Franka Panda grasp.
//!
//! - [`panda`]: Franka Panda forward / inverse kinematics from the FCI documentation.
//! - [`frames`]: similarity transforms (`world_from_nerf`, `world_from_base`) and calibration.
//!
//! Frames are named `<to>_from_<from>`; `base` is the robot's `panda_link0`.

pub mod frames;
pub mod panda;
