//! The core crate's one error type: a write that did not happen ([`crate::write_atomic`] and
//! its kin) and a pose matrix that is not a rigid transform ([`crate::rigid_from_rows`]).
//! Every message reads once: a cause is part of the message, never a separate error source.

use std::path::PathBuf;

/// Why a core operation failed.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// A write that did not happen, with the destination it was for (`cannot write <path>:
    /// <cause>`).
    #[error("cannot write {}: {cause}", path.display())]
    Write {
        /// The destination.
        path: PathBuf,
        /// What failed.
        cause: std::io::Error,
    },
    /// A pose matrix with a NaN or infinite entry.
    #[error("pose has a non-finite entry {value} at row {row}, column {col}")]
    PoseNonFinite { row: usize, col: usize, value: f32 },
    /// A pose whose rotation part is not orthonormal within the tolerance.
    #[error(
        "pose rotation is not orthonormal (max |R^T R - I| = {deviation:.2e} > {tolerance:.0e})"
    )]
    PoseNotOrthonormal { deviation: f32, tolerance: f32 },
    /// A pose whose rotation part has determinant -1.
    #[error("pose rotation is a reflection (det = {det:.4})")]
    PoseReflection { det: f32 },
    /// A pose whose last row is not `[0, 0, 0, 1]`.
    #[error("pose last row is {row:?}, expected [0, 0, 0, 1]")]
    PoseNotAffine { row: [f32; 4] },
}
