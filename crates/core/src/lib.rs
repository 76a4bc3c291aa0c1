//! Shared geometry of clipgrasp: pinhole cameras (with optional OpenCV radial-tangential
//! distortion), rays, rigid poses and axis-aligned boxes.
//!
//! Conventions (used by every crate):
//! - Cameras follow the OpenGL / NeRF convention: the camera looks down its local -Z axis,
//!   +Y is up and +X is right. `world_from_camera` maps camera coordinates to world
//!   coordinates (the `transform_matrix` of Blender and nerfstudio `transforms.json`).
//! - Pixel `(u, v)` has its centre at `(u + 0.5, v + 0.5)`; `u` grows to the right, `v` grows
//!   downward, as in image files.
//! - Matrices are named `<to>_from_<from>` so that `a_from_c = a_from_b * b_from_c` reads right.
//!
//! Also shared by every stage: the one atomic writer ([`write_atomic`]), the one progress
//! interface ([`Progress`]) and how run configs store paths ([`paths`]: relative beside the
//! run, so an output folder can be moved).

mod camera;
mod error;
mod geometry;
mod io;
pub mod paths;
pub mod progress;

pub use camera::{rigid_from_rows, Camera, Distortion};
pub use error::CoreError;
pub use geometry::{Aabb, Ray};
pub use glam;
pub use io::{temp_path, write_atomic, write_atomic_with, write_json_atomic};
pub use paths::{resolve_model, resolve_path, store_model, store_path};
pub use progress::{Progress, Silent};
