//! The one error type of the physics judge.

use std::path::PathBuf;

/// Why a trial could not be run (a trial that runs and fails is a [`crate::Trial`], not an
/// error).
#[derive(Debug, thiserror::Error)]
pub enum PhysicsError {
    /// MuJoCo is not installed where the judge looks; the message says what to install.
    #[error("{0}")]
    Missing(String),
    #[error("{path}: MuJoCo cannot load it: {message}")]
    Load { path: PathBuf, message: String },
    #[error("{path}: cannot {what}: {cause}")]
    Io {
        path: PathBuf,
        what: &'static str,
        cause: std::io::Error,
    },
    /// The scene file is not one the generator wrote (names or sizes the judge relies on).
    #[error("{path}: {message}")]
    Scene { path: PathBuf, message: String },
    /// A model whose state does not have the layout the judge built it with.
    #[error("MuJoCo model: {0}")]
    Model(String),
    /// The plan cannot be replayed (not a pose, an opening out of range).
    #[error("plan: {0}")]
    Plan(String),
}
