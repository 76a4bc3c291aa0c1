//! COLMAP sparse models (Schönberger & Frahm, "Structure-from-Motion Revisited", CVPR 2016):
//! reading and writing `cameras`, `images` and `points3D` in both the text (`.txt`) and the
//! binary (`.bin`) format, and importing a model as posed cameras in clipgrasp's convention.
//!
//! Conventions of a COLMAP model:
//! - `images` hold `camera_from_world` (rotation as the unit quaternion `QW QX QY QZ`, then
//!   `TX TY TZ`) in the OpenCV camera convention (+X right, +Y down, +Z forward). clipgrasp's
//!   cameras are OpenGL (+Y up, looking down -Z): `world_from_camera_gl = inverse(camera_from_world)
//!   * diag(1, -1, -1)`.
//! - Pixel coordinates have the upper-left pixel's centre at (0.5, 0.5), as ours: principal
//!   points carry over unchanged.
//! - Camera models and their parameter lists are those of `colmap/src/colmap/sensor/models.h`;
//!   the ones clipgrasp renders are [`SUPPORTED_MODELS`] (all are the OpenCV `k1 k2 p1 p2`
//!   model with some terms fixed at zero).
//!
//! The import ([`import_colmap`]) can normalise the scene as NeRF pipelines do (nerfstudio's
//! `auto_orient_and_center_poses`, instant-ngp's focus point): centre at the point nearest to
//! every optical axis, +Z along the mean camera up, scaled to a mean camera distance. When the
//! model has 3D points (at least 100 after trimming) whose horizontal spread has a clear major
//! axis, the turn about +Z is fixed too: that axis along +X, its sign towards the longer tail
//! (the third moment), so the same scene in any COLMAP frame lands in the same normalised frame
//! and a boxy scene lies along the voxel grid's axes. The similarity it applies is returned as
//! `world_from_nerf`, so groundings made in the run's frame map back to the model's frame (in
//! metres when the model's scale is known).
//!
//! The parts: the model's types (`model`), reading and writing them as text or binary files
//! (`io`), the scene normalisation the import applies (`normalise`) and the import itself
//! (`import`). The nerfstudio `transforms.json` an import is written as comes from
//! [`crate::nerfstudio_transforms`], beside its reader.

mod import;
mod io;
mod model;
mod normalise;

use std::path::Path;

use crate::{DataError, Result};

pub use import::{
    import_colmap, CentreSource, ColmapImport, ColmapImportConfig, ImportedFrame, SimilarityParts,
};
pub use model::{
    ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, Intrinsics, ModelFormat, SUPPORTED_MODELS,
};
pub use normalise::optical_axes_focus;

fn format_err(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|cause| DataError::Io {
        path: path.to_path_buf(),
        cause,
    })
}
