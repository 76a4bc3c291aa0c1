//! The one error type of the evaluation crate.

use std::path::PathBuf;

/// Why a measurement against the ground truth could not be made.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Query(#[from] clipgrasp_query::QueryError),
    #[error(transparent)]
    Synth(#[from] clipgrasp_synth::SynthError),
    #[error(transparent)]
    Grasp(#[from] clipgrasp_grasp::GraspError),
    #[error(transparent)]
    Physics(#[from] clipgrasp_physics::PhysicsError),
    #[error("{path}: {message}")]
    Queries { path: PathBuf, message: String },
    #[error("the run {run} was not trained on the scene {scene}: {missing} of its {total} training images are not among the scene's views")]
    OtherScene {
        run: PathBuf,
        scene: PathBuf,
        missing: usize,
        total: usize,
    },
    #[error("{path}: cannot read: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{scene}: {message}")]
    Scene { scene: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}
