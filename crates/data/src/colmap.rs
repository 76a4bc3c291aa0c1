//! COLMAP sparse models (Schönberger & Frahm, "Structure-from-Motion Revisited", CVPR 2016):
//! reading and writing `cameras`, `images` and `points3D` in both the text (`.txt`) and the
//! binary (`.bin`) format, and importing a model as posed cameras in clipgrasp's convention.
//!
//! Conventions of a COLMAP model:
//! - `images` hold `camera_from_world` (rotation as the unit quaternion `QW QX QY QZ`, then
//!   `TX TY TZ`) in the OpenCV camera convention (+X right, +Y down, +Z forward). clipgrasp's
//!   cameras are OpenGL (+Y up, looking down -Z): `world_from_camera_gl = inverse(camera_from_world)
//!   * diag(1, -1, -1)`.
//! - Pixel coordinates have the upper-left pixel's centre at (0.5, 0.5), as ours: principal
//!   points carry over unchanged.
//! - Camera models and their parameter lists are those of `colmap/src/colmap/sensor/models.h`;
//!   the ones clipgrasp renders are [`SUPPORTED_MODELS`] (all are the OpenCV `k1 k2 p1 p2`
//!   model with some terms fixed at zero).
//!
//! The import ([`import_colmap`]) can normalise the scene as NeRF pipelines do (nerfstudio's
//! `auto_orient_and_center_poses`, instant-ngp's focus point): centre at the point nearest to
//! every optical axis, +Z along the mean camera up, scaled to a mean camera distance. When the
//! model has 3D points (at least 100 after trimming) whose horizontal spread has a clear major
//! axis, the turn about +Z is fixed too: that axis along +X, its sign towards the longer tail
//! (the third moment), so the same scene in any COLMAP frame lands in the same normalised frame
//! and a boxy scene lies along the voxel grid's axes. The similarity it applies is returned as
//! `world_from_nerf`, so groundings made in the run's frame map back to the model's frame (in
//! metres when the model's scale is known).

use std::path::{Path, PathBuf};

use clipgrasp_core::{Aabb, Camera, Distortion};
use glam::{DMat3, DQuat, DVec3, Mat4, Vec3};
use serde::{Deserialize, Serialize};

use crate::{DataError, Result};

/// Camera models whose images clipgrasp can train on directly.
pub const SUPPORTED_MODELS: &[&str] = &[
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
];

/// Every COLMAP camera model: binary id, name, number of parameters.
const MODELS: &[(i32, &str, usize)] = &[
    (0, "SIMPLE_PINHOLE", 3),
    (1, "PINHOLE", 4),
    (2, "SIMPLE_RADIAL", 4),
    (3, "RADIAL", 5),
    (4, "OPENCV", 8),
    (5, "OPENCV_FISHEYE", 8),
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
];

fn model_by_name(name: &str) -> Option<(i32, &'static str, usize)> {
    MODELS.iter().copied().find(|m| m.1 == name)
}

fn model_by_id(id: i32) -> Option<(i32, &'static str, usize)> {
    MODELS.iter().copied().find(|m| m.0 == id)
}

/// One entry of `cameras`.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    /// Model name (`PINHOLE`, `OPENCV`, ...).
    pub model: String,
    pub width: u64,
    pub height: u64,
    /// The model's parameters in COLMAP's order (`fx fy cx cy k1 k2 p1 p2` for OPENCV).
    pub params: Vec<f64>,
}

/// Intrinsics of a supported camera model in clipgrasp's terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

impl ColmapCamera {
    /// The pinhole + OpenCV-distortion intrinsics, or why this camera cannot be used.
    pub fn intrinsics(&self) -> std::result::Result<Intrinsics, String> {
        let p = &self.params;
        let want = model_by_name(&self.model).map(|m| m.2);
        if want != Some(p.len()) {
            return Err(format!(
                "camera {} ({}) has {} parameters, expected {}",
                self.id,
                self.model,
                p.len(),
                want.map_or("a known model".to_string(), |n| n.to_string())
            ));
        }
        let zero = Distortion::default();
        let (fx, fy, cx, cy, distortion) = match self.model.as_str() {
            "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], zero),
            "PINHOLE" => (p[0], p[1], p[2], p[3], zero),
            "SIMPLE_RADIAL" => (
                p[0],
                p[0],
                p[1],
                p[2],
                Distortion {
                    k1: p[3] as f32,
                    ..zero
                },
            ),
            "RADIAL" => (
                p[0],
                p[0],
                p[1],
                p[2],
                Distortion {
                    k1: p[3] as f32,
                    k2: p[4] as f32,
                    ..zero
                },
            ),
            "OPENCV" => (
                p[0],
                p[1],
                p[2],
                p[3],
                Distortion {
                    k1: p[4] as f32,
                    k2: p[5] as f32,
                    p1: p[6] as f32,
                    p2: p[7] as f32,
                },
            ),
            other => {
                return Err(format!(
                    "camera {} uses the {other} model, which clipgrasp does not render \
                     (supported: {}); undistort the images first with `colmap \
                     image_undistorter`, which writes a PINHOLE model",
                    self.id,
                    SUPPORTED_MODELS.join(", ")
                ))
            }
        };
        if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
            return Err(format!(
                "camera {}: focal length {fx}, {fy} is not positive",
                self.id
            ));
        }
        if !(cx.is_finite() && cy.is_finite()) || p.iter().any(|v| !v.is_finite()) {
            return Err(format!(
                "camera {}: parameters {p:?} are not finite",
                self.id
            ));
        }
        if self.width == 0 || self.height == 0 || self.width > 1 << 16 || self.height > 1 << 16 {
            return Err(format!(
                "camera {}: image size {}x{} is not usable",
                self.id, self.width, self.height
            ));
        }
        Ok(Intrinsics {
            fx,
            fy,
            cx,
            cy,
            distortion,
        })
    }
}

/// One entry of `images` (a registered image); its 2D points are not kept.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub id: u32,
    /// Rotation of `camera_from_world`, `[w, x, y, z]`.
    pub qvec: [f64; 4],
    /// Translation of `camera_from_world`.
    pub tvec: [f64; 3],
    pub camera_id: u32,
    /// File name relative to the image folder (may contain `/`).
    pub name: String,
}

impl ColmapImage {
    /// `world_from_camera` in the OpenGL camera convention: rotation and camera centre.
    pub fn world_from_camera_gl(&self) -> std::result::Result<(DMat3, DVec3), String> {
        let [w, x, y, z] = self.qvec;
        let n = (w * w + x * x + y * y + z * z).sqrt();
        if !n.is_finite() || n < 1e-6 || self.tvec.iter().any(|v| !v.is_finite()) {
            return Err(format!(
                "image {} ({}): pose qvec {:?} tvec {:?} is not a rotation and a translation",
                self.id, self.name, self.qvec, self.tvec
            ));
        }
        let camera_from_world = DMat3::from_quat(DQuat::from_xyzw(x / n, y / n, z / n, w / n));
        let world_from_camera_cv = camera_from_world.transpose();
        let centre = -(world_from_camera_cv * DVec3::from(self.tvec));
        let gl_from_cv = DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0));
        Ok((world_from_camera_cv * gl_from_cv, centre))
    }
}

/// One entry of `points3D` (its track is not kept).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapPoint {
    pub id: u64,
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
    pub error: f64,
}

/// Which files a model was read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelFormat {
    Text,
    Binary,
}

/// A COLMAP sparse model (`sparse/0`).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapModel {
    pub cameras: Vec<ColmapCamera>,
    pub images: Vec<ColmapImage>,
    /// Empty when the model has no `points3D` file.
    pub points: Vec<ColmapPoint>,
}

fn format_err(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|cause| DataError::Io {
        path: path.to_path_buf(),
        cause,
    })
}

impl ColmapModel {
    /// Reads the model in `dir`: the binary files when `cameras.bin` and `images.bin` exist,
    /// else the text files. `points3D` is optional.
    pub fn read(dir: &Path) -> Result<(ColmapModel, ModelFormat)> {
        if !dir.is_dir() {
            return Err(format_err(
                dir,
                "is not a folder (give the COLMAP model folder, e.g. sparse/0)",
            ));
        }
        let file = |n: &str, ext: &str| dir.join(format!("{n}.{ext}"));
        let format = if file("cameras", "bin").is_file() && file("images", "bin").is_file() {
            ModelFormat::Binary
        } else if file("cameras", "txt").is_file() && file("images", "txt").is_file() {
            ModelFormat::Text
        } else {
            return Err(format_err(
                dir,
                "holds no COLMAP model (neither cameras.bin + images.bin nor cameras.txt + images.txt)",
            ));
        };
        let ext = match format {
            ModelFormat::Binary => "bin",
            ModelFormat::Text => "txt",
        };
        let text = |p: &Path| -> Result<String> {
            String::from_utf8(read_bytes(p)?)
                .map_err(|_| format_err(p, "is not UTF-8 text (a binary model is named .bin)"))
        };
        let (cameras_path, images_path, points_path) = (
            file("cameras", ext),
            file("images", ext),
            file("points3D", ext),
        );
        let (cameras, images) = match format {
            ModelFormat::Binary => (
                parse_cameras_bin(&cameras_path, &read_bytes(&cameras_path)?)?,
                parse_images_bin(&images_path, &read_bytes(&images_path)?)?,
            ),
            ModelFormat::Text => (
                parse_cameras_txt(&cameras_path, &text(&cameras_path)?)?,
                parse_images_txt(&images_path, &text(&images_path)?)?,
            ),
        };
        let points = match (points_path.is_file(), format) {
            (false, _) => Vec::new(),
            (true, ModelFormat::Binary) => {
                parse_points_bin(&points_path, &read_bytes(&points_path)?)?
            }
            (true, ModelFormat::Text) => parse_points_txt(&points_path, &text(&points_path)?)?,
        };
        let m = ColmapModel {
            cameras,
            images,
            points,
        };
        m.check(&images_path)?;
        Ok((m, format))
    }

    /// Ids unique, every image's camera present, at least one image.
    fn check(&self, images_path: &Path) -> Result<()> {
        if self.images.is_empty() {
            return Err(format_err(images_path, "registers no image"));
        }
        let mut cam_ids: Vec<u32> = self.cameras.iter().map(|c| c.id).collect();
        cam_ids.sort_unstable();
        if let Some(w) = cam_ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format_err(
                images_path,
                format!("camera id {} appears twice in cameras", w[0]),
            ));
        }
        let mut names: Vec<&str> = self.images.iter().map(|i| i.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(format_err(
                images_path,
                format!("image name {:?} appears twice", w[0]),
            ));
        }
        for im in &self.images {
            if cam_ids.binary_search(&im.camera_id).is_err() {
                return Err(format_err(
                    images_path,
                    format!(
                        "image {} ({}) refers to camera {}, which cameras does not have",
                        im.id, im.name, im.camera_id
                    ),
                ));
            }
        }
        Ok(())
    }

    /// A model of the given cameras (clipgrasp convention), one COLMAP camera per distinct
    /// intrinsics (PINHOLE, or OPENCV with distortion), images named as given, no points.
    pub fn from_cameras(frames: &[(String, Camera)]) -> ColmapModel {
        let mut cameras: Vec<ColmapCamera> = Vec::new();
        let mut images = Vec::with_capacity(frames.len());
        for (i, (name, cam)) in frames.iter().enumerate() {
            let params: Vec<f64> = match cam.distortion {
                Some(d) => [cam.fx, cam.fy, cam.cx, cam.cy, d.k1, d.k2, d.p1, d.p2]
                    .iter()
                    .map(|&v| v as f64)
                    .collect(),
                None => [cam.fx, cam.fy, cam.cx, cam.cy]
                    .iter()
                    .map(|&v| v as f64)
                    .collect(),
            };
            let model = if cam.distortion.is_some() {
                "OPENCV"
            } else {
                "PINHOLE"
            };
            let found = cameras.iter().find(|c| {
                c.model == model
                    && c.params == params
                    && (c.width, c.height) == (cam.width as u64, cam.height as u64)
            });
            let camera_id = match found {
                Some(c) => c.id,
                None => {
                    let id = cameras.len() as u32 + 1;
                    cameras.push(ColmapCamera {
                        id,
                        model: model.into(),
                        width: cam.width as u64,
                        height: cam.height as u64,
                        params,
                    });
                    id
                }
            };
            let m = cam.world_from_camera.as_dmat4();
            let world_from_camera_gl = DMat3::from_mat4(m);
            let centre = m.w_axis.truncate();
            let cv_from_gl = DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0));
            let camera_from_world = (world_from_camera_gl * cv_from_gl).transpose();
            let q = DQuat::from_mat3(&camera_from_world).normalize();
            let t = -(DMat3::from_quat(q) * centre);
            images.push(ColmapImage {
                id: i as u32 + 1,
                qvec: [q.w, q.x, q.y, q.z],
                tvec: t.to_array(),
                camera_id,
                name: name.clone(),
            });
        }
        ColmapModel {
            cameras,
            images,
            points: Vec::new(),
        }
    }

    /// Writes `cameras.txt`, `images.txt` (no 2D points) and, when there are points,
    /// `points3D.txt` (empty tracks) into `dir`.
    pub fn write_text(&self, dir: &Path) -> Result<()> {
        create_dir(dir)?;
        let mut s = String::from("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
        for c in &self.cameras {
            s.push_str(&format!("{} {} {} {}", c.id, c.model, c.width, c.height));
            for p in &c.params {
                s.push_str(&format!(" {p:?}"));
            }
            s.push('\n');
        }
        write_file(&dir.join("cameras.txt"), s.as_bytes())?;
        let mut s = String::from("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
        for im in &self.images {
            let [qw, qx, qy, qz] = im.qvec;
            let [tx, ty, tz] = im.tvec;
            s.push_str(&format!(
                "{} {qw:?} {qx:?} {qy:?} {qz:?} {tx:?} {ty:?} {tz:?} {} {}\n\n",
                im.id, im.camera_id, im.name
            ));
        }
        write_file(&dir.join("images.txt"), s.as_bytes())?;
        if !self.points.is_empty() {
            let mut s = String::from("# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
            for p in &self.points {
                let [x, y, z] = p.xyz;
                let [r, g, b] = p.rgb;
                s.push_str(&format!(
                    "{} {x:?} {y:?} {z:?} {r} {g} {b} {:?}\n",
                    p.id, p.error
                ));
            }
            write_file(&dir.join("points3D.txt"), s.as_bytes())?;
        }
        Ok(())
    }

    /// Writes `cameras.bin`, `images.bin` (no 2D points) and, when there are points,
    /// `points3D.bin` (empty tracks) into `dir`.
    pub fn write_binary(&self, dir: &Path) -> Result<()> {
        create_dir(dir)?;
        let mut b: Vec<u8> = Vec::new();
        b.extend((self.cameras.len() as u64).to_le_bytes());
        for c in &self.cameras {
            let id = model_by_name(&c.model).map_or(-1, |m| m.0);
            b.extend((c.id as i32).to_le_bytes());
            b.extend(id.to_le_bytes());
            b.extend(c.width.to_le_bytes());
            b.extend(c.height.to_le_bytes());
            for p in &c.params {
                b.extend(p.to_le_bytes());
            }
        }
        write_file(&dir.join("cameras.bin"), &b)?;
        let mut b: Vec<u8> = Vec::new();
        b.extend((self.images.len() as u64).to_le_bytes());
        for im in &self.images {
            b.extend((im.id as i32).to_le_bytes());
            for v in im.qvec.iter().chain(&im.tvec) {
                b.extend(v.to_le_bytes());
            }
            b.extend((im.camera_id as i32).to_le_bytes());
            b.extend(im.name.as_bytes());
            b.push(0);
            b.extend(0u64.to_le_bytes());
        }
        write_file(&dir.join("images.bin"), &b)?;
        if !self.points.is_empty() {
            let mut b: Vec<u8> = Vec::new();
            b.extend((self.points.len() as u64).to_le_bytes());
            for p in &self.points {
                b.extend(p.id.to_le_bytes());
                for v in p.xyz {
                    b.extend(v.to_le_bytes());
                }
                b.extend(p.rgb);
                b.extend(p.error.to_le_bytes());
                b.extend(0u64.to_le_bytes());
            }
            write_file(&dir.join("points3D.bin"), &b)?;
        }
        Ok(())
    }
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|cause| DataError::Io {
        path: dir.to_path_buf(),
        cause,
    })
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(clipgrasp_core::write_atomic(path, bytes)?)
}

// ---------------------------------------------------------------------------------------------
// Text format.

/// Non-empty, non-comment lines with their 1-based line numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

fn parse_num<T: std::str::FromStr>(path: &Path, line: usize, what: &str, s: &str) -> Result<T> {
    s.parse::<T>()
        .map_err(|_| format_err(path, format!("line {line}: {what} {s:?} is not a number")))
}

fn parse_cameras_txt(path: &Path, text: &str) -> Result<Vec<ColmapCamera>> {
    let mut out = Vec::new();
    for (line, l) in data_lines(text) {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 4 {
            return Err(format_err(
                path,
                format!("line {line}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got {l:?}"),
            ));
        }
        let model = f[1].to_string();
        let Some((_, _, n)) = model_by_name(&model) else {
            return Err(format_err(
                path,
                format!("line {line}: camera model {model:?} is not a COLMAP model"),
            ));
        };
        if f.len() != 4 + n {
            return Err(format_err(
                path,
                format!(
                    "line {line}: the {model} model has {n} parameters, the line has {}",
                    f.len() - 4
                ),
            ));
        }
        out.push(ColmapCamera {
            id: parse_num(path, line, "CAMERA_ID", f[0])?,
            model,
            width: parse_num(path, line, "WIDTH", f[2])?,
            height: parse_num(path, line, "HEIGHT", f[3])?,
            params: f[4..]
                .iter()
                .map(|s| parse_num(path, line, "parameter", s))
                .collect::<Result<_>>()?,
        });
    }
    Ok(out)
}

fn parse_images_txt(path: &Path, text: &str) -> Result<Vec<ColmapImage>> {
    // Two lines per image: the pose line, then the 2D points (possibly empty). As COLMAP's own
    // reader: comments and blank lines are skipped before a pose line; the line after it is
    // the points line whatever it holds.
    let mut out = Vec::new();
    let mut lines = text.lines().enumerate();
    while let Some((i, l)) = lines.next() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let line = i + 1;
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 10 {
            return Err(format_err(
                path,
                format!(
                    "line {line}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {l:?}"
                ),
            ));
        }
        let mut v = [0.0f64; 7];
        for (k, s) in f[1..8].iter().enumerate() {
            v[k] = parse_num(path, line, "pose value", s)?;
        }
        out.push(ColmapImage {
            id: parse_num(path, line, "IMAGE_ID", f[0])?,
            qvec: [v[0], v[1], v[2], v[3]],
            tvec: [v[4], v[5], v[6]],
            camera_id: parse_num(path, line, "CAMERA_ID", f[8])?,
            // A name may contain spaces: everything after CAMERA_ID.
            name: f[9..].join(" "),
        });
        lines.next();
    }
    Ok(out)
}

fn parse_points_txt(path: &Path, text: &str) -> Result<Vec<ColmapPoint>> {
    let mut out = Vec::new();
    for (line, l) in data_lines(text) {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 8 {
            return Err(format_err(
                path,
                format!("line {line}: expected POINT3D_ID X Y Z R G B ERROR TRACK[], got {l:?}"),
            ));
        }
        out.push(ColmapPoint {
            id: parse_num(path, line, "POINT3D_ID", f[0])?,
            xyz: [
                parse_num(path, line, "X", f[1])?,
                parse_num(path, line, "Y", f[2])?,
                parse_num(path, line, "Z", f[3])?,
            ],
            rgb: [
                parse_num(path, line, "R", f[4])?,
                parse_num(path, line, "G", f[5])?,
                parse_num(path, line, "B", f[6])?,
            ],
            error: parse_num(path, line, "ERROR", f[7])?,
        });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Binary format (little endian).

struct Reader<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(path: &'a Path, bytes: &'a [u8]) -> Self {
        Reader { path, bytes, at: 0 }
    }

    fn take(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        match end {
            Some(e) => {
                let s = &self.bytes[self.at..e];
                self.at = e;
                Ok(s)
            }
            None => Err(format_err(
                self.path,
                format!(
                    "truncated: {} bytes, ends at byte {} while reading {}",
                    self.bytes.len(),
                    self.at,
                    what()
                ),
            )),
        }
    }

    fn arr<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[u8; N]> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u64(&mut self, what: &dyn Fn() -> String) -> Result<u64> {
        Ok(u64::from_le_bytes(self.arr(what)?))
    }

    fn i32(&mut self, what: &dyn Fn() -> String) -> Result<i32> {
        Ok(i32::from_le_bytes(self.arr(what)?))
    }

    fn f64(&mut self, what: &dyn Fn() -> String) -> Result<f64> {
        Ok(f64::from_le_bytes(self.arr(what)?))
    }

    /// A count of records each at least `min_size` bytes long, checked against what is left
    /// (a corrupt count must not allocate terabytes).
    fn count(&mut self, min_size: usize, what: &str) -> Result<usize> {
        let n = self.u64(&|| format!("the number of {what}"))?;
        let left = (self.bytes.len() - self.at) as u64;
        if n.saturating_mul(min_size as u64) > left {
            return Err(format_err(
                self.path,
                format!(
                    "says it holds {n} {what} but only {left} bytes follow (truncated or not a COLMAP file)"
                ),
            ));
        }
        Ok(n as usize)
    }

    fn id(&mut self, what: &dyn Fn() -> String) -> Result<u32> {
        let v = self.i32(what)?;
        u32::try_from(v).map_err(|_| format_err(self.path, format!("{} is {v}", what())))
    }

    fn finish(&self) -> Result<()> {
        if self.at != self.bytes.len() {
            return Err(format_err(
                self.path,
                format!(
                    "{} bytes of trailing data after byte {}",
                    self.bytes.len() - self.at,
                    self.at
                ),
            ));
        }
        Ok(())
    }
}

fn parse_cameras_bin(path: &Path, bytes: &[u8]) -> Result<Vec<ColmapCamera>> {
    let mut r = Reader::new(path, bytes);
    let n = r.count(24, "cameras")?;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let what = || format!("camera {k}");
        let id = r.id(&|| format!("camera {k}'s id"))?;
        let model_id = r.i32(&what)?;
        let Some((_, name, np)) = model_by_id(model_id) else {
            return Err(format_err(
                path,
                format!("camera {id}: model id {model_id} is not a COLMAP camera model"),
            ));
        };
        let width = r.u64(&what)?;
        let height = r.u64(&what)?;
        let mut params = Vec::with_capacity(np);
        for _ in 0..np {
            params.push(r.f64(&what)?);
        }
        out.push(ColmapCamera {
            id,
            model: name.into(),
            width,
            height,
            params,
        });
    }
    r.finish()?;
    Ok(out)
}

fn parse_images_bin(path: &Path, bytes: &[u8]) -> Result<Vec<ColmapImage>> {
    let mut r = Reader::new(path, bytes);
    let n = r.count(73, "images")?;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let what = || format!("image {k}");
        let id = r.id(&|| format!("image {k}'s id"))?;
        let mut v = [0.0f64; 7];
        for x in v.iter_mut() {
            *x = r.f64(&what)?;
        }
        let camera_id = r.id(&|| format!("image {k}'s camera id"))?;
        let rest = &bytes[r.at..];
        let Some(len) = rest.iter().position(|&b| b == 0) else {
            return Err(format_err(
                path,
                format!("image {id}: its name has no terminating NUL (truncated)"),
            ));
        };
        let name = std::str::from_utf8(&rest[..len])
            .map_err(|_| format_err(path, format!("image {id}: its name is not UTF-8")))?
            .to_string();
        r.at += len + 1;
        let np = r.count(24, "2D points")?;
        r.take(np * 24, &what)?;
        out.push(ColmapImage {
            id,
            qvec: [v[0], v[1], v[2], v[3]],
            tvec: [v[4], v[5], v[6]],
            camera_id,
            name,
        });
    }
    r.finish()?;
    Ok(out)
}

fn parse_points_bin(path: &Path, bytes: &[u8]) -> Result<Vec<ColmapPoint>> {
    let mut r = Reader::new(path, bytes);
    let n = r.count(51, "points")?;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let what = || format!("point {k}");
        let id = r.u64(&what)?;
        let xyz = [r.f64(&what)?, r.f64(&what)?, r.f64(&what)?];
        let rgb = r.arr::<3>(&what)?;
        let error = r.f64(&what)?;
        let track = r.count(8, "track entries")?;
        r.take(track * 8, &what)?;
        out.push(ColmapPoint {
            id,
            xyz,
            rgb,
            error,
        });
    }
    r.finish()?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Import.

/// How [`import_colmap`] places the scene (serde defaults; written next to the import).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColmapImportConfig {
    /// Re-centre the scene at the point nearest to every optical axis, turn the mean camera
    /// up to +Z (and, with `canonical_yaw`, the 3D points' major horizontal axis to +X) and
    /// scale to `camera_distance` (as NeRF pipelines normalise). `false` keeps the model's
    /// frame (only `metres_per_unit` is applied).
    pub normalize: bool,
    /// Mean camera distance to the scene centre after normalising (NeRF-Synthetic: ~4).
    pub camera_distance: f64,
    /// Half size of the scene box as a fraction of the mean camera distance, used when the
    /// model has too few 3D points to bound the scene (NeRF-Synthetic: 1.5 / 4).
    pub aabb_fraction: f64,
    /// Margin added on each side of the 3D points' 2-98 % range for the scene box, as a
    /// fraction of the range's size per axis. Generous because the box is a bound, not a fit:
    /// a sparse cloud misses thin and textureless parts (and the trimming cuts real
    /// extremities), and the coarse stage of training finds the occupied region inside the
    /// box itself; a tight box (0.1) cost about 1 dB on the lego views (`docs/BENCHMARKS.md`).
    pub aabb_points_margin: f64,
    /// Metres per unit of the COLMAP model, when known (a measured distance divided by the
    /// same distance in the model): `world_from_nerf` is then in metres.
    pub metres_per_unit: f64,
    /// Every n-th image (in name order, starting with the first) also goes to
    /// `transforms_test.json`, the others to `transforms_train.json`; 0: no split.
    pub test_every: usize,
    /// Skip images missing from the image folder (each named in the report) instead of
    /// failing.
    pub skip_missing: bool,
    /// When normalising, also fix the turn about +Z from the 3D points: the major principal
    /// axis of their horizontal spread goes along +X (see [`ColmapImport::canonical_yaw_deg`];
    /// needs at least 100 points after trimming the outer 2 % of heights at each end and
    /// the outer 4 % of horizontal distances, and a minor / major eigenvalue below 0.9, else
    /// skipped). `false` leaves the turn that aligning the up gives (arbitrary, as
    /// the model's frame is).
    pub canonical_yaw: bool,
}

impl Default for ColmapImportConfig {
    fn default() -> Self {
        Self {
            normalize: true,
            camera_distance: 4.0,
            aabb_fraction: 0.375,
            aabb_points_margin: 0.5,
            metres_per_unit: 1.0,
            test_every: 0,
            skip_missing: false,
            canonical_yaw: true,
        }
    }
}

/// A similarity `x -> scale * rotation * x + translation` in the JSON form of a calibration's
/// `world_from_nerf` (`clipgrasp_grasp::SimilarityJson`, parts form).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimilarityParts {
    pub scale: f64,
    pub rotation_xyzw: [f64; 4],
    pub translation: [f64; 3],
}

impl SimilarityParts {
    /// Applies the similarity to a point.
    pub fn point(&self, p: DVec3) -> DVec3 {
        let [x, y, z, w] = self.rotation_xyzw;
        self.scale * (DQuat::from_xyzw(x, y, z, w) * p) + DVec3::from(self.translation)
    }
}

/// One imported frame.
#[derive(Clone, Debug)]
pub struct ImportedFrame {
    /// The image's name in the model.
    pub name: String,
    /// The image file.
    pub image_path: PathBuf,
    /// The camera in the run's (`nerf`) frame.
    pub camera: Camera,
}

/// Where the scene centre came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentreSource {
    /// The point nearest to every optical axis (cameras looking at a common centre).
    OpticalAxes,
    /// The median of the 3D points (cameras that do not converge, such as a forward sweep).
    Points,
    /// The mean camera centre (no points, no convergence).
    CameraCentres,
    /// Not normalised.
    None,
}

/// A COLMAP model as posed cameras in the run's frame.
#[derive(Clone, Debug)]
pub struct ColmapImport {
    /// Frames in image-name order.
    pub frames: Vec<ImportedFrame>,
    /// Images of the model left out, with the reason.
    pub skipped: Vec<(String, String)>,
    /// Maps the run's frame to the model's frame times `metres_per_unit`.
    pub world_from_nerf: SimilarityParts,
    /// The region the fields should model, in the run's frame.
    pub scene_aabb: Aabb,
    /// How the centre was found.
    pub centre: CentreSource,
    /// Fraction of cameras whose (OpenGL) +Y agrees with the chosen up within 60 degrees.
    pub up_agreement: f64,
    /// Number of 3D points the scene box was computed from (0: from the cameras).
    pub box_points: usize,
    /// The turn about +Z (degrees, after turning the mean camera up to +Z) that put the major
    /// principal axis of the 3D points' horizontal spread along +X; `None` when the turn was
    /// left as the up alignment gives it (too few points, no clear major axis, not
    /// normalised or `canonical_yaw = false`; `yaw_note` says which).
    pub canonical_yaw_deg: Option<f64>,
    /// How the turn about +Z was chosen, in words.
    pub yaw_note: String,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// The 3D points a canonical yaw needs at least (after trimming, see `yaw_points`).
const YAW_MIN_POINTS: usize = 100;
/// Horizontal spreads closer than this (minor / major eigenvalue) have no clear major axis:
/// the yaw is left alone.
const YAW_MAX_EIGEN_RATIO: f64 = 0.9;

/// The points (turned up -> +Z, relative to the scene centre) the yaw is computed from:
/// heights within their 2-98 % range and horizontal distances from the centre's vertical up
/// to their 96th percentile. Unlike the scene box's per-axis range this trimming does not
/// depend on the turn about +Z the points arrive with, so neither does the yaw.
fn yaw_points(pts: &[DVec3]) -> Vec<DVec3> {
    if pts.is_empty() {
        return Vec::new();
    }
    let mut z: Vec<f64> = pts.iter().map(|p| p.z).collect();
    z.sort_by(f64::total_cmp);
    let (z0, z1) = (percentile(&z, 0.02), percentile(&z, 0.98));
    let mut r: Vec<f64> = pts.iter().map(|p| p.truncate().length()).collect();
    r.sort_by(f64::total_cmp);
    let r1 = percentile(&r, 0.96);
    pts.iter()
        .copied()
        .filter(|p| p.z >= z0 && p.z <= z1 && p.truncate().length() <= r1)
        .collect()
}

/// The turn about +Z (radians) that puts the major principal axis of the horizontal (x, y)
/// spread of `points` (already turned up -> +Z, relative to the scene centre; trimmed by
/// `yaw_points`) along +X, with a note saying how it was chosen; `Err(note)` when there are
/// fewer than [`YAW_MIN_POINTS`] points or the two horizontal eigenvalues are within
/// [`YAW_MAX_EIGEN_RATIO`] of each other. The axis's sign: the points' third moment along +X
/// is positive (the longer tail towards +X); when the set is nearly symmetric (|skewness| <
/// 0.05), the mean camera centre (`cameras`, same frame) lies towards +X; when that is at the
/// centre too, the axis as computed.
fn canonical_yaw(
    points: &[DVec3],
    cameras: &[DVec3],
) -> std::result::Result<(f64, String), String> {
    let pts = yaw_points(points);
    if pts.len() < YAW_MIN_POINTS {
        return Err(format!(
            "{} 3D points after trimming ({YAW_MIN_POINTS} needed): the turn about +Z left as the up alignment gives it",
            pts.len()
        ));
    }
    let n = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p.x).sum::<f64>() / n,
        pts.iter().map(|p| p.y).sum::<f64>() / n,
    );
    let (mut cxx, mut cyy, mut cxy) = (0.0, 0.0, 0.0);
    for p in &pts {
        let (dx, dy) = (p.x - mx, p.y - my);
        cxx += dx * dx;
        cyy += dy * dy;
        cxy += dx * dy;
    }
    let (cxx, cyy, cxy) = (cxx / n, cyy / n, cxy / n);
    let half_tr = 0.5 * (cxx + cyy);
    let disc = (0.25 * (cxx - cyy).powi(2) + cxy * cxy).sqrt();
    let (major, minor) = (half_tr + disc, half_tr - disc);
    let ratio = if major > 0.0 { minor / major } else { 1.0 };
    if !(major > 0.0 && ratio < YAW_MAX_EIGEN_RATIO) {
        return Err(format!(
            "{} 3D points spread about evenly horizontally (minor / major eigenvalue {ratio:.3} >= {YAW_MAX_EIGEN_RATIO}): the turn about +Z left as the up alignment gives it",
            pts.len()
        ));
    }
    let mut theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let axis = DVec3::new(theta.cos(), theta.sin(), 0.0);
    let m3 = pts
        .iter()
        .map(|p| ((p.x - mx) * axis.x + (p.y - my) * axis.y).powi(3))
        .sum::<f64>()
        / n;
    let skew = m3 / major.powf(1.5);
    let nc = cameras.len().max(1) as f64;
    let cam = cameras.iter().map(|c| c.dot(axis)).sum::<f64>() / nc;
    let cam_dist = cameras.iter().map(|c| c.length()).sum::<f64>() / nc;
    let (flip, by) = if skew.abs() >= 0.05 {
        (
            skew < 0.0,
            format!("third moment (skewness {:.3})", skew.abs()),
        )
    } else if cam.abs() > 1e-6 * cam_dist {
        (
            cam < 0.0,
            format!("mean camera centre (skewness {:.3} too small)", skew.abs()),
        )
    } else {
        (
            false,
            "as computed (symmetric points, centred cameras)".to_string(),
        )
    };
    if flip {
        theta += std::f64::consts::PI;
    }
    // Turn by -theta so that the axis lands on +X; in (-180, 180] degrees.
    let mut yaw = -theta;
    if yaw <= -std::f64::consts::PI {
        yaw += std::f64::consts::TAU;
    } else if yaw > std::f64::consts::PI {
        yaw -= std::f64::consts::TAU;
    }
    Ok((
        yaw,
        format!(
            "major horizontal axis of {} 3D points along +X (minor / major eigenvalue {ratio:.3}; sign from the {by}); turned {:.2} degrees about +Z",
            pts.len(),
            yaw.to_degrees()
        ),
    ))
}

/// The point nearest to every optical axis (`(centre, unit direction)` per camera) by least
/// squares, `sum (I - d d^T) (p - c) = 0`, when the axes converge (well conditioned) and the
/// point lies in front of at least 3/4 of the cameras.
fn focus_from_axes(axes: impl Iterator<Item = (DVec3, DVec3)> + Clone) -> Option<DVec3> {
    let mut a = DMat3::ZERO;
    let mut b = DVec3::ZERO;
    let mut n = 0usize;
    for (c, d) in axes.clone() {
        let m = DMat3::IDENTITY - DMat3::from_cols(d * d.x, d * d.y, d * d.z);
        a += m;
        b += m * c;
        n += 1;
    }
    let tr = (a.x_axis.x + a.y_axis.y + a.z_axis.z) / 3.0;
    if n < 2 || a.determinant() <= 1e-3 * tr * tr * tr {
        return None;
    }
    let f = a.inverse() * b;
    let ahead = axes.filter(|(c, d)| (f - *c).dot(*d) > 0.0).count();
    (f.is_finite() && ahead as f64 >= 0.75 * n as f64).then_some(f)
}

/// The point the cameras look at: nearest to every optical axis (see `focus_from_axes`), or
/// `None` when the axes do not converge in front of the cameras.
pub fn optical_axes_focus(cameras: &[&Camera]) -> Option<Vec3> {
    let axes = cameras.iter().map(|c| {
        let m = c.world_from_camera.as_dmat4();
        (m.w_axis.truncate(), -m.z_axis.truncate().normalize())
    });
    focus_from_axes(axes).map(|f| f.as_vec3())
}

/// Imports a model: intrinsics and poses of every registered image whose file is in
/// `images`, checked against the image headers, in the run's frame (see
/// [`ColmapImportConfig`]).
pub fn import_colmap(
    model: &ColmapModel,
    model_dir: &Path,
    images: &Path,
    cfg: &ColmapImportConfig,
) -> Result<ColmapImport> {
    let cfg_err = |m: String| format_err(model_dir, m);
    if !(cfg.camera_distance.is_finite() && cfg.camera_distance > 0.0) {
        return Err(cfg_err(format!(
            "camera_distance {} must be positive",
            cfg.camera_distance
        )));
    }
    if !(cfg.metres_per_unit.is_finite() && cfg.metres_per_unit > 0.0) {
        return Err(cfg_err(format!(
            "metres_per_unit {} must be positive",
            cfg.metres_per_unit
        )));
    }
    if !(cfg.aabb_fraction.is_finite() && cfg.aabb_fraction > 0.0) {
        return Err(cfg_err(format!(
            "aabb_fraction {} must be positive",
            cfg.aabb_fraction
        )));
    }
    if !(cfg.aabb_points_margin.is_finite() && cfg.aabb_points_margin >= 0.0) {
        return Err(cfg_err(format!(
            "aabb_points_margin {} must be zero or positive",
            cfg.aabb_points_margin
        )));
    }
    if !images.is_dir() {
        return Err(format_err(
            images,
            "is not a folder (the images of the model)",
        ));
    }
    let mut ordered: Vec<&ColmapImage> = model.images.iter().collect();
    ordered.sort_by(|a, b| a.name.cmp(&b.name));

    struct Posed<'m> {
        image: &'m ColmapImage,
        path: PathBuf,
        intr: Intrinsics,
        width: u32,
        height: u32,
        rot: DMat3,
        centre: DVec3,
    }
    let mut posed = Vec::with_capacity(ordered.len());
    let mut skipped = Vec::new();
    let mut missing = Vec::new();
    for im in ordered {
        let cam = model
            .cameras
            .iter()
            .find(|c| c.id == im.camera_id)
            .ok_or_else(|| {
                cfg_err(format!(
                    "image {} refers to camera {}, which the model does not have",
                    im.name, im.camera_id
                ))
            })?;
        let intr = cam.intrinsics().map_err(&cfg_err)?;
        let (rot, centre) = im.world_from_camera_gl().map_err(&cfg_err)?;
        let path = images.join(&im.name);
        if !path.is_file() {
            missing.push(path);
            skipped.push((im.name.clone(), "the image file is missing".to_string()));
            continue;
        }
        let (w, h) =
            image::image_dimensions(&path).map_err(|e| crate::image_io::image_error(&path, e))?;
        if (w as u64, h as u64) != (cam.width, cam.height) {
            return Err(DataError::SizeMismatch {
                path,
                got_w: w,
                got_h: h,
                want_w: cam.width as u32,
                want_h: cam.height as u32,
            });
        }
        posed.push(Posed {
            image: im,
            path,
            intr,
            width: w,
            height: h,
            rot,
            centre,
        });
    }
    if !missing.is_empty() && !cfg.skip_missing {
        return Err(format_err(
            images,
            format!(
                "{} of {} images of the model are missing, the first {} (pass --skip-missing to import the others)",
                missing.len(),
                model.images.len(),
                missing[0].display()
            ),
        ));
    }
    if posed.is_empty() {
        return Err(format_err(images, "holds none of the model's images"));
    }

    // Normalisation: nerf_from_model(x) = s * R * (x - centre).
    let n = posed.len() as f64;
    let mean_up = posed.iter().map(|p| p.rot * DVec3::Y).sum::<DVec3>() / n;
    let points: Vec<DVec3> = model.points.iter().map(|p| DVec3::from(p.xyz)).collect();
    let (rot, centre, scale, centre_source) = if cfg.normalize {
        let up = mean_up.try_normalize().unwrap_or(DVec3::Z);
        let rot = DQuat::from_rotation_arc(up, DVec3::Z);
        let focus = focus_from_axes(posed.iter().map(|p| (p.centre, -(p.rot * DVec3::Z))));
        let (centre, source) = match focus {
            Some(f) => (f, CentreSource::OpticalAxes),
            None if points.len() >= 10 => {
                let median = |k: usize| {
                    let mut v: Vec<f64> = points.iter().map(|p| p[k]).collect();
                    v.sort_by(f64::total_cmp);
                    percentile(&v, 0.5)
                };
                (
                    DVec3::new(median(0), median(1), median(2)),
                    CentreSource::Points,
                )
            }
            None => (
                posed.iter().map(|p| p.centre).sum::<DVec3>() / n,
                CentreSource::CameraCentres,
            ),
        };
        let mean_dist = posed
            .iter()
            .map(|p| (p.centre - centre).length())
            .sum::<f64>()
            / n;
        if !(mean_dist > 1e-9 && mean_dist.is_finite()) {
            return Err(cfg_err(format!(
                "every camera sits at the scene centre {centre:?}: the poses cannot be normalised (pass normalize = false)"
            )));
        }
        (rot, centre, cfg.camera_distance / mean_dist, source)
    } else {
        (DQuat::IDENTITY, DVec3::ZERO, 1.0, CentreSource::None)
    };
    // The turn about +Z: from the points' horizontal principal axes when they have one.
    let (rot, canonical_yaw_deg, yaw_note) = if !cfg.normalize {
        (rot, None, "not normalised: the model's frame".to_string())
    } else if !cfg.canonical_yaw {
        (
            rot,
            None,
            "canonical_yaw = false: the turn about +Z left as the up alignment gives it"
                .to_string(),
        )
    } else {
        let up_m = DMat3::from_quat(rot);
        let upright: Vec<DVec3> = points.iter().map(|&p| up_m * (p - centre)).collect();
        let cams: Vec<DVec3> = posed.iter().map(|p| up_m * (p.centre - centre)).collect();
        match canonical_yaw(&upright, &cams) {
            Ok((yaw, note)) => (
                DQuat::from_rotation_z(yaw) * rot,
                Some(yaw.to_degrees()),
                note,
            ),
            Err(note) => (rot, None, note),
        }
    };
    let rot_m = DMat3::from_quat(rot);
    let to_nerf = |x: DVec3| scale * (rot_m * (x - centre));
    let up_agreement = posed
        .iter()
        .filter(|p| (rot_m * (p.rot * DVec3::Y)).dot(DVec3::Z) > 0.5)
        .count() as f64
        / n;

    let frames: Vec<ImportedFrame> = posed
        .iter()
        .map(|p| {
            let r = rot_m * p.rot;
            let o = to_nerf(p.centre);
            let world_from_camera = Mat4::from_cols(
                r.x_axis.as_vec3().extend(0.0),
                r.y_axis.as_vec3().extend(0.0),
                r.z_axis.as_vec3().extend(0.0),
                o.as_vec3().extend(1.0),
            );
            let d = p.intr.distortion;
            ImportedFrame {
                name: p.image.name.clone(),
                image_path: p.path.clone(),
                camera: Camera {
                    width: p.width,
                    height: p.height,
                    fx: p.intr.fx as f32,
                    fy: p.intr.fy as f32,
                    cx: p.intr.cx as f32,
                    cy: p.intr.cy as f32,
                    distortion: (!d.is_identity()).then_some(d),
                    world_from_camera,
                },
            }
        })
        .collect();

    // Scene box: the 2-98 % range of the 3D points (in the final frame, after the yaw) plus
    // `aabb_points_margin` of it on each side, within the camera distance;
    // else a cube around the centre.
    let mean_dist_nerf = frames
        .iter()
        .map(|f| (f.camera.origin().as_dvec3() - to_nerf(centre)).length())
        .sum::<f64>()
        / n;
    let cube_half = cfg.aabb_fraction * mean_dist_nerf;
    let centre_nerf = to_nerf(centre);
    let cube = Aabb::new(
        (centre_nerf - DVec3::splat(cube_half)).as_vec3(),
        (centre_nerf + DVec3::splat(cube_half)).as_vec3(),
    );
    let mut box_points = 0;
    let scene_aabb = if points.len() >= 20 {
        let pts: Vec<DVec3> = points.iter().map(|&p| to_nerf(p)).collect();
        let range = |k: usize| {
            let mut v: Vec<f64> = pts.iter().map(|p| p[k]).collect();
            v.sort_by(f64::total_cmp);
            (percentile(&v, 0.02), percentile(&v, 0.98))
        };
        let (r0, r1, r2) = (range(0), range(1), range(2));
        let lo = DVec3::new(r0.0, r1.0, r2.0);
        let hi = DVec3::new(r0.1, r1.1, r2.1);
        let margin = (hi - lo) * cfg.aabb_points_margin;
        let limit = DVec3::splat(mean_dist_nerf);
        let lo = (lo - margin).max(centre_nerf - limit);
        let hi = (hi + margin).min(centre_nerf + limit);
        let b = Aabb::new(lo.as_vec3(), hi.as_vec3());
        if b.min.cmplt(b.max).all() && (b.size().min_element() as f64) > 1e-3 * mean_dist_nerf {
            box_points = pts.len();
            b
        } else {
            cube
        }
    } else {
        cube
    };

    // world_from_nerf = metres * model_from_nerf; model_from_nerf(y) = R^T y / s + centre.
    let inv = rot.conjugate();
    let m = cfg.metres_per_unit;
    let t = m * centre;
    Ok(ColmapImport {
        frames,
        skipped,
        world_from_nerf: SimilarityParts {
            scale: m / scale,
            rotation_xyzw: [inv.x, inv.y, inv.z, inv.w],
            translation: t.to_array(),
        },
        scene_aabb,
        centre: centre_source,
        up_agreement,
        box_points,
        canonical_yaw_deg,
        yaw_note,
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_pose_hand_computed() {
        // camera_from_world = identity rotation, t = (0, 0, 5): the centre is (0, 0, -5) and
        // the OpenCV camera looks down +z, so the OpenGL camera's -Z is world +z, +Y world -y.
        let im = ColmapImage {
            id: 1,
            qvec: [1.0, 0.0, 0.0, 0.0],
            tvec: [0.0, 0.0, 5.0],
            camera_id: 1,
            name: "a.png".into(),
        };
        let (r, c) = im.world_from_camera_gl().expect("should work");
        assert!((c - DVec3::new(0.0, 0.0, -5.0)).length() < 1e-12);
        assert!((-(r * DVec3::Z) - DVec3::Z).length() < 1e-12);
        assert!((r * DVec3::Y + DVec3::Y).length() < 1e-12);
        assert!((r * DVec3::X - DVec3::X).length() < 1e-12);
    }

    #[test]
    fn intrinsics_of_each_model() {
        let cam = |model: &str, params: Vec<f64>| ColmapCamera {
            id: 7,
            model: model.into(),
            width: 64,
            height: 48,
            params,
        };
        let i = cam("SIMPLE_PINHOLE", vec![50.0, 32.0, 24.0])
            .intrinsics()
            .expect("should work");
        assert_eq!((i.fx, i.fy, i.cx, i.cy), (50.0, 50.0, 32.0, 24.0));
        let i = cam("SIMPLE_RADIAL", vec![50.0, 32.0, 24.0, 0.1])
            .intrinsics()
            .expect("should work");
        assert_eq!(i.distortion.k1, 0.1);
        let i = cam("RADIAL", vec![50.0, 32.0, 24.0, 0.1, -0.02])
            .intrinsics()
            .expect("should work");
        assert_eq!((i.distortion.k1, i.distortion.k2), (0.1, -0.02));
        let i = cam(
            "OPENCV",
            vec![50.0, 51.0, 32.0, 24.0, 0.1, 0.2, 0.003, 0.004],
        )
        .intrinsics()
        .expect("should work");
        assert_eq!(
            (i.fy, i.distortion.p1, i.distortion.p2),
            (51.0, 0.003, 0.004)
        );
        let e = cam("FULL_OPENCV", vec![1.0; 12])
            .intrinsics()
            .expect_err("should fail");
        assert!(
            e.contains("FULL_OPENCV") && e.contains("image_undistorter"),
            "{e}"
        );
        let e = cam("PINHOLE", vec![50.0, 32.0, 24.0])
            .intrinsics()
            .expect_err("should fail");
        assert!(e.contains("3 parameters, expected 4"), "{e}");
        let e = cam("PINHOLE", vec![-50.0, 50.0, 32.0, 24.0])
            .intrinsics()
            .expect_err("should fail");
        assert!(e.contains("not positive"), "{e}");
    }

    #[test]
    fn text_images_allow_empty_points_lines_and_spaces_in_names() {
        let p = Path::new("images.txt");
        let text =
            "# comment\n1 1 0 0 0 0 0 1 3 a b.png\n\n2 1 0 0 0 1 2 3 3 c.png\n10.0 20.0 -1\n";
        let v = parse_images_txt(p, text).expect("should work");
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].name, "a b.png");
        assert_eq!(v[1].tvec, [1.0, 2.0, 3.0]);
        let e = parse_images_txt(p, "1 1 0 0 x 0 0 1 3 a.png\n").expect_err("should fail");
        assert!(e.to_string().contains("line 1: pose value \"x\""), "{e}");
    }

    #[test]
    fn binary_counts_are_checked_against_the_file() {
        let p = Path::new("cameras.bin");
        let mut b = u64::MAX.to_le_bytes().to_vec();
        b.extend([0u8; 30]);
        let e = parse_cameras_bin(p, &b)
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("only 30 bytes follow"), "{e}");
        let e = parse_cameras_bin(p, &[1, 2, 3])
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("truncated"), "{e}");
        // One camera with an unknown model id.
        let mut b = 1u64.to_le_bytes().to_vec();
        b.extend(1i32.to_le_bytes());
        b.extend(42i32.to_le_bytes());
        b.extend([0u8; 16]);
        let e = parse_cameras_bin(p, &b)
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("model id 42"), "{e}");
    }
}
