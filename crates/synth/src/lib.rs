//! clipgrasp-synth: ground-truth tabletop scenes in the style of ToyBox13 (NeSF: Vora et al.,
//! "NeSF: Neural Semantic Fields for Generalizable Semantic Segmentation of 3D Scenes", 2021),
//! used to turn grounding and grasping claims into numbers.
//!
//! - [`objects`]: ten procedural classes with named parts, real-world sizes, built from
//!   analytic primitives ([`shapes`]) with exact ray intersection.
//! - [`scene`]: placement on a textured table (Z up, metres, table top at z = 0), lighting,
//!   cameras on a spiral over the upper hemisphere (OpenGL convention, `clipgrasp_core::Camera`).
//! - [`render`]: a parallel CPU ray tracer (diffuse + specular, shadowed directional light,
//!   ambient, stratified anti-aliasing, white background) with depth / instance / class / part
//!   maps from the pixel-centre ray.
//! - [`io`]: the dataset on disk (nerfstudio and Blender transforms, PNG maps, `scene.json`)
//!   and its readers; [`describe`]: text descriptions of pixels and windows from ground truth.
//!
//! File encodings and the `scene.json` schema: docs/synth.md.

pub mod describe;
pub mod error;
pub mod gt;
pub mod io;
pub mod objects;
pub mod palette;
pub mod render;
pub mod rng;
pub mod scene;
pub mod shapes;

pub use describe::{describe_ids, describe_pixel, describe_window, Description, Target};
pub use error::SynthError;
pub use gt::{Obb, ObjectGt, PartGt, SceneGt};
pub use io::{
    read_depth_png, read_scene, read_u16_png, read_view, view_camera, write_dataset, DepthMap,
    ViewGt,
};
pub use objects::ClassKind;
pub use palette::Colour;
pub use render::{render_view, ViewRender};
pub use scene::{cameras, generate, known_classes, Scene, SynthConfig};
