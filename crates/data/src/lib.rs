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
    /// A COLMAP camera with the wrong number of parameters for its model.
    #[error("camera {id} ({model}) has {got} parameters, expected {}", want.map_or("a known model".to_string(), |n| n.to_string()))]
    CameraParamCount {
        id: u32,
        model: String,
        got: usize,
        /// `None`: not a COLMAP camera model.
        want: Option<usize>,
    },
    /// A COLMAP camera model clipgrasp does not render ([`SUPPORTED_MODELS`]).
    #[error("camera {id} uses the {model} model, which clipgrasp does not render (supported: {}); undistort the images first with `colmap image_undistorter`, which writes a PINHOLE model", SUPPORTED_MODELS.join(", "))]
    CameraModel { id: u32, model: String },
    /// A COLMAP camera whose focal length is not positive.
    #[error("camera {id}: focal length {fx}, {fy} is not positive")]
    CameraFocal { id: u32, fx: f64, fy: f64 },
    /// A COLMAP camera with a NaN or infinite parameter.
    #[error("camera {id}: parameters {params:?} are not finite")]
    CameraNotFinite { id: u32, params: Vec<f64> },
    /// A COLMAP camera with an empty or implausibly large image size.
    #[error("camera {id}: image size {width}x{height} is not usable")]
    CameraSize { id: u32, width: u64, height: u64 },
    /// A COLMAP image whose pose is not a rotation and a translation.
    #[error(
        "image {id} ({name}): pose qvec {qvec:?} tvec {tvec:?} is not a rotation and a translation"
    )]
    ImagePose {
        id: u32,
        name: String,
        qvec: [f64; 4],
        tvec: [f64; 3],
    },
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
