//! Fields of clipgrasp: the radiance field (density sigma1 + colour) and the CLIP feature
//! field (compressed features + density sigma2), both trained on the CPU, and what they
//! share: voxel grids, occupancy, ray marching, volume rendering, sparse Adam, PCA,
//! spherical harmonics, metrics and checkpoints.

pub mod adam;
pub mod checkpoint;
pub mod feature;
pub mod feature_run;
pub mod feature_train;
pub mod grid;
pub mod mem;
pub mod metrics;
pub mod pca;
pub mod render;
pub mod rgb;
pub mod run;
pub mod sh;
#[cfg(test)]
mod testing;
pub mod train;
pub mod tv;
