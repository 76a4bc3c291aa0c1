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
//! - [`mjcf`]: the scene as a MuJoCo model (`scene.xml`): convex decompositions of the
//!   objects, one free body each, for physics checks of grasps.
//!
//! File encodings and the `scene.json` schema: docs/synth.md. The modules are private; the
//! crate root re-exports what the other stages and the tests use.

mod describe;
mod error;
mod gt;
mod io;
mod mjcf;
mod objects;
mod palette;
mod render;
mod rng;
mod scene;
mod shapes;

pub use describe::{
    describe_ids, describe_pixel, describe_window, with_article, Description, Target,
};
pub use error::SynthError;
pub use gt::{LightGt, Obb, ObjectGt, PartGt, SceneGt, TargetGt};
pub use io::{
    read_depth_png, read_scene, read_u16_png, read_view, scene_gt, view_camera, write_dataset,
    write_scene_mjcf, write_view, DatasetSummary, DepthMap, U16Map, ViewGt,
};
pub use mjcf::{
    class_density, physical_scene, scene_mjcf, GeomKind, PhysBody, PhysGeom, PhysScene, SCENE_XML,
};
pub use objects::{ClassKind, PartGeom};
pub use palette::Colour;
pub use render::{render_view, ViewRender};
pub use rng::{hash_words, Rng};
pub use scene::{cameras, generate, known_classes, look_at, Placement, Scene, SynthConfig};
pub use shapes::{Shape, Solid};
