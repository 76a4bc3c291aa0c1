//! Fields of clipgrasp: the radiance field (density sigma1 + colour) and the CLIP feature
//! field (compressed features + density sigma2), both trained on the CPU, and what they
//! share: voxel grids, occupancy, ray marching, volume rendering, sparse Adam, PCA,
//! spherical harmonics, metrics and checkpoints.
//!
//! The public surface is what the other stages use: training either field ([`Trainer`],
//! [`FeatureTrainer`] with their configs), opening a trained run ([`open_rgb`],
//! [`open_feature`]) and rendering it, the run folders' config files, [`Opacity`], the
//! [`Pca`] of the features, the grid geometry the grasp stage reads sigma1 through, and
//! [`metrics`]. Everything else (kernels, Adam, SH, checkpoint layouts) stays inside.

mod adam;
mod checkpoint;
mod error;
mod feature;
mod feature_run;
mod feature_train;
mod grid;
mod mem;
pub mod metrics;
mod pca;
/// The reference compositing formulas the fused kernels are tested against.
#[cfg(test)]
mod render;
mod rgb;
mod run;
mod sh;
#[cfg(test)]
mod testing;
mod train;
mod tv;

pub use checkpoint::TrainState;
pub use error::FieldError;
pub use feature::{FeatureScene, Opacity};
pub use feature_run::{
    open_feature, read_feature_config, FeatureRunConfig, LoadedFeature, SurfaceCloud,
    FEATURE_CONFIG, FEATURE_RUN_FORMAT,
};
pub use feature_train::{
    load_feature_field, FeatureConfig, FeatureStepStats, FeatureTargets, FeatureTrainer, FrozenRgb,
    TargetRay,
};
pub use grid::{trilinear_weights, GridGeom, Occupancy};
pub use pca::{NormTerms, Pca, ProjectedQuery};
pub use rgb::{softplus, MarchParams, RadianceField};
pub use run::{
    open_rgb, read_run_config, render_view, rgb_loads, LoadedRgb, RenderedView, RunConfig,
    RUN_CONFIG, RUN_FORMAT,
};
pub use train::{RgbConfig, StepStats, TrainImages, Trainer};
pub use tv::laplacian_energy;
