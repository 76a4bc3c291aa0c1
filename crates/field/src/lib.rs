//! Fields of clipgrasp: the radiance field (density sigma1 + colour) trained on the CPU, and
//! the pieces it shares with the feature field: voxel grids, occupancy, ray marching, volume
//! rendering, spherical harmonics, metrics and checkpoints.

pub mod checkpoint;
pub mod grid;
pub mod metrics;
pub mod render;
pub mod rgb;
pub mod run;
pub mod sh;
pub mod train;
