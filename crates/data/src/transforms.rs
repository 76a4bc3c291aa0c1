//! `transforms*.json` parsing (Blender and nerfstudio formats) into posed cameras, and the
//! writer of the nerfstudio form ([`nerfstudio_transforms`]).

use std::path::{Path, PathBuf};

use clipgrasp_core::{rigid_from_rows, Aabb, Camera, Distortion};
use glam::Vec3;
use rayon::prelude::*;
use serde::Deserialize;

use crate::image_io::{image_error, load_rgb, load_rgba};
use crate::{DataError, Result, RgbImage, RgbaImage};

/// Which on-disk format a dataset was read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Blender,
    Nerfstudio,
}

/// One posed image.
#[derive(Clone, Debug)]
pub struct Frame {
    /// `file_path` as written in the JSON.
    pub file_path: String,
    /// Image file, resolved against the JSON's folder.
    pub image_path: PathBuf,
    /// File name of the frame without extension (`r_12` for `./train/r_12`): names outputs.
    pub stem: String,
    /// Camera at the image's full resolution.
    pub camera: Camera,
}

/// A parsed `transforms*.json`.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The JSON file this was read from.
    pub path: PathBuf,
    pub format: Format,
    pub frames: Vec<Frame>,
    /// Region to model, when the file names one (`scene_aabb`).
    pub scene_aabb: Option<Aabb>,
}

#[derive(Deserialize)]
struct RawFile {
    camera_angle_x: Option<f32>,
    fl_x: Option<f32>,
    fl_y: Option<f32>,
    cx: Option<f32>,
    cy: Option<f32>,
    w: Option<u32>,
    h: Option<u32>,
    k1: Option<f32>,
    k2: Option<f32>,
    p1: Option<f32>,
    p2: Option<f32>,
    camera_model: Option<String>,
    scene_aabb: Option<[[f32; 3]; 2]>,
    frames: Option<Vec<RawFrame>>,
}

#[derive(Deserialize)]
struct RawFrame {
    file_path: String,
    transform_matrix: [[f32; 4]; 4],
    fl_x: Option<f32>,
    fl_y: Option<f32>,
    cx: Option<f32>,
    cy: Option<f32>,
    w: Option<u32>,
    h: Option<u32>,
    k1: Option<f32>,
    k2: Option<f32>,
    p1: Option<f32>,
    p2: Option<f32>,
}

fn image_size(path: &Path) -> Result<(u32, u32)> {
    image::image_dimensions(path).map_err(|e| image_error(path, e))
}

/// Reads a Blender or nerfstudio `transforms*.json`. Poses are validated (finite, rigid);
/// Blender image sizes are read from the image headers (all frames must share one size).
pub fn load_transforms(path: &Path) -> Result<Dataset> {
    let text = std::fs::read_to_string(path).map_err(|cause| DataError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    let raw: RawFile = serde_json::from_str(&text).map_err(|cause| DataError::Json {
        path: path.to_path_buf(),
        cause,
    })?;
    let fmt_err = |message: String| DataError::Format {
        path: path.to_path_buf(),
        message,
    };
    let root = path.parent().unwrap_or(Path::new("."));
    let raw_frames = raw.frames.as_deref().unwrap_or_default();
    if raw_frames.is_empty() {
        return Err(fmt_err("the frame list is empty (no `frames`)".into()));
    }
    if let Some(model) = &raw.camera_model {
        if !matches!(model.as_str(), "OPENCV" | "PINHOLE" | "SIMPLE_PINHOLE") {
            return Err(fmt_err(format!(
                "camera_model {model:?} is not supported (use OPENCV or PINHOLE)"
            )));
        }
    }
    let nerfstudio = raw.fl_x.is_some() || raw_frames.iter().any(|f| f.fl_x.is_some());
    let format = if nerfstudio {
        Format::Nerfstudio
    } else if raw.camera_angle_x.is_some() {
        Format::Blender
    } else {
        return Err(fmt_err(
            "neither `camera_angle_x` (Blender) nor `fl_x` (nerfstudio) is given".into(),
        ));
    };
    let mut frames = Vec::with_capacity(raw_frames.len());
    let mut blender_size: Option<(u32, u32)> = None;
    for (index, f) in raw_frames.iter().enumerate() {
        let world_from_camera =
            rigid_from_rows(&f.transform_matrix).map_err(|cause| DataError::Pose {
                path: path.to_path_buf(),
                index,
                file: f.file_path.clone(),
                cause,
            })?;
        let mut image_path = root.join(&f.file_path);
        if format == Format::Blender && image_path.extension().is_none() {
            image_path.set_extension("png");
        }
        let stem = image_path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .ok_or_else(|| {
                fmt_err(format!(
                    "frame {index}: file_path {:?} has no file name",
                    f.file_path
                ))
            })?;
        let camera = match format {
            Format::Blender => {
                let (w, h) = match blender_size {
                    Some(s) => s,
                    None => {
                        let s = image_size(&image_path)?;
                        blender_size = Some(s);
                        s
                    }
                };
                let angle = raw.camera_angle_x.unwrap_or_default();
                if !(angle.is_finite() && angle > 0.0 && angle < std::f32::consts::PI) {
                    return Err(fmt_err(format!(
                        "camera_angle_x = {angle} is not a field of view in (0, pi)"
                    )));
                }
                Camera::from_fov_x(w, h, angle, world_from_camera)
            }
            Format::Nerfstudio => {
                let (w, h) = match (f.w.or(raw.w), f.h.or(raw.h)) {
                    (Some(w), Some(h)) => (w, h),
                    _ => image_size(&image_path)?,
                };
                let fx = f
                    .fl_x
                    .or(raw.fl_x)
                    .ok_or_else(|| fmt_err(format!("frame {index}: no fl_x")))?;
                let fy = f.fl_y.or(raw.fl_y).unwrap_or(fx);
                let cx = f.cx.or(raw.cx).unwrap_or(w as f32 * 0.5);
                let cy = f.cy.or(raw.cy).unwrap_or(h as f32 * 0.5);
                for (name, v) in [("fl_x", fx), ("fl_y", fy), ("cx", cx), ("cy", cy)] {
                    if !v.is_finite() || (name.starts_with("fl") && v <= 0.0) {
                        return Err(fmt_err(format!("frame {index}: {name} = {v} is not valid")));
                    }
                }
                let d = Distortion {
                    k1: f.k1.or(raw.k1).unwrap_or(0.0),
                    k2: f.k2.or(raw.k2).unwrap_or(0.0),
                    p1: f.p1.or(raw.p1).unwrap_or(0.0),
                    p2: f.p2.or(raw.p2).unwrap_or(0.0),
                };
                Camera {
                    width: w,
                    height: h,
                    fx,
                    fy,
                    cx,
                    cy,
                    distortion: (!d.is_identity()).then_some(d),
                    world_from_camera,
                }
            }
        };
        if camera.width == 0 || camera.height == 0 {
            return Err(fmt_err(format!(
                "frame {index}: image size {}x{} is empty",
                camera.width, camera.height
            )));
        }
        frames.push(Frame {
            file_path: f.file_path.clone(),
            image_path,
            stem,
            camera,
        });
    }
    let scene_aabb = match raw.scene_aabb {
        Some([lo, hi]) => {
            let b = Aabb::new(Vec3::from(lo), Vec3::from(hi));
            if !(b.min.is_finite() && b.max.is_finite()) || b.min.cmpge(b.max).any() {
                return Err(fmt_err(format!(
                    "scene_aabb {lo:?}..{hi:?} is not a non-empty box"
                )));
            }
            Some(b)
        }
        None => None,
    };
    Ok(Dataset {
        path: path.to_path_buf(),
        format,
        frames,
        scene_aabb,
    })
}

fn check_size(f: &Frame) -> Result<()> {
    let (w, h) = image_size(&f.image_path)?;
    if (w, h) != (f.camera.width, f.camera.height) {
        return Err(DataError::SizeMismatch {
            path: f.image_path.clone(),
            got_w: w,
            got_h: h,
            want_w: f.camera.width,
            want_h: f.camera.height,
        });
    }
    Ok(())
}

impl Dataset {
    /// Loads every frame's image in parallel, composited on `background` and downscaled by
    /// `downscale`; returns the images with their cameras at that resolution. Fails on the first
    /// unreadable image or on an image whose size differs from its camera's.
    pub fn load_images(
        &self,
        background: [f32; 3],
        downscale: u32,
    ) -> Result<Vec<(Camera, RgbImage)>> {
        self.frames
            .par_iter()
            .map(|f| {
                check_size(f)?;
                Ok((
                    f.camera.downscaled(downscale),
                    load_rgb(&f.image_path, background, downscale)?,
                ))
            })
            .collect()
    }

    /// Like [`Dataset::load_images`] but keeps the alpha channel (premultiplied RGBA).
    pub fn load_images_rgba(&self, downscale: u32) -> Result<Vec<(Camera, RgbaImage)>> {
        self.frames
            .par_iter()
            .map(|f| {
                check_size(f)?;
                Ok((
                    f.camera.downscaled(downscale),
                    load_rgba(&f.image_path, downscale)?,
                ))
            })
            .collect()
    }

    /// The region a field should model: `scene_aabb` when given; the `[-1.5, 1.5]^3` cube of
    /// NeRF-Synthetic for Blender files; otherwise a box around the cameras' look-at region.
    pub fn default_aabb(&self) -> Aabb {
        if let Some(b) = self.scene_aabb {
            return b;
        }
        match self.format {
            Format::Blender => Aabb::cube(1.5),
            Format::Nerfstudio => {
                // Cameras look at the scene: take the box of the camera centres, shrunk
                // towards its centre (the scene lies inside the camera ring/hemisphere).
                let mut lo = Vec3::splat(f32::INFINITY);
                let mut hi = Vec3::splat(f32::NEG_INFINITY);
                for f in &self.frames {
                    lo = lo.min(f.camera.origin());
                    hi = hi.max(f.camera.origin());
                }
                let c = (lo + hi) * 0.5;
                let half = ((hi - lo) * 0.5).max_element().max(1e-3);
                Aabb::new(c - Vec3::splat(half), c + Vec3::splat(half))
            }
        }
    }
}

/// A nerfstudio `transforms.json` of the given frames (`file_path`, camera): shared intrinsics
/// at the top level when every frame has the same, else per frame; OpenCV distortion when any
/// frame has it; `scene_aabb` when given. [`crate::load_transforms`] reads it back.
pub fn nerfstudio_transforms(
    frames: &[(String, &Camera)],
    scene_aabb: Option<&Aabb>,
) -> serde_json::Value {
    use serde_json::{json, Map, Value};
    let intr = |c: &Camera| {
        let d = c.distortion.unwrap_or_default();
        [
            c.width as f64,
            c.height as f64,
            c.fx as f64,
            c.fy as f64,
            c.cx as f64,
            c.cy as f64,
            d.k1 as f64,
            d.k2 as f64,
            d.p1 as f64,
            d.p2 as f64,
        ]
    };
    let put = |m: &mut Map<String, Value>, c: &Camera| {
        let v = intr(c);
        for (k, key) in ["w", "h", "fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2"]
            .iter()
            .enumerate()
        {
            let val = if k < 2 {
                json!(v[k] as u64)
            } else {
                json!(v[k])
            };
            m.insert(key.to_string(), val);
        }
    };
    let shared = frames
        .first()
        .map(|f| intr(f.1))
        .filter(|first| frames.iter().all(|f| intr(f.1) == *first));
    let any_distortion = frames.iter().any(|f| f.1.distortion.is_some());
    let mut top = Map::new();
    top.insert(
        "camera_model".into(),
        json!(if any_distortion { "OPENCV" } else { "PINHOLE" }),
    );
    if shared.is_some() {
        if let Some(f) = frames.first() {
            put(&mut top, f.1);
        }
    }
    if let Some(b) = scene_aabb {
        top.insert(
            "scene_aabb".into(),
            json!([b.min.to_array(), b.max.to_array()]),
        );
    }
    let list: Vec<Value> = frames
        .iter()
        .map(|(file_path, c)| {
            let mut m = Map::new();
            m.insert("file_path".into(), json!(file_path));
            let rows: Vec<[f32; 4]> = (0..4)
                .map(|r| c.world_from_camera.row(r).to_array())
                .collect();
            m.insert("transform_matrix".into(), json!(rows));
            if shared.is_none() {
                put(&mut m, c);
            }
            Value::Object(m)
        })
        .collect();
    top.insert("frames".into(), Value::Array(list));
    Value::Object(top)
}
