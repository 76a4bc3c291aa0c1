//! The fuzz harness's one error type: what stops a run of the harness itself (folders that
//! cannot be written, seeds that cannot be made, a worker thread that cannot run). A target's
//! own verdict on an input stays a `Result<(), String>`: its message is the data the runner
//! tells behaviours apart by (`runner::signature`), not a failure of the harness.

use std::path::PathBuf;

/// Why the harness could not fuzz or replay.
#[derive(Debug, thiserror::Error)]
pub enum FuzzError {
    #[error("{what} {}: {cause}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("target {target}: its seeds cannot be made: {message}")]
    Seeds {
        target: &'static str,
        message: String,
    },
    #[error("target {target} has no seed")]
    NoSeed { target: &'static str },
    #[error("{0}")]
    Worker(String),
}
