//! Posed-image datasets for clipgrasp.
//!
//! Two on-disk formats are read into one [`Dataset`]:
//! - **Blender / NeRF-Synthetic** (Mildenhall et al., "NeRF", ECCV 2020): `transforms_*.json`
//!   with a global `camera_angle_x` and `frames[{file_path, transform_matrix}]`; `file_path`
//!   has no extension (`.png` is appended).
//! - **nerfstudio** (Tancik et al., SIGGRAPH 2023): `transforms.json` with `fl_x, fl_y, cx, cy,
//!   w, h`, optional OpenCV distortion `k1 k2 p1 p2`, each overridable per frame.
//!
//! - **COLMAP** sparse models (text or binary), imported as posed cameras in a normalised
//!   frame and written out as nerfstudio `transforms.json` (`colmap`).
//!
//! `transform_matrix` is camera-to-world (`world_from_camera`) in the OpenGL convention.
//! An optional top-level `scene_aabb: [[x, y, z], [x, y, z]]` (written by `clipgrasp synth`)
//! names the region the fields should model.

mod colmap;
mod image_io;
mod transforms;

pub use colmap::{
    import_colmap, optical_axes_focus, CentreSource, ColmapCamera, ColmapImage, ColmapImport,
    ColmapImportConfig, ColmapModel, ColmapPoint, ImportedFrame, Intrinsics, ModelFormat,
    SimilarityParts, SUPPORTED_MODELS,
};
pub use image_io::{load_rgb, load_rgba, quantize8, RgbImage, RgbaImage};
pub use transforms::{load_transforms, nerfstudio_transforms, Dataset, Frame};

use std::path::PathBuf;

/// Everything that can be wrong with a dataset on disk. Every variant names the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: cannot read: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{path}: malformed JSON: {cause}")]
    Json {
        path: PathBuf,
        cause: serde_json::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: frame {index} ({file}): {cause}")]
    Pose {
        path: PathBuf,
        index: usize,
        file: String,
        cause: clipgrasp_core::CoreError,
    },
    #[error(transparent)]
    Write(#[from] clipgrasp_core::CoreError),
    #[error("{path}: cannot decode image: {message}")]
    Image { path: PathBuf, message: String },
    #[error("{path}: image is {got_w}x{got_h} but the camera expects {want_w}x{want_h} (give per-frame w/h and intrinsics for images of different sizes)")]
    SizeMismatch {
        path: PathBuf,
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

pub type Result<T> = std::result::Result<T, DataError>;
