//! The ground-truth schema written to `scene.json` (see docs/synth.md for the full
//! description). World frame: Z up, metres, table top at `z = table_height` (0).

use glam::{Mat4, Vec3};
use serde::{Deserialize, Serialize};

use clipgrasp_core::Aabb;

/// Format tag of `scene.json`.
pub const FORMAT: &str = "clipgrasp-synth";
/// Schema version of `scene.json`.
pub const VERSION: u32 = 1;

/// Oriented box: `center + sum_k s_k * half_extents[k] * axes[k]`, `s_k` in `[-1, 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obb {
    pub center: Vec3,
    /// Unit box axes in world coordinates (columns of the rotation).
    pub axes: [Vec3; 3],
    pub half_extents: Vec3,
}

impl Obb {
    /// The box `local` (an axis-aligned box in the frame `world_from_local`) in world.
    pub fn from_local(local: &Aabb, world_from_local: &Mat4) -> Self {
        Self {
            center: world_from_local.transform_point3(local.center()),
            axes: [
                world_from_local.x_axis.truncate().normalize(),
                world_from_local.y_axis.truncate().normalize(),
                world_from_local.z_axis.truncate().normalize(),
            ],
            half_extents: local.size() * 0.5,
        }
    }

    /// Whether `p` lies in the box grown by `margin`.
    pub fn contains(&self, p: Vec3, margin: f32) -> bool {
        let d = p - self.center;
        (0..3).all(|k| d.dot(self.axes[k]).abs() <= self.half_extents[k] + margin)
    }
}

/// One named part of an object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartGt {
    /// Part name within its class ("handle").
    pub name: String,
    /// Global part id, the value in the part maps.
    pub id: u16,
    /// Whether this part stands for the whole object in descriptions.
    pub main: bool,
    /// Colour name of the part.
    pub colour: String,
    /// sRGB albedo in `[0, 1]`.
    pub rgb: [f32; 3],
    /// World-space axis-aligned box.
    pub aabb: Aabb,
    /// World-space oriented box (axes of the object frame).
    pub obb: Obb,
}

/// One object instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectGt {
    /// Instance id, the value in the instance maps (2, 3, ...).
    pub id: u16,
    /// Class key ("mug").
    pub class: String,
    /// Class id, the value in the class maps.
    pub class_id: u16,
    /// Noun used in descriptions ("toy airplane").
    pub noun: String,
    /// Main colour name.
    pub colour: String,
    /// Main colour, sRGB in `[0, 1]`.
    pub rgb: [f32; 3],
    /// Second colour of two-toned objects (on their accent parts).
    pub accent_colour: Option<String>,
    /// Object frame (z up, origin at the bottom centre) to world, row-major 4x4.
    pub world_from_object: [[f32; 4]; 4],
    pub aabb: Aabb,
    pub obb: Obb,
    pub parts: Vec<PartGt>,
}

/// The table: a slab whose top face is at `z = table_height`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableGt {
    /// Instance, class and part id of the table (all 1).
    pub id: u16,
    pub aabb: Aabb,
    /// Wood-like texture (procedural stripes and planks).
    pub texture: String,
}

/// Lighting of the scene.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightGt {
    /// Unit vector from a surface towards the (directional, shadow-casting) light.
    pub direction_to_light: Vec3,
    /// Ambient fraction of the albedo.
    pub ambient: f32,
    /// Direct (diffuse) intensity.
    pub intensity: f32,
    /// Blinn-Phong specular strength and exponent of the objects.
    pub specular: f32,
    pub shininess: f32,
    /// Background colour (linear = sRGB, white by default).
    pub background: [f32; 3],
}

/// Intrinsics shared by every view.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct IntrinsicsGt {
    pub width: u32,
    pub height: u32,
    pub fl_x: f32,
    pub fl_y: f32,
    pub cx: f32,
    pub cy: f32,
    /// Horizontal field of view in radians.
    pub camera_angle_x: f32,
}

/// One rendered view and its files (paths relative to the scene folder).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewEntry {
    pub index: usize,
    /// "train" or "test".
    pub split: String,
    pub rgb: String,
    pub depth: String,
    pub instance: String,
    pub class: String,
    pub part: String,
    /// Camera (OpenGL) to world, row-major 4x4.
    pub transform_matrix: [[f32; 4]; 4],
}

/// Id tables: what every value in the class and part maps means.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClassEntry {
    pub id: u16,
    pub name: String,
    pub noun: String,
    pub parts: Vec<PartEntry>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartEntry {
    pub id: u16,
    pub name: String,
    pub main: bool,
}

/// File encodings, repeated in `scene.json` so that a reader needs nothing else.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Encodings {
    pub rgb: String,
    pub depth: String,
    /// Metres per depth unit (1e-4: 0.1 mm).
    pub depth_scale: f32,
    pub instance: String,
    pub class: String,
    pub part: String,
}

/// The whole `scene.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneGt {
    /// Always [`FORMAT`].
    pub format: String,
    pub version: u32,
    pub seed: u64,
    pub units: String,
    /// World up axis (+Z).
    pub up: Vec3,
    /// z of the table top.
    pub table_height: f32,
    pub table: TableGt,
    /// Box the radiance field should use: table top slab and every object, with a margin.
    pub scene_aabb: [Vec3; 2],
    /// Robot base frame (Franka Panda standing at the table edge, facing the table centre,
    /// base plate at table height) to world, row-major 4x4.
    pub world_from_base: [[f32; 4]; 4],
    pub robot: String,
    pub light: LightGt,
    pub intrinsics: IntrinsicsGt,
    /// Number of anti-aliasing rays per pixel of the RGB images.
    pub samples_per_pixel: u32,
    pub encodings: Encodings,
    /// Meaning of class ids (0 = nothing, 1 = table) and global part ids (0 = nothing,
    /// 1 = table top).
    pub classes: Vec<ClassEntry>,
    pub objects: Vec<ObjectGt>,
    pub views: Vec<ViewEntry>,
}

impl SceneGt {
    /// The object with instance id `id`.
    pub fn object(&self, id: u16) -> Option<&ObjectGt> {
        self.objects.iter().find(|o| o.id == id)
    }

    /// Object `id`, or an error that lists the ids there are.
    pub fn find_object(&self, id: u16) -> Result<&ObjectGt, crate::SynthError> {
        self.object(id).ok_or_else(|| {
            let ids: Vec<String> = self.objects.iter().map(|o| o.id.to_string()).collect();
            crate::SynthError::NoTarget(format!(
                "no object {id} in the scene (objects: {})",
                ids.join(", ")
            ))
        })
    }
}

/// A grasp or grounding target of a scene: an object or one of its parts.
#[derive(Clone, Debug, PartialEq)]
pub struct TargetGt {
    /// Its oriented box (the object's, or the part's).
    pub obb: Obb,
    /// The part's global id, for a part.
    pub part_id: Option<u16>,
    /// "green cup", or "the handle of the green cup".
    pub name: String,
}

impl ObjectGt {
    /// The object itself (`part` = `None`) or its part named `part`, or an error that lists
    /// the object's parts.
    pub fn target(&self, part: Option<&str>) -> Result<TargetGt, crate::SynthError> {
        let name = format!("{} {}", self.colour, self.noun);
        let Some(p) = part else {
            return Ok(TargetGt {
                obb: self.obb,
                part_id: None,
                name,
            });
        };
        let found = self.parts.iter().find(|q| q.name == p).ok_or_else(|| {
            let names: Vec<&str> = self.parts.iter().map(|q| q.name.as_str()).collect();
            crate::SynthError::NoTarget(format!(
                "object {} ({name}) has no part {p:?} (parts: {})",
                self.id,
                names.join(", ")
            ))
        })?;
        Ok(TargetGt {
            obb: found.obb,
            part_id: Some(found.id),
            name: format!("the {p} of the {name}"),
        })
    }
}

/// Row-major rows of a matrix (the JSON layout of `transform_matrix`).
pub fn rows(m: &Mat4) -> [[f32; 4]; 4] {
    m.transpose().to_cols_array_2d()
}
