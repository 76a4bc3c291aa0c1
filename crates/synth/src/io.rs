//! Writing a generated scene as a dataset (nerfstudio `transforms.json`, Blender
//! `transforms_{train,val,test}.json`, per-view PNG maps, `scene.json`, the MuJoCo model
//! `scene.xml`) and reading the ground truth back. Encodings are documented in docs/synth.md
//! and repeated in `scene.json`.

use std::fs;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use glam::Mat4;
use image::{codecs::png::PngEncoder, ImageBuffer, Luma, Rgb};
use rayon::prelude::*;
use serde_json::json;

use clipgrasp_core::{rigid_from_rows, Camera};

use crate::error::SynthError;
use crate::gt::{self, ClassEntry, Encodings, IntrinsicsGt, PartEntry, SceneGt, ViewEntry};
use crate::mjcf::SCENE_XML;
use crate::objects::ClassKind;
use crate::render::{render_view, ViewRender};
use crate::scene::{cameras, generate, Scene, SynthConfig, TABLE_HEIGHT};

/// Folder of the RGB images.
pub const RGB_DIR: &str = "images";
/// Folder of the depth maps.
pub const DEPTH_DIR: &str = "depth";
/// Folder of the instance maps.
pub const INSTANCE_DIR: &str = "instance";
/// Folder of the class maps.
pub const CLASS_DIR: &str = "class";
/// Folder of the part maps.
pub const PART_DIR: &str = "part";
/// Metres per unit of the 16-bit depth PNGs (0.1 mm).
pub const DEPTH_SCALE: f32 = 1e-4;
/// Marker file written first into an output folder.
pub const MARKER: &str = ".clipgrasp-synth";

const MAP_DIRS: [&str; 5] = [RGB_DIR, DEPTH_DIR, INSTANCE_DIR, CLASS_DIR, PART_DIR];

/// Stem of view `k`'s files ("frame_0007").
pub fn frame_name(k: usize) -> String {
    format!("frame_{k:04}")
}

pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    Ok(clipgrasp_core::write_atomic(path, bytes)?)
}

/// Depth in metres to its 16-bit code: `round(d / 1e-4)`, 0 for no hit, saturating at 65535.
pub fn depth_to_code(d: f32) -> u16 {
    if d <= 0.0 || !d.is_finite() {
        0
    } else {
        (d / DEPTH_SCALE).round().clamp(1.0, 65535.0) as u16
    }
}

/// Inverse of [`depth_to_code`] (0 stays 0 = no hit).
pub fn code_to_depth(c: u16) -> f32 {
    c as f32 * DEPTH_SCALE
}

fn encode_rgb(path: &Path, w: u32, h: u32, rgb: &[u8]) -> Result<Vec<u8>, SynthError> {
    let img: ImageBuffer<Rgb<u8>, &[u8]> =
        ImageBuffer::from_raw(w, h, rgb).ok_or_else(|| SynthError::BadFile {
            path: path.to_path_buf(),
            reason: format!("RGB buffer of {} bytes for {w}x{h}", rgb.len()),
        })?;
    let mut out = Vec::new();
    img.write_with_encoder(PngEncoder::new(Cursor::new(&mut out)))
        .map_err(|cause| SynthError::Image {
            path: path.to_path_buf(),
            cause,
        })?;
    Ok(out)
}

fn encode_u16(path: &Path, w: u32, h: u32, data: Vec<u16>) -> Result<Vec<u8>, SynthError> {
    let n = data.len();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(w, h, data).ok_or_else(|| SynthError::BadFile {
            path: path.to_path_buf(),
            reason: format!("16-bit buffer of {n} values for {w}x{h}"),
        })?;
    let mut out = Vec::new();
    img.write_with_encoder(PngEncoder::new(Cursor::new(&mut out)))
        .map_err(|cause| SynthError::Image {
            path: path.to_path_buf(),
            cause,
        })?;
    Ok(out)
}

/// Writes the five files of one view into `dir`.
pub fn write_view(dir: &Path, k: usize, view: &ViewRender) -> Result<(), SynthError> {
    let name = format!("{}.png", frame_name(k));
    let (w, h) = (view.width, view.height);
    let p = dir.join(RGB_DIR).join(&name);
    write_atomic(&p, &encode_rgb(&p, w, h, &view.rgb)?)?;
    let p = dir.join(DEPTH_DIR).join(&name);
    let codes = view.depth.iter().map(|&d| depth_to_code(d)).collect();
    write_atomic(&p, &encode_u16(&p, w, h, codes)?)?;
    for (sub, ids) in [
        (INSTANCE_DIR, &view.instance),
        (CLASS_DIR, &view.class),
        (PART_DIR, &view.part),
    ] {
        let p = dir.join(sub).join(&name);
        write_atomic(&p, &encode_u16(&p, w, h, ids.clone())?)?;
    }
    Ok(())
}

/// Makes `dir` ready for output: creates it, or accepts it when empty, when it holds a
/// previous synth output (stale frames are removed), or when `force` is set.
pub fn prepare_dir(dir: &Path, force: bool) -> Result<(), SynthError> {
    if dir.exists() {
        if !dir.is_dir() {
            return Err(SynthError::BadFile {
                path: dir.to_path_buf(),
                reason: "exists and is not a folder".into(),
            });
        }
        let mut entries = fs::read_dir(dir).map_err(|e| SynthError::io(dir, e))?;
        let empty = entries.next().is_none();
        let ours = dir.join(MARKER).is_file()
            || dir.join("scene.json").is_file() && {
                fs::read_to_string(dir.join("scene.json"))
                    .ok()
                    .is_some_and(|s| s.contains(gt::FORMAT))
            };
        if !empty && !ours && !force {
            return Err(SynthError::NotSynthOutput {
                path: dir.to_path_buf(),
            });
        }
        if ours {
            for sub in MAP_DIRS {
                let d = dir.join(sub);
                let Ok(rd) = fs::read_dir(&d) else { continue };
                for e in rd.flatten() {
                    let name = e.file_name();
                    let name = name.to_string_lossy();
                    if name.starts_with("frame_") {
                        fs::remove_file(e.path()).map_err(|err| SynthError::io(e.path(), err))?;
                    }
                }
            }
        }
    }
    fs::create_dir_all(dir).map_err(|e| SynthError::io(dir, e))?;
    write_atomic(&dir.join(MARKER), gt::FORMAT.as_bytes())?;
    for sub in MAP_DIRS {
        let d = dir.join(sub);
        fs::create_dir_all(&d).map_err(|e| SynthError::io(&d, e))?;
    }
    Ok(())
}

fn class_table() -> Vec<ClassEntry> {
    let mut v = vec![ClassEntry {
        id: 1,
        name: "table".into(),
        noun: "table".into(),
        parts: vec![PartEntry {
            id: 1,
            name: "top".into(),
            main: true,
        }],
    }];
    for k in ClassKind::ALL {
        v.push(ClassEntry {
            id: k.id(),
            name: k.key().into(),
            noun: k.noun().into(),
            parts: k
                .parts()
                .iter()
                .enumerate()
                .map(|(i, p)| PartEntry {
                    id: k.part_id(i),
                    name: p.name.into(),
                    main: p.main,
                })
                .collect(),
        });
    }
    v
}

/// Split of view `k`.
pub fn split_of(cfg: &SynthConfig, k: usize) -> &'static str {
    if k.is_multiple_of(cfg.test_every as usize) {
        "test"
    } else {
        "train"
    }
}

/// The `scene.json` content of a scene seen by `cams`.
pub fn scene_gt(scene: &Scene, cfg: &SynthConfig, cams: &[Camera]) -> SceneGt {
    let c0 = cams.first().copied().unwrap_or(Camera::from_fov_x(
        cfg.size,
        cfg.size,
        cfg.fov_x_deg.to_radians(),
        Mat4::IDENTITY,
    ));
    let file = |sub: &str, k: usize| format!("{sub}/{}.png", frame_name(k));
    SceneGt {
        format: gt::FORMAT.into(),
        version: gt::VERSION,
        seed: scene.seed,
        units: "metres".into(),
        up: glam::Vec3::Z,
        table_height: TABLE_HEIGHT,
        table: scene.table.clone(),
        scene_aabb: [scene.scene_aabb.min, scene.scene_aabb.max],
        world_from_base: gt::rows(&scene.world_from_base),
        robot: "franka_panda".into(),
        light: scene.light,
        intrinsics: IntrinsicsGt {
            width: c0.width,
            height: c0.height,
            fl_x: c0.fx,
            fl_y: c0.fy,
            cx: c0.cx,
            cy: c0.cy,
            camera_angle_x: cfg.fov_x_deg.to_radians(),
        },
        samples_per_pixel: cfg.samples_per_pixel,
        encodings: Encodings {
            rgb: "8-bit sRGB PNG, white (background colour) where rays hit nothing".into(),
            depth: "16-bit grayscale PNG, z-depth along the optical axis of the pixel-centre ray, metres = value * depth_scale, 0 = no hit".into(),
            depth_scale: DEPTH_SCALE,
            instance: "16-bit grayscale PNG: 0 nothing, 1 table, objects[].id".into(),
            class: "16-bit grayscale PNG: 0 nothing, 1 table, classes[].id".into(),
            part: "16-bit grayscale PNG: 0 nothing, 1 table top, classes[].parts[].id".into(),
        },
        classes: class_table(),
        objects: scene.objects.clone(),
        views: cams
            .iter()
            .enumerate()
            .map(|(k, cam)| ViewEntry {
                index: k,
                split: split_of(cfg, k).into(),
                rgb: file(RGB_DIR, k),
                depth: file(DEPTH_DIR, k),
                instance: file(INSTANCE_DIR, k),
                class: file(CLASS_DIR, k),
                part: file(PART_DIR, k),
                transform_matrix: gt::rows(&cam.world_from_camera),
            })
            .collect(),
    }
}

fn to_json_bytes(path: &Path, v: &impl serde::Serialize) -> Result<Vec<u8>, SynthError> {
    let mut s = serde_json::to_vec_pretty(v).map_err(|cause| SynthError::Json {
        path: path.to_path_buf(),
        cause,
    })?;
    s.push(b'\n');
    Ok(s)
}

/// Writes `transforms.json` (nerfstudio, all frames) and `transforms_{train,val,test}.json`
/// (Blender; val repeats test).
pub fn write_transforms(dir: &Path, gt: &SceneGt) -> Result<(), SynthError> {
    let i = &gt.intrinsics;
    let frames: Vec<_> = gt
        .views
        .iter()
        .map(|v| {
            json!({
                "file_path": v.rgb,
                "depth_file_path": v.depth,
                "transform_matrix": v.transform_matrix,
            })
        })
        .collect();
    let ns = json!({
        "camera_model": "OPENCV",
        "fl_x": i.fl_x, "fl_y": i.fl_y, "cx": i.cx, "cy": i.cy,
        "w": i.width, "h": i.height,
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "depth_unit_scale_factor": DEPTH_SCALE,
        "scene_aabb": gt.scene_aabb,
        "frames": frames,
    });
    let p = dir.join("transforms.json");
    write_atomic(&p, &to_json_bytes(&p, &ns)?)?;
    for (file, split) in [
        ("transforms_train.json", "train"),
        ("transforms_val.json", "test"),
        ("transforms_test.json", "test"),
    ] {
        let frames: Vec<_> = gt
            .views
            .iter()
            .filter(|v| v.split == split)
            .map(|v| {
                json!({
                    "file_path": v.rgb.trim_end_matches(".png"),
                    "transform_matrix": v.transform_matrix,
                })
            })
            .collect();
        let b = json!({
            "camera_angle_x": i.camera_angle_x,
            "scene_aabb": gt.scene_aabb,
            "frames": frames,
        });
        let p = dir.join(file);
        write_atomic(&p, &to_json_bytes(&p, &b)?)?;
    }
    Ok(())
}

/// What [`write_dataset`] produced.
#[derive(Clone, Debug)]
pub struct DatasetSummary {
    pub gt: SceneGt,
    pub train_views: usize,
    pub test_views: usize,
}

/// Generates the scene of `cfg` and writes the whole dataset into `dir`; `progress` advances
/// once per finished view (from worker threads). Arguments are checked before anything is
/// written.
pub fn write_dataset(
    cfg: &SynthConfig,
    dir: &Path,
    force: bool,
    progress: &dyn clipgrasp_core::Progress,
) -> Result<DatasetSummary, SynthError> {
    let scene = generate(cfg)?;
    let cams = cameras(cfg);
    prepare_dir(dir, force)?;
    cams.par_iter()
        .enumerate()
        .try_for_each(|(k, cam)| -> Result<(), SynthError> {
            let view = render_view(&scene, cam, cfg.samples_per_pixel, k as u32);
            write_view(dir, k, &view)?;
            progress.advance(1);
            Ok(())
        })?;
    let gt = scene_gt(&scene, cfg, &cams);
    write_transforms(dir, &gt)?;
    write_xml(&scene, dir)?;
    let p = dir.join("scene.json");
    write_atomic(&p, &to_json_bytes(&p, &gt)?)?;
    let test_views = gt.views.iter().filter(|v| v.split == "test").count();
    Ok(DatasetSummary {
        train_views: gt.views.len() - test_views,
        test_views,
        gt,
    })
}

/// Reads `scene.json` from a scene folder.
pub fn read_scene(dir: &Path) -> Result<SceneGt, SynthError> {
    let p = dir.join("scene.json");
    let s = fs::read_to_string(&p).map_err(|e| SynthError::io(&p, e))?;
    let gt: SceneGt = serde_json::from_str(&s).map_err(|cause| SynthError::Json {
        path: p.clone(),
        cause,
    })?;
    if gt.format != gt::FORMAT {
        return Err(SynthError::BadFile {
            path: p,
            reason: format!("format is {:?}, expected {:?}", gt.format, gt::FORMAT),
        });
    }
    Ok(gt)
}

/// A 16-bit single-channel map read from PNG.
#[derive(Clone, Debug, PartialEq)]
pub struct U16Map {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u16>,
}

/// Reads a 16-bit grayscale PNG (id maps, raw depth codes).
pub fn read_u16_png(path: &Path) -> Result<U16Map, SynthError> {
    let img = image::open(path).map_err(|cause| SynthError::Image {
        path: path.to_path_buf(),
        cause,
    })?;
    let (width, height) = (img.width(), img.height());
    match img {
        image::DynamicImage::ImageLuma16(buf) => Ok(U16Map {
            width,
            height,
            data: buf.into_raw(),
        }),
        other => Err(SynthError::BadFile {
            path: path.to_path_buf(),
            reason: format!("expected a 16-bit grayscale PNG, found {:?}", other.color()),
        }),
    }
}

/// A metric depth map: z-depth in metres, 0 where nothing was hit.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

impl DepthMap {
    /// Depth at pixel `(u, v)`; `None` outside the image or where nothing was hit.
    pub fn at(&self, u: u32, v: u32) -> Option<f32> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let d = self.metres[(v * self.width + u) as usize];
        (d > 0.0).then_some(d)
    }
}

/// Reads a depth PNG written by [`write_view`] (metres = value * [`DEPTH_SCALE`]).
pub fn read_depth_png(path: &Path) -> Result<DepthMap, SynthError> {
    let m = read_u16_png(path)?;
    Ok(DepthMap {
        width: m.width,
        height: m.height,
        metres: m.data.into_iter().map(code_to_depth).collect(),
    })
}

/// The ground truth of one view, with its camera.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewGt {
    pub camera: Camera,
    pub depth: Vec<f32>,
    pub instance: Vec<u16>,
    pub class: Vec<u16>,
    pub part: Vec<u16>,
}

impl ViewGt {
    /// From an in-memory render.
    pub fn from_render(render: &ViewRender, camera: Camera) -> Self {
        Self {
            camera,
            depth: render.depth.clone(),
            instance: render.instance.clone(),
            class: render.class.clone(),
            part: render.part.clone(),
        }
    }

    pub fn width(&self) -> u32 {
        self.camera.width
    }

    pub fn height(&self) -> u32 {
        self.camera.height
    }

    /// World point seen at pixel `(u, v)` (centre ray, depth map); `None` where nothing was hit.
    pub fn back_project(&self, u: u32, v: u32) -> Option<glam::Vec3> {
        if u >= self.width() || v >= self.height() {
            return None;
        }
        let d = self.depth[(v * self.width() + u) as usize];
        if d <= 0.0 {
            return None;
        }
        let ray = self.camera.pixel_ray(u, v);
        let forward = -self.camera.world_from_camera.z_axis.truncate().normalize();
        Some(ray.at(d / ray.dir.dot(forward)))
    }
}

/// Camera of view `index` of a scene.
pub fn view_camera(gt: &SceneGt, index: usize) -> Result<Camera, SynthError> {
    let v = gt.views.get(index).ok_or_else(|| SynthError::BadFile {
        path: PathBuf::from("scene.json"),
        reason: format!("no view {index} (scene has {})", gt.views.len()),
    })?;
    let pose = rigid_from_rows(&v.transform_matrix).map_err(|e| SynthError::BadFile {
        path: PathBuf::from("scene.json"),
        reason: format!("view {index}: {e}"),
    })?;
    let i = &gt.intrinsics;
    Ok(Camera {
        width: i.width,
        height: i.height,
        fx: i.fl_x,
        fy: i.fl_y,
        cx: i.cx,
        cy: i.cy,
        distortion: None,
        world_from_camera: pose,
    })
}

/// Reads the ground-truth maps of view `index` from a scene folder.
pub fn read_view(dir: &Path, gt: &SceneGt, index: usize) -> Result<ViewGt, SynthError> {
    let camera = view_camera(gt, index)?;
    let v = &gt.views[index];
    let depth = read_depth_png(&dir.join(&v.depth))?;
    let mut maps = Vec::new();
    for f in [&v.instance, &v.class, &v.part] {
        let p = dir.join(f);
        let m = read_u16_png(&p)?;
        if (m.width, m.height) != (camera.width, camera.height) {
            return Err(SynthError::BadFile {
                path: p,
                reason: format!(
                    "{}x{} map, expected {}x{}",
                    m.width, m.height, camera.width, camera.height
                ),
            });
        }
        maps.push(m.data);
    }
    let part = maps.pop().unwrap_or_default();
    let class = maps.pop().unwrap_or_default();
    let instance = maps.pop().unwrap_or_default();
    Ok(ViewGt {
        camera,
        depth: depth.metres,
        instance,
        class,
        part,
    })
}

/// Writes `scene.xml` of `scene` into `dir` (atomically, as `scene.json`).
pub(crate) fn write_xml(scene: &Scene, dir: &Path) -> Result<PathBuf, SynthError> {
    let p = dir.join(SCENE_XML);
    write_atomic(&p, crate::mjcf::scene_mjcf(scene).as_bytes())?;
    Ok(p)
}

/// Regenerates the scene of `cfg` (nothing is rendered) and writes only its `scene.xml` into
/// `dir`, for scene folders written before `scene.xml` existed. When `dir` holds a
/// `scene.json`, it must describe the same scene (seed, classes and poses), else nothing is
/// written.
pub fn write_scene_mjcf(cfg: &SynthConfig, dir: &Path) -> Result<PathBuf, SynthError> {
    let scene = generate(cfg)?;
    let json = dir.join("scene.json");
    if json.is_file() {
        let gt = read_scene(dir)?;
        let mismatch = |reason: String| SynthError::BadFile {
            path: json.clone(),
            reason: format!("{reason}; {SCENE_XML} not written"),
        };
        if gt.seed != scene.seed || gt.objects.len() != scene.objects.len() {
            return Err(mismatch(format!(
                "holds seed {} with {} objects, the configuration gives seed {} with {}",
                gt.seed,
                gt.objects.len(),
                scene.seed,
                scene.objects.len()
            )));
        }
        for (a, b) in gt.objects.iter().zip(&scene.objects) {
            let moved = a
                .world_from_object
                .iter()
                .flatten()
                .zip(b.world_from_object.iter().flatten())
                .any(|(x, y)| (x - y).abs() > 1e-5);
            if a.id != b.id || a.class != b.class || moved {
                return Err(mismatch(format!(
                    "object {} ({}) differs from the regenerated object {} ({})",
                    a.id, a.class, b.id, b.class
                )));
            }
        }
    }
    write_xml(&scene, dir)
}
