//! Scene layout: configuration, random object placement on the table (rejection sampling of
//! non-overlapping footprint discs), lighting, cameras on a spiral over the upper hemisphere,
//! and the ground truth of every object and part.
//!
//! World frame: Z up, metres, table top at `z = 0`, table centre at the origin. The robot
//! (Franka Panda) stands at the table's -X edge facing +X.

use glam::{Affine3A, Mat4, Quat, Vec3, Vec3A};
use serde::{Deserialize, Serialize};

use clipgrasp_core::{Aabb, Camera};

use crate::error::SynthError;
use crate::gt::{LightGt, Obb, ObjectGt, PartGt, TableGt};
use crate::objects::{build, ClassKind, PartGeom, Tone};
use crate::palette::{srgb_to_linear, Colour};
use crate::rng::Rng;
use crate::shapes::{placed_box, union, Primitive, Shape, Solid};

/// Height of the table top (world z).
pub const TABLE_HEIGHT: f32 = 0.0;
/// Half extents of the table top in x and y.
pub const TABLE_HALF: [f32; 2] = [0.45, 0.35];
/// Thickness of the table slab.
pub const TABLE_THICKNESS: f32 = 0.03;
/// Objects' footprints stay inside `|x| <= PLACE_HALF[0]`, `|y| <= PLACE_HALF[1]`.
pub const PLACE_HALF: [f32; 2] = [0.30, 0.25];
/// Gap kept between object footprints.
pub const PLACE_GAP: f32 = 0.012;
/// Robot base position (x) at the table's -X edge.
pub const ROBOT_BASE_X: f32 = -0.50;
/// Largest number of objects accepted.
pub const MAX_OBJECTS: usize = 16;

fn default_objects() -> usize {
    5
}
fn default_views() -> u32 {
    60
}
fn default_size() -> u32 {
    256
}
fn default_spp() -> u32 {
    4
}
fn default_fov() -> f32 {
    50.0
}
fn default_distance() -> f32 {
    0.8
}
fn default_el_min() -> f32 {
    20.0
}
fn default_el_max() -> f32 {
    60.0
}
fn default_test_every() -> u32 {
    8
}
fn default_ambient() -> f32 {
    0.35
}
fn default_specular() -> f32 {
    0.15
}
fn default_background() -> [f32; 3] {
    [1.0, 1.0, 1.0]
}
fn default_duplicate() -> f32 {
    0.5
}

/// What to generate. Every field has a serde default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    /// Seed of everything random: classes, colours, poses, light, texture, AA jitter.
    #[serde(default)]
    pub seed: u64,
    /// Number of objects on the table (0 ..= 16; crowded tables may not find a layout).
    #[serde(default = "default_objects")]
    pub objects: usize,
    /// Number of views (1 ..= 10000).
    #[serde(default = "default_views")]
    pub views: u32,
    /// Image width and height in pixels (8 ..= 4096).
    #[serde(default = "default_size")]
    pub size: u32,
    /// Restrict the classes to these keys (all classes when `None`).
    #[serde(default)]
    pub classes: Option<Vec<String>>,
    /// Anti-aliasing rays per pixel of the RGB images (1 ..= 64, stratified).
    #[serde(default = "default_spp")]
    pub samples_per_pixel: u32,
    /// Horizontal field of view in degrees.
    #[serde(default = "default_fov")]
    pub fov_x_deg: f32,
    /// Camera distance from the look-at point (metres).
    #[serde(default = "default_distance")]
    pub camera_distance: f32,
    /// Lowest camera elevation above the table plane (degrees).
    #[serde(default = "default_el_min")]
    pub elevation_min_deg: f32,
    /// Highest camera elevation (degrees).
    #[serde(default = "default_el_max")]
    pub elevation_max_deg: f32,
    /// Every `test_every`-th view (0, k, 2k, ...) goes to the test split.
    #[serde(default = "default_test_every")]
    pub test_every: u32,
    /// Ambient light as a fraction of the albedo.
    #[serde(default = "default_ambient")]
    pub ambient: f32,
    /// Specular strength of the objects (view-dependent; keep small for radiance fields).
    #[serde(default = "default_specular")]
    pub specular: f32,
    /// Background colour where rays hit nothing (white, as radiance fields composite).
    #[serde(default = "default_background")]
    pub background: [f32; 3],
    /// Probability that a scene with two or more objects repeats a class in another colour.
    #[serde(default = "default_duplicate")]
    pub duplicate_probability: f32,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            objects: default_objects(),
            views: default_views(),
            size: default_size(),
            classes: None,
            samples_per_pixel: default_spp(),
            fov_x_deg: default_fov(),
            camera_distance: default_distance(),
            elevation_min_deg: default_el_min(),
            elevation_max_deg: default_el_max(),
            test_every: default_test_every(),
            ambient: default_ambient(),
            specular: default_specular(),
            background: default_background(),
            duplicate_probability: default_duplicate(),
        }
    }
}

fn invalid(field: &'static str, value: impl ToString, reason: &str) -> SynthError {
    SynthError::InvalidArgument {
        field,
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

/// Known class keys, comma separated.
pub fn known_classes() -> String {
    ClassKind::ALL
        .iter()
        .map(|k| k.key())
        .collect::<Vec<_>>()
        .join(", ")
}

impl SynthConfig {
    /// Checks every field; returns the classes to draw from.
    pub fn validate(&self) -> Result<Vec<ClassKind>, SynthError> {
        if self.views == 0 || self.views > 10_000 {
            return Err(invalid("views", self.views, "must be in 1..=10000"));
        }
        if self.size < 8 || self.size > 4096 {
            return Err(invalid("size", self.size, "must be in 8..=4096 pixels"));
        }
        if self.objects > MAX_OBJECTS {
            return Err(invalid(
                "objects",
                self.objects,
                &format!("at most {MAX_OBJECTS} objects per table"),
            ));
        }
        if self.samples_per_pixel == 0 || self.samples_per_pixel > 64 {
            return Err(invalid(
                "samples_per_pixel",
                self.samples_per_pixel,
                "must be in 1..=64",
            ));
        }
        if !(self.fov_x_deg > 5.0 && self.fov_x_deg < 150.0) {
            return Err(invalid("fov_x_deg", self.fov_x_deg, "must be in (5, 150)"));
        }
        if !(self.camera_distance > 0.3 && self.camera_distance < 10.0) {
            return Err(invalid(
                "camera_distance",
                self.camera_distance,
                "must be in (0.3, 10) metres",
            ));
        }
        let (lo, hi) = (self.elevation_min_deg, self.elevation_max_deg);
        if !(lo > 0.0 && lo <= hi && hi < 90.0) {
            return Err(invalid(
                "elevation_min_deg/elevation_max_deg",
                format!("{lo}/{hi}"),
                "need 0 < min <= max < 90",
            ));
        }
        if self.test_every == 0 {
            return Err(invalid("test_every", 0, "must be at least 1"));
        }
        for (field, v) in [
            ("ambient", self.ambient),
            ("specular", self.specular),
            ("duplicate_probability", self.duplicate_probability),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(field, v, "must be in [0, 1]"));
            }
        }
        if self.background.iter().any(|c| !(0.0..=1.0).contains(c)) {
            return Err(invalid(
                "background",
                format!("{:?}", self.background),
                "components must be in [0, 1]",
            ));
        }
        match &self.classes {
            None => Ok(ClassKind::ALL.to_vec()),
            Some(names) => {
                let mut out = Vec::new();
                for name in names {
                    let name = name.trim();
                    let k = ClassKind::from_key(name).ok_or_else(|| SynthError::UnknownClass {
                        name: name.to_string(),
                        known: known_classes(),
                    })?;
                    if !out.contains(&k) {
                        out.push(k);
                    }
                }
                if out.is_empty() {
                    return Err(invalid("classes", "\"\"", "name at least one class"));
                }
                Ok(out)
            }
        }
    }
}

/// One object to put in a scene.
#[derive(Clone, Debug)]
pub struct Placement {
    pub class: ClassKind,
    pub colour: Colour,
    /// Second colour of the accent parts (two-toned objects).
    pub accent: Option<Colour>,
    pub world_from_object: Mat4,
    pub geoms: Vec<PartGeom>,
}

impl Placement {
    /// Colour of part `part` (an index into [`ClassKind::parts`]).
    pub fn part_colour(&self, part: usize) -> Colour {
        match self.class.parts().get(part).map(|d| d.tone) {
            Some(Tone::Accent) => self.accent.unwrap_or(self.colour),
            Some(Tone::Fixed(c)) => c,
            Some(Tone::Main) | None => self.colour,
        }
    }
}

/// A primitive with its ground-truth tags and material.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TaggedPrim {
    pub prim: Primitive,
    pub instance: u16,
    pub class: u16,
    pub part: u16,
    /// Linear albedo.
    pub albedo: Vec3A,
    pub specular: f32,
    pub textured: bool,
}

/// Bounding sphere of a range of primitives.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Group {
    pub centre: Vec3A,
    pub radius: f32,
    pub start: usize,
    pub end: usize,
}

/// A renderable scene with its ground truth.
#[derive(Clone, Debug)]
pub struct Scene {
    pub seed: u64,
    pub objects: Vec<ObjectGt>,
    pub table: TableGt,
    pub light: LightGt,
    pub scene_aabb: Aabb,
    pub world_from_base: Mat4,
    /// The placements the scene was built from, in `objects` order (their object-frame
    /// primitives feed the physics export, [`crate::mjcf`]).
    pub(crate) placements: Vec<Placement>,
    pub(crate) prims: Vec<TaggedPrim>,
    pub(crate) groups: Vec<Group>,
    pub(crate) texture_seed: u64,
}

fn lin(c: [f32; 3]) -> Vec3A {
    Vec3A::new(
        srgb_to_linear(c[0]),
        srgb_to_linear(c[1]),
        srgb_to_linear(c[2]),
    )
}

/// Object-frame box of the object (all primitives) and of each part.
fn object_frame_boxes(class: ClassKind, geoms: &[PartGeom]) -> (Aabb, Vec<Option<Aabb>>) {
    let mut parts: Vec<Option<Aabb>> = vec![None; class.parts().len()];
    for g in geoms {
        let b = placed_box(&g.outer, &g.object_from_local);
        let slot = &mut parts[g.part];
        *slot = Some(match slot {
            None => b,
            Some(a) => union(a, &b),
        });
    }
    let all = parts
        .iter()
        .flatten()
        .fold(None, |acc: Option<Aabb>, b| {
            Some(acc.map_or(*b, |a| union(&a, b)))
        })
        .unwrap_or(Aabb::new(Vec3::ZERO, Vec3::ZERO));
    (all, parts)
}

impl Scene {
    /// Builds the scene (table, lighting, objects) from explicit placements; instance ids are
    /// assigned 2, 3, ... in order.
    pub fn from_placements(seed: u64, placements: &[Placement], light: LightGt) -> Scene {
        let table_box = Aabb::new(
            Vec3::new(
                -TABLE_HALF[0],
                -TABLE_HALF[1],
                TABLE_HEIGHT - TABLE_THICKNESS,
            ),
            Vec3::new(TABLE_HALF[0], TABLE_HALF[1], TABLE_HEIGHT),
        );
        let mut prims = vec![TaggedPrim {
            prim: Primitive::new(
                Solid::new(Shape::Cuboid {
                    half: table_box.size() * 0.5,
                }),
                None,
                Affine3A::from_translation(table_box.center()),
            ),
            instance: 1,
            class: 1,
            part: 1,
            albedo: Vec3A::ZERO,
            specular: 0.03,
            textured: true,
        }];
        let mut groups = vec![Group {
            centre: table_box.center().into(),
            radius: table_box.size().length() * 0.5 + 1e-3,
            start: 0,
            end: 1,
        }];
        let mut scene_aabb = table_box;
        let mut objects = Vec::new();
        for (n, pl) in placements.iter().enumerate() {
            let instance = n as u16 + 2;
            let world_from_object = Affine3A::from_mat4(pl.world_from_object);
            let defs = pl.class.parts();
            let colour_of = |part: usize| pl.part_colour(part);
            let start = prims.len();
            let mut world_parts: Vec<Option<Aabb>> = vec![None; defs.len()];
            for g in &pl.geoms {
                let world_from_local = world_from_object * g.object_from_local;
                let wb = placed_box(&g.outer, &world_from_local);
                let slot = &mut world_parts[g.part];
                *slot = Some(match slot {
                    None => wb,
                    Some(a) => union(a, &wb),
                });
                prims.push(TaggedPrim {
                    prim: Primitive::new(g.outer, g.inner, world_from_local),
                    instance,
                    class: pl.class.id(),
                    part: pl.class.part_id(g.part),
                    albedo: lin(colour_of(g.part).srgb()),
                    specular: light.specular,
                    textured: false,
                });
            }
            let (obj_local, part_local) = object_frame_boxes(pl.class, &pl.geoms);
            let mut aabb: Option<Aabb> = None;
            let mut parts = Vec::new();
            for (p, def) in defs.iter().enumerate() {
                let (Some(wb), Some(lb)) = (world_parts[p], part_local[p]) else {
                    continue;
                };
                aabb = Some(aabb.map_or(wb, |a| union(&a, &wb)));
                parts.push(PartGt {
                    name: def.name.to_string(),
                    id: pl.class.part_id(p),
                    main: def.main,
                    colour: colour_of(p).name().to_string(),
                    rgb: colour_of(p).srgb(),
                    aabb: wb,
                    obb: Obb::from_local(&lb, &pl.world_from_object),
                });
            }
            let aabb = aabb.unwrap_or(Aabb::new(Vec3::ZERO, Vec3::ZERO));
            scene_aabb = union(&scene_aabb, &aabb);
            groups.push(Group {
                centre: aabb.center().into(),
                radius: aabb.size().length() * 0.5 + 1e-3,
                start,
                end: prims.len(),
            });
            objects.push(ObjectGt {
                id: instance,
                class: pl.class.key().to_string(),
                class_id: pl.class.id(),
                noun: pl.class.noun().to_string(),
                colour: pl.colour.name().to_string(),
                rgb: pl.colour.srgb(),
                accent_colour: pl.accent.map(|c| c.name().to_string()),
                world_from_object: crate::gt::rows(&pl.world_from_object),
                aabb,
                obb: Obb::from_local(&obj_local, &pl.world_from_object),
                parts,
            });
        }
        Scene {
            seed,
            objects,
            table: TableGt {
                id: 1,
                aabb: table_box,
                texture: "procedural wood (stripes, grain noise, plank seams every 0.15 m)"
                    .to_string(),
            },
            light,
            scene_aabb: scene_aabb.expanded(0.02),
            world_from_base: Mat4::from_translation(Vec3::new(ROBOT_BASE_X, 0.0, TABLE_HEIGHT)),
            placements: placements.to_vec(),
            prims,
            groups,
            texture_seed: crate::rng::mix64(seed ^ 0x7AB1E),
        }
    }
}

/// Lighting drawn from the seed: sun at a random azimuth, 50-70 degrees elevation.
pub fn random_light(cfg: &SynthConfig, rng: &mut Rng) -> LightGt {
    let az = rng.range(0.0, std::f32::consts::TAU);
    let el = rng.range(50f32.to_radians(), 70f32.to_radians());
    LightGt {
        direction_to_light: Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()),
        ambient: cfg.ambient,
        intensity: 1.0,
        specular: cfg.specular,
        shininess: 40.0,
        background: cfg.background,
    }
}

/// Footprint of an object on the table: a rectangle in world xy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    pub centre: [f32; 2],
    /// Unit axis of the first half extent (the second is perpendicular).
    pub axis: [f32; 2],
    pub half: [f32; 2],
}

impl Footprint {
    /// Footprint of an object whose object-frame box is `local`, placed at `xy` with `yaw`.
    pub fn new(local: &Aabb, xy: [f32; 2], yaw: f32) -> Self {
        let c = local.center();
        let (s, co) = yaw.sin_cos();
        Self {
            centre: [xy[0] + co * c.x - s * c.y, xy[1] + s * c.x + co * c.y],
            axis: [co, s],
            half: [0.5 * local.size().x, 0.5 * local.size().y],
        }
    }

    /// Footprint of an oriented box (its xy cross-section; the box is yawed about z).
    #[cfg(test)]
    pub fn of_obb(obb: &Obb) -> Self {
        Self {
            centre: [obb.center.x, obb.center.y],
            axis: [obb.axes[0].x, obb.axes[0].y],
            half: [obb.half_extents.x, obb.half_extents.y],
        }
    }

    fn axes(&self) -> [[f32; 2]; 2] {
        [self.axis, [-self.axis[1], self.axis[0]]]
    }

    /// Half extents of the rectangle's axis-aligned bounding box.
    pub fn aabb_half(&self) -> [f32; 2] {
        let [a, b] = self.axes();
        [
            a[0].abs() * self.half[0] + b[0].abs() * self.half[1],
            a[1].abs() * self.half[0] + b[1].abs() * self.half[1],
        ]
    }

    /// Whether the rectangles stay at least `gap` apart along some separating axis.
    pub fn separated(&self, other: &Footprint, gap: f32) -> bool {
        let d = [
            other.centre[0] - self.centre[0],
            other.centre[1] - self.centre[1],
        ];
        let proj = |f: &Footprint, n: [f32; 2]| {
            let [a, b] = f.axes();
            (a[0] * n[0] + a[1] * n[1]).abs() * f.half[0]
                + (b[0] * n[0] + b[1] * n[1]).abs() * f.half[1]
        };
        let [a0, a1] = self.axes();
        let [b0, b1] = other.axes();
        [a0, a1, b0, b1].iter().any(|&n| {
            let dist = (d[0] * n[0] + d[1] * n[1]).abs();
            dist >= proj(self, n) + proj(other, n) + gap
        })
    }
}

/// Draws classes, colours and non-overlapping poses from the seed and builds the scene.
pub fn generate(cfg: &SynthConfig) -> Result<Scene, SynthError> {
    let classes = cfg.validate()?;
    let mut rng = Rng::new(cfg.seed);
    let light = random_light(cfg, &mut rng);
    // Classes: uniform; maybe repeat the first class for the second object.
    let mut kinds: Vec<ClassKind> = (0..cfg.objects)
        .map(|_| classes[rng.index(classes.len())])
        .collect();
    if kinds.len() >= 2 && rng.chance(cfg.duplicate_probability) {
        kinds[1] = kinds[0];
    }
    // Colours: objects of one class take distinct main colours while the palette allows.
    let mut colours: Vec<Colour> = Vec::new();
    for (n, &k) in kinds.iter().enumerate() {
        let used: Vec<Colour> = (0..n)
            .filter(|&m| kinds[m] == k)
            .map(|m| colours[m])
            .collect();
        let free: Vec<Colour> = k
            .colours()
            .iter()
            .copied()
            .filter(|c| !used.contains(c))
            .collect();
        let pool = if free.is_empty() { k.colours() } else { &free };
        colours.push(pool[rng.index(pool.len())]);
    }
    // Geometry and accents first, then poses: largest footprints first, restarting the whole
    // layout when an object finds no free spot (all from the one seeded stream).
    let mut items = Vec::new();
    for (n, &k) in kinds.iter().enumerate() {
        let geoms = build(k, &mut rng);
        let accent = if rng.chance(k.two_tone_probability()) {
            let others: Vec<Colour> = Colour::ALL
                .into_iter()
                .filter(|&c| c != colours[n])
                .collect();
            Some(others[rng.index(others.len())])
        } else {
            None
        };
        let (local, _) = object_frame_boxes(k, &geoms);
        items.push((k, geoms, accent, local));
    }
    let mut order: Vec<usize> = (0..items.len()).collect();
    let radius = |i: usize| {
        let b = &items[i].3;
        b.size().x * b.size().y
    };
    order.sort_by(|&a, &b| radius(b).total_cmp(&radius(a)).then(a.cmp(&b)));
    const RESTARTS: usize = 50;
    const ATTEMPTS: usize = 400;
    let mut poses: Vec<Option<([f32; 2], f32)>> = vec![None; items.len()];
    let mut done = false;
    for _ in 0..RESTARTS {
        let mut placed: Vec<Footprint> = Vec::new();
        poses.iter_mut().for_each(|p| *p = None);
        let mut ok = true;
        for &i in &order {
            let local = &items[i].3;
            let mut found = None;
            for _ in 0..ATTEMPTS {
                let yaw = rng.range(0.0, std::f32::consts::TAU);
                let xy = [
                    rng.range(-PLACE_HALF[0], PLACE_HALF[0]),
                    rng.range(-PLACE_HALF[1], PLACE_HALF[1]),
                ];
                let f = Footprint::new(local, xy, yaw);
                let h = f.aabb_half();
                let inside = f.centre[0].abs() + h[0] <= PLACE_HALF[0]
                    && f.centre[1].abs() + h[1] <= PLACE_HALF[1];
                let free = placed.iter().all(|p| p.separated(&f, PLACE_GAP));
                if inside && free {
                    placed.push(f);
                    found = Some((xy, yaw));
                    break;
                }
            }
            poses[i] = found;
            if found.is_none() {
                ok = false;
                break;
            }
        }
        if ok {
            done = true;
            break;
        }
    }
    if !done {
        return Err(SynthError::Placement {
            objects: cfg.objects,
            attempts: RESTARTS * ATTEMPTS,
        });
    }
    let mut placements = Vec::new();
    for ((k, geoms, accent, _), pose) in items.into_iter().zip(poses) {
        let Some((xy, yaw)) = pose else {
            return Err(SynthError::Placement {
                objects: cfg.objects,
                attempts: RESTARTS * ATTEMPTS,
            });
        };
        let n = placements.len();
        placements.push(Placement {
            class: k,
            colour: colours[n],
            accent,
            world_from_object: Mat4::from_rotation_translation(
                Quat::from_rotation_z(yaw),
                Vec3::new(xy[0], xy[1], TABLE_HEIGHT),
            ),
            geoms,
        });
    }
    Ok(Scene::from_placements(cfg.seed, &placements, light))
}

/// `world_from_camera` (OpenGL: looks down -Z, +Y up) of a camera at `eye` looking at
/// `target` with world +Z up.
pub fn look_at(eye: Vec3, target: Vec3) -> Mat4 {
    let forward = (target - eye).normalize();
    let right = forward.cross(Vec3::Z).normalize();
    let up = right.cross(forward);
    Mat4::from_cols(
        right.extend(0.0),
        up.extend(0.0),
        (-forward).extend(0.0),
        eye.extend(1.0),
    )
}

/// Look-at point of every camera (table centre, slightly above the top).
pub const LOOK_AT: Vec3 = Vec3::new(0.0, 0.0, 0.04);

/// Cameras on a spiral over the upper hemisphere: view `k` at elevation
/// `min + (max - min) (k + 0.5) / V`, azimuth `phase + k * golden angle`.
pub fn cameras(cfg: &SynthConfig) -> Vec<Camera> {
    let mut rng = Rng::new(cfg.seed ^ 0x0CA3_E7A5);
    let phase = rng.range(0.0, std::f32::consts::TAU);
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    let (lo, hi) = (
        cfg.elevation_min_deg.to_radians(),
        cfg.elevation_max_deg.to_radians(),
    );
    (0..cfg.views)
        .map(|k| {
            let el = lo + (hi - lo) * (k as f32 + 0.5) / cfg.views as f32;
            let az = phase + golden * k as f32;
            let eye = LOOK_AT
                + cfg.camera_distance
                    * Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            Camera::from_fov_x(
                cfg.size,
                cfg.size,
                cfg.fov_x_deg.to_radians(),
                look_at(eye, LOOK_AT),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_is_rigid_and_looks_at_target() {
        let m = look_at(Vec3::new(1.0, -0.5, 0.7), LOOK_AT);
        let cam = Camera::from_fov_x(64, 64, 0.8, m);
        let (uv, depth) = cam.project(LOOK_AT).expect("in front");
        assert!((uv - glam::Vec2::new(32.0, 32.0)).length() < 1e-3);
        assert!((depth - (Vec3::new(1.0, -0.5, 0.7) - LOOK_AT).length()).abs() < 1e-5);
        assert!(clipgrasp_core::rigid_from_rows(&crate::gt::rows(&m)).is_ok());
        // Up in the image is up in the world.
        let above = cam.project(LOOK_AT + Vec3::Z * 0.1).expect("in front").0;
        assert!(above.y < 32.0);
    }

    #[test]
    fn validation_rejects_bad_values() {
        let ok = SynthConfig::default();
        assert_eq!(ok.validate().expect("default is valid").len(), 10);
        let bad = SynthConfig {
            views: 0,
            ..ok.clone()
        };
        assert!(matches!(
            bad.validate(),
            Err(SynthError::InvalidArgument { field: "views", .. })
        ));
        let bad = SynthConfig {
            size: 0,
            ..ok.clone()
        };
        assert!(bad.validate().is_err());
        let bad = SynthConfig {
            classes: Some(vec!["mug".into(), "teapot".into()]),
            ..ok.clone()
        };
        let err = bad.validate().expect_err("teapot is unknown");
        assert!(err.to_string().contains("teapot") && err.to_string().contains("banana"));
    }

    #[test]
    fn footprint_separation_hand_computed() {
        let a = Footprint {
            centre: [0.0, 0.0],
            axis: [1.0, 0.0],
            half: [0.1, 0.05],
        };
        let b = |x: f32, y: f32, yaw: f32| Footprint {
            centre: [x, y],
            axis: [yaw.cos(), yaw.sin()],
            half: [0.1, 0.05],
        };
        assert!(a.separated(&b(0.21, 0.0, 0.0), 0.005));
        assert!(!a.separated(&b(0.19, 0.0, 0.0), 0.0));
        assert!(a.separated(&b(0.0, 0.11, 0.0), 0.0));
        // Rotated 90 degrees: half extent 0.05 along x now.
        assert!(a.separated(&b(0.16, 0.0, std::f32::consts::FRAC_PI_2), 0.005));
        assert!(!a.separated(&b(0.14, 0.0, std::f32::consts::FRAC_PI_2), 0.0));
        // Diagonal: corner-to-corner at 45 degrees needs the extra axis.
        let d = b(0.0, 0.0, std::f32::consts::FRAC_PI_4);
        assert!(!a.separated(&d, 0.0));
        let h = d.aabb_half();
        assert!((h[0] - 0.15 * std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
    }

    #[test]
    fn objects_do_not_overlap_and_stay_on_the_table() {
        for seed in 0..20 {
            let cfg = SynthConfig {
                seed,
                objects: 10,
                ..SynthConfig::default()
            };
            let scene = generate(&cfg).expect("10 objects fit");
            assert_eq!(scene.objects.len(), 10);
            for (i, a) in scene.objects.iter().enumerate() {
                assert!(a.aabb.min.z >= -1e-4, "{} below the table", a.class);
                assert!(a.aabb.max.x.abs() < TABLE_HALF[0] && a.aabb.max.y.abs() < TABLE_HALF[1]);
                for b in &scene.objects[i + 1..] {
                    let (fa, fb) = (Footprint::of_obb(&a.obb), Footprint::of_obb(&b.obb));
                    assert!(
                        fa.separated(&fb, PLACE_GAP * 0.99),
                        "seed {seed}: {} and {} overlap",
                        a.class,
                        b.class
                    );
                }
            }
            let same: Vec<_> = scene
                .objects
                .iter()
                .flat_map(|a| {
                    scene.objects.iter().filter(move |b| {
                        b.id > a.id
                            && b.class == a.class
                            && b.colour == a.colour
                            && a.class != "banana"
                    })
                })
                .collect();
            assert!(same.is_empty(), "seed {seed}: same class and colour twice");
        }
    }
}
