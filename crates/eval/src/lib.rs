//! clipgrasp-eval: everything that compares the pipeline's answers against the ground truth of
//! a generated scene (`clipgrasp-synth`). The stage crates (`clipgrasp-query`,
//! `clipgrasp-grasp`) know nothing of the generator; the pipeline hands its groundings and
//! plans to this crate to be scored.
//!
//! - [`grounding`](evaluate): prompts derived from `scene.json` ([`derive_queries`]), 3D and
//!   2D localisation, mIoU, attribute retrieval ([`evaluate`], [`EvalReport`]), and
//!   ground-truth groundings that stand in for the feature field ([`ground_truth_grounding`]);
//! - [`grasp`](score_plan): a plan's chosen grasp against the true boxes, the hand's opening,
//!   the other objects and the joints ([`score_plan`], [`GraspCheck`]), the ground truth as
//!   analytic geometry ([`analytic_scene`]), σ1 occupancy against the true surfaces
//!   ([`occupancy_agreement`]);
//! - [`physics`](judge_plan): the chosen grasp replayed in MuJoCo on the scene's `scene.xml`
//!   (`clipgrasp-physics`): held, or why not.

mod error;
mod grasp;
mod grounding;
mod physics;

pub use clipgrasp_physics::{
    library as mujoco_library, Failure, ForceClosure, HandParams, PhysicsError, Trial, TrialConfig,
};
pub use error::EvalError;
pub use grasp::{
    analytic_scene, occupancy_agreement, score_plan, DepthAgreement, GraspCheck, OccupancyRow,
};
pub use grounding::{
    check_scene, derive_queries, evaluate, ground_truth_grounding, markdown, read_queries, ByKind,
    EvalParams, EvalQuery, EvalReport, GtGroundingParams, ModeReport, QueryKind, QueryResult,
    RequestFor, TargetRef,
};
pub use physics::{add_force_closure, judge_plan, plan_target, scene_xml, trial_plan};
