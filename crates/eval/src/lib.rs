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
//!   ([`occupancy_agreement`]).

mod error;
mod grasp;
mod grounding;

pub use error::EvalError;
pub use grasp::{
    analytic_scene, occupancy_agreement, score_plan, DepthAgreement, GraspCheck, OccupancyRow,
};
pub use grounding::{
    check_scene, derive_queries, evaluate, ground_truth_grounding, markdown, read_queries, ByKind,
    EvalParams, EvalQuery, EvalReport, GtGroundingParams, ModeReport, QueryKind, QueryResult,
    RequestFor, TargetRef,
};
