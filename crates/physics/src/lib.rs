//! clipgrasp-physics: planned grasps judged by a physics engine. MuJoCo 4.2 is opened at run
//! time through its C API ([`engine`]); the Franka Hand floats on a mocap body with its real
//! opening, pads and grip force ([`hand`]); a trial replays a plan on a generated scene's
//! `scene.xml` (approach, close, lift, shake) and names what went wrong ([`trial`]); the
//! grasp's two-contact force closure on the scene's true surfaces ([`force_closure`]).
//!
//! The crate knows no other clipgrasp crate: the evaluation crate maps `grasp.json` and
//! `scene.json` onto a [`TrialPlan`].

mod closure;
pub mod engine;
mod error;
pub mod hand;
pub mod trial;

pub use closure::{force_closure, ForceClosure};
pub use engine::library;
pub use error::PhysicsError;
pub use hand::{HandParams, GRIP_FORCE, MAX_OPENING};
pub use trial::{rest_drift, run_trial, Failure, SceneLayout, Trial, TrialConfig, TrialPlan};
