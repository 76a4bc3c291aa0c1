//! Capture from a camera on the arm, as F3RM does (Shen et al., "Distilled Feature Fields
//! Enable Few-Shot Language-Guided Manipulation", CoRL 2023): each image is posed by the
//! robot's own kinematics, `base_from_camera = FK(q(t)) * flange_from_camera`, so the dataset
//! (and every field trained on it) lives in the robot base frame and groundings and grasps
//! need no further calibration.
//!
//! This module is the transport-free core: the ROS node (`clipgrasp-ros`, `clipgrasp
//! capture`) feeds it messages, tests feed it directly. For each image it
//! 1. pairs the image stamp (plus `time_offset_s`) with the joint states around it,
//!    interpolating linearly between the two samples that bracket it, each within
//!    `max_joint_gap_s`; an image with no such pair is skipped with the reason (or waits
//!    while later joint states may still arrive), never posed from a stale state;
//! 2. skips blurred frames: sharpness = variance of the Laplacian of the grey image (values
//!    in [0, 1]), compared with the median of the frames kept so far;
//! 3. skips near-duplicates: a pose within `min_translation_m` and `min_rotation_deg` of a
//!    frame already kept;
//! 4. writes each kept image (PNG) and then `transforms.json` (nerfstudio, base frame)
//!    atomically, so a capture killed at any moment leaves a dataset of the frames so far.

use std::path::{Path, PathBuf};

pub use clipgrasp_core::Camera;
use clipgrasp_core::{write_atomic, write_json_atomic, Aabb, Distortion};
use clipgrasp_grasp::nalgebra::Isometry3;
use clipgrasp_grasp::panda::{Joints, DOF};
use clipgrasp_grasp::HandEye;
use glam::{Mat4, Vec3, Vec4};
use image::ImageEncoder;
use serde::{Deserialize, Serialize};

use crate::error::{create_dir, invalid, Result};

/// Settings of a capture (serde defaults; written to `capture.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CaptureConfig {
    /// Largest time between the image stamp and each of the two joint states it is
    /// interpolated between (s).
    pub max_joint_gap_s: f64,
    /// Added to every image stamp before pairing: the camera's latency or clock offset
    /// against the joint states (s).
    pub time_offset_s: f64,
    /// A frame whose sharpness is below this fraction of the median sharpness of the frames
    /// kept so far is skipped as blurred (0 keeps every frame).
    pub blur_ratio: f64,
    /// A frame closer than this to a kept frame (metres) and ...
    pub min_translation_m: f64,
    /// ... turned less than this from it (degrees) is a near-duplicate.
    pub min_rotation_deg: f64,
    /// Stop after this many kept frames (0: no limit).
    pub max_frames: usize,
    /// Scene box in the base frame `[[x, y, z], [x, y, z]]` (the workspace: the fields are
    /// trained inside it); default: a cube around the point nearest to every optical axis,
    /// 0.375 x the mean camera distance in half size. A wrist camera close to the table sees
    /// the table far beyond that cube: give the workspace (`clipgrasp capture --scene-box`).
    pub scene_aabb: Option<[[f32; 3]; 2]>,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        Self {
            max_joint_gap_s: 0.05,
            time_offset_s: 0.0,
            blur_ratio: 0.5,
            min_translation_m: 0.01,
            min_rotation_deg: 2.0,
            max_frames: 0,
            scene_aabb: None,
        }
    }
}

/// One joint state (the Panda's seven arm joints, radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointSample {
    /// Time stamp (s).
    pub stamp_s: f64,
    pub positions: Joints,
}

/// An 8-bit RGB image with its stamp and intrinsics (`world_from_camera` is ignored).
#[derive(Clone, Debug)]
pub struct CameraImage {
    /// Time stamp (s).
    pub stamp_s: f64,
    /// Intrinsics at the image's resolution.
    pub camera: Camera,
    /// `width * height * 3` bytes, row-major.
    pub rgb: Vec<u8>,
}

/// What became of an offered image.
#[derive(Clone, Debug, PartialEq)]
pub enum Offer {
    /// Kept as frame `index`.
    Kept { index: usize },
    /// Joint states after the image may still come: offer it again later.
    Wait,
    /// Not kept, with the reason.
    Skipped { reason: String },
}

/// A frame that was not kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkippedFrame {
    pub stamp_s: f64,
    pub reason: String,
}

/// A kept frame.
#[derive(Clone, Debug)]
pub struct KeptFrame {
    pub stamp_s: f64,
    /// The image file, relative to the capture folder.
    pub file_path: String,
    /// Intrinsics and `base_from_camera` (as `world_from_camera`: the dataset's world is the
    /// robot base).
    pub camera: Camera,
    /// The interpolated joints the pose came from.
    pub joints: Joints,
    pub sharpness: f64,
}

/// `capture.json`: the record of a capture.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CaptureRecord {
    pub frames_kept: usize,
    pub frames_offered: usize,
    pub joint_states: usize,
    pub skipped: Vec<SkippedFrame>,
    /// First to last kept stamp (s).
    pub span_s: f64,
    pub config: CaptureConfig,
    /// `flange_from_camera` used (4x4 rows).
    pub flange_from_camera: [[f64; 4]; 4],
}

impl CaptureRecord {
    /// What the capture kept and skipped, as the lines the command line prints (`out`: the
    /// dataset folder).
    pub fn summary(&self, out: &Path) -> Vec<String> {
        let mut lines = vec![format!(
            "{} frames kept of {} images ({} skipped), {} joint states, {:.1} s of stamps -> {}",
            self.frames_kept,
            self.frames_offered,
            self.skipped.len(),
            self.joint_states,
            self.span_s,
            out.join("transforms.json").display()
        )];
        lines.extend(
            self.skip_reasons()
                .into_iter()
                .map(|(k, n)| format!("  skipped {n}: {k}")),
        );
        lines
    }

    /// The skipped frames counted by reason (its first 60 characters before a `:`), in the
    /// order the reasons first came.
    pub fn skip_reasons(&self) -> Vec<(String, usize)> {
        let mut reasons: Vec<(String, usize)> = Vec::new();
        for s in &self.skipped {
            let key: String = s
                .reason
                .split(':')
                .next()
                .unwrap_or(&s.reason)
                .chars()
                .take(60)
                .collect();
            match reasons.iter_mut().find(|(k, _)| *k == key) {
                Some((_, n)) => *n += 1,
                None => reasons.push((key, 1)),
            }
        }
        reasons
    }
}

/// The capture settings: the `CaptureConfig` JSON at `config` (or the defaults), then the
/// command line's overrides (`frames` 0 and `None` keep the file's value).
pub fn capture_config(
    config: Option<&Path>,
    time_offset_s: Option<f64>,
    max_joint_gap_s: Option<f64>,
    frames: usize,
    scene_box: Option<&[f32]>,
) -> Result<CaptureConfig> {
    let mut cfg: CaptureConfig = match config {
        Some(p) => crate::read_config(p, "CaptureConfig")?,
        None => CaptureConfig::default(),
    };
    if let Some(t) = time_offset_s {
        cfg.time_offset_s = t;
    }
    if let Some(g) = max_joint_gap_s {
        cfg.max_joint_gap_s = g;
    }
    if frames > 0 {
        cfg.max_frames = frames;
    }
    if let Some(b) = scene_box {
        let [x0, y0, z0, x1, y1, z1] = b[..] else {
            return Err(crate::error::invalid!(
                "--scene-box: expected 6 numbers X0 Y0 Z0 X1 Y1 Z1, got {}",
                b.len()
            ));
        };
        cfg.scene_aabb = Some([[x0, y0, z0], [x1, y1, z1]]);
    }
    Ok(cfg)
}

/// The capture in progress (see the module docs).
pub struct Capture {
    cfg: CaptureConfig,
    hand_eye: HandEye,
    out: PathBuf,
    /// Joint states in stamp order.
    joints: Vec<JointSample>,
    kept: Vec<KeptFrame>,
    skipped: Vec<SkippedFrame>,
    offered: usize,
}

/// Variance of the 4-neighbour Laplacian of the grey image (Rec. 601 luma in [0, 1]): high
/// for sharp images, low for blurred ones (Pech-Pacheco et al., ICPR 2000).
pub fn sharpness(width: u32, height: u32, rgb: &[u8]) -> f64 {
    let (w, h) = (width as usize, height as usize);
    if w < 3 || h < 3 || rgb.len() < w * h * 3 {
        return 0.0;
    }
    let grey: Vec<f32> = rgb
        .chunks_exact(3)
        .map(|p| (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32) / 255.0)
        .collect();
    let (mut sum, mut sum2) = (0.0f64, 0.0f64);
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let l = grey[i - 1] + grey[i + 1] + grey[i - w] + grey[i + w] - 4.0 * grey[i];
            sum += l as f64;
            sum2 += (l * l) as f64;
        }
    }
    let n = ((w - 2) * (h - 2)) as f64;
    (sum2 / n - (sum / n).powi(2)).max(0.0)
}

fn iso_to_mat4(p: &Isometry3<f64>) -> Mat4 {
    let m = p.to_homogeneous();
    let col = |c: usize| {
        Vec4::new(
            m[(0, c)] as f32,
            m[(1, c)] as f32,
            m[(2, c)] as f32,
            m[(3, c)] as f32,
        )
    };
    Mat4::from_cols(col(0), col(1), col(2), col(3))
}

fn rotation_deg(a: &Mat4, b: &Mat4) -> f64 {
    let ra = glam::Quat::from_mat4(a).as_dquat();
    let rb = glam::Quat::from_mat4(b).as_dquat();
    ra.angle_between(rb).to_degrees()
}

impl Capture {
    /// A capture into `out` (created; must not hold an earlier capture's `transforms.json`).
    pub fn new(out: &Path, hand_eye: HandEye, cfg: CaptureConfig) -> Result<Capture> {
        if !(cfg.max_joint_gap_s.is_finite() && cfg.max_joint_gap_s > 0.0) {
            return Err(invalid!(
                "max_joint_gap_s = {} must be a positive number of seconds",
                cfg.max_joint_gap_s
            ));
        }
        if !(cfg.time_offset_s.is_finite() && cfg.blur_ratio.is_finite() && cfg.blur_ratio >= 0.0) {
            return Err(invalid!(
                "time_offset_s = {} / blur_ratio = {} must be finite (blur_ratio >= 0)",
                cfg.time_offset_s,
                cfg.blur_ratio
            ));
        }
        if let Some([lo, hi]) = cfg.scene_aabb {
            if !(0..3).all(|i| lo[i].is_finite() && hi[i].is_finite() && lo[i] < hi[i]) {
                return Err(invalid!(
                    "scene box {lo:?}..{hi:?}: every min must be finite and below its max"
                ));
            }
        }
        if out.join("transforms.json").exists() {
            return Err(invalid!(
                "{}: already holds a capture (transforms.json); choose another --out",
                out.display()
            ));
        }
        create_dir(&out.join("images"))?;
        Ok(Capture {
            cfg,
            hand_eye,
            out: out.to_path_buf(),
            joints: Vec::new(),
            kept: Vec::new(),
            skipped: Vec::new(),
            offered: 0,
        })
    }

    /// Adds a joint state (any order; non-finite states are ignored and counted as skipped).
    pub fn push_joints(&mut self, s: JointSample) {
        if !s.stamp_s.is_finite() || s.positions.iter().any(|v| !v.is_finite()) {
            self.skipped.push(SkippedFrame {
                stamp_s: s.stamp_s,
                reason: "joint state with a non-finite value ignored".into(),
            });
            return;
        }
        let at = self.joints.partition_point(|j| j.stamp_s <= s.stamp_s);
        self.joints.insert(at, s);
    }

    /// The number of joint states received.
    pub fn joint_states(&self) -> usize {
        self.joints.len()
    }

    /// The frames kept so far.
    pub fn kept(&self) -> &[KeptFrame] {
        &self.kept
    }

    /// The frames skipped so far.
    pub fn skipped(&self) -> &[SkippedFrame] {
        &self.skipped
    }

    /// True once `max_frames` frames are kept.
    pub fn full(&self) -> bool {
        self.cfg.max_frames > 0 && self.kept.len() >= self.cfg.max_frames
    }

    /// The joints at time `t`, interpolated between the two joint states around it, or why
    /// not (`Err(None)`: a later state may still come).
    pub fn joints_at(&self, t: f64) -> std::result::Result<Joints, Option<String>> {
        let gap = self.cfg.max_joint_gap_s;
        let i = self.joints.partition_point(|j| j.stamp_s <= t);
        let before = i.checked_sub(1).map(|k| self.joints[k]);
        let after = self.joints.get(i).copied();
        match (before, after) {
            (Some(b), _) if b.stamp_s == t => Ok(b.positions),
            (Some(b), Some(a)) => {
                let (db, da) = (t - b.stamp_s, a.stamp_s - t);
                if db > gap || da > gap {
                    return Err(Some(format!(
                        "no joint state within {:.0} ms on both sides (the nearest are {:.0} ms before and {:.0} ms after)",
                        1e3 * gap,
                        1e3 * db,
                        1e3 * da
                    )));
                }
                let f = db / (a.stamp_s - b.stamp_s);
                let mut q = [0.0; DOF];
                for k in 0..DOF {
                    q[k] = b.positions[k] + f * (a.positions[k] - b.positions[k]);
                }
                Ok(q)
            }
            // The next state may still arrive; the caller decides how long to wait.
            (Some(_), None) => Err(None),
            (None, Some(a)) => Err(Some(format!(
                "the image is {:.0} ms older than the first joint state",
                1e3 * (a.stamp_s - t)
            ))),
            (None, None) => Err(None),
        }
    }

    /// Offers an image: kept (written), skipped with the reason, or `Wait` for later joint
    /// states. Call [`Capture::give_up`] for an image that waited too long.
    pub fn offer(&mut self, image: &CameraImage) -> Result<Offer> {
        let cam = &image.camera;
        if image.rgb.len() != cam.width as usize * cam.height as usize * 3
            || cam.width == 0
            || cam.height == 0
        {
            self.offered += 1;
            return Ok(self.skip(
                image.stamp_s,
                format!(
                    "image of {} bytes does not match its size {}x{}x3",
                    image.rgb.len(),
                    cam.width,
                    cam.height
                ),
            ));
        }
        let t = image.stamp_s + self.cfg.time_offset_s;
        let q = match self.joints_at(t) {
            Ok(q) => q,
            Err(None) => return Ok(Offer::Wait),
            Err(Some(reason)) => {
                self.offered += 1;
                return Ok(self.skip(image.stamp_s, reason));
            }
        };
        self.offered += 1;
        let s = sharpness(cam.width, cam.height, &image.rgb);
        if let Some(median) = self.median_sharpness() {
            if s < self.cfg.blur_ratio * median {
                return Ok(self.skip(
                    image.stamp_s,
                    format!(
                        "blurred: sharpness {s:.2e} < {} x the median {median:.2e}",
                        self.cfg.blur_ratio
                    ),
                ));
            }
        }
        let base_from_camera = iso_to_mat4(&self.hand_eye.base_from_camera(&q));
        let origin = base_from_camera.w_axis.truncate();
        if let Some((k, d, r)) = self
            .kept
            .iter()
            .enumerate()
            .map(|(k, f)| {
                let m = f.camera.world_from_camera;
                (
                    k,
                    (m.w_axis.truncate() - origin).length() as f64,
                    rotation_deg(&m, &base_from_camera),
                )
            })
            .find(|&(_, d, r)| d < self.cfg.min_translation_m && r < self.cfg.min_rotation_deg)
        {
            return Ok(self.skip(
                image.stamp_s,
                format!(
                    "near-duplicate of frame {k} ({:.1} mm, {r:.1} deg away)",
                    1e3 * d
                ),
            ));
        }
        let index = self.kept.len();
        let file_path = format!("images/frame_{index:05}.png");
        let png = encode_png(
            cam.width,
            cam.height,
            &image.rgb,
            &self.out.join(&file_path),
        )?;
        write_atomic(&self.out.join(&file_path), &png)?;
        let mut camera = *cam;
        camera.world_from_camera = base_from_camera;
        self.kept.push(KeptFrame {
            stamp_s: image.stamp_s,
            file_path,
            camera,
            joints: q,
            sharpness: s,
        });
        self.write_files()?;
        Ok(Offer::Kept { index })
    }

    /// Skips an image that waited for joint states that did not come.
    pub fn give_up(&mut self, image: &CameraImage, waited_s: f64) -> Offer {
        self.offered += 1;
        let last = self.joints.last().map(|j| j.stamp_s);
        let reason = match last {
            Some(l) => format!(
                "no joint state after the image within {waited_s:.1} s (the last is {:.0} ms before it)",
                1e3 * (image.stamp_s + self.cfg.time_offset_s - l)
            ),
            None => format!("no joint state at all within {waited_s:.1} s"),
        };
        self.skip(image.stamp_s, reason)
    }

    fn skip(&mut self, stamp_s: f64, reason: String) -> Offer {
        self.skipped.push(SkippedFrame {
            stamp_s,
            reason: reason.clone(),
        });
        Offer::Skipped { reason }
    }

    fn median_sharpness(&self) -> Option<f64> {
        if self.kept.is_empty() || self.cfg.blur_ratio == 0.0 {
            return None;
        }
        let mut v: Vec<f64> = self.kept.iter().map(|f| f.sharpness).collect();
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    }

    fn scene_aabb(&self) -> Aabb {
        if let Some([lo, hi]) = self.cfg.scene_aabb {
            return Aabb::new(Vec3::from(lo), Vec3::from(hi));
        }
        let cams: Vec<&Camera> = self.kept.iter().map(|f| &f.camera).collect();
        let focus = clipgrasp_data::optical_axes_focus(&cams);
        let c = focus.unwrap_or_else(|| {
            cams.iter().map(|c| c.origin()).sum::<Vec3>() / cams.len().max(1) as f32
        });
        let mean =
            cams.iter().map(|k| (k.origin() - c).length()).sum::<f32>() / cams.len().max(1) as f32;
        let half = (0.375 * mean).max(1e-3);
        Aabb::new(c - Vec3::splat(half), c + Vec3::splat(half))
    }

    /// Writes `transforms.json`, `calibration.json` (identity: the dataset is in the base
    /// frame) and `capture.json` for the frames kept so far.
    pub fn write_files(&self) -> Result<CaptureRecord> {
        let frames: Vec<(String, &Camera)> = self
            .kept
            .iter()
            .map(|f| (f.file_path.clone(), &f.camera))
            .collect();
        let aabb = self.scene_aabb();
        let mut json = clipgrasp_data::nerfstudio_transforms(&frames, Some(&aabb));
        if let Some(list) = json.get_mut("frames").and_then(|v| v.as_array_mut()) {
            for (v, f) in list.iter_mut().zip(&self.kept) {
                v["stamp_s"] = serde_json::json!(f.stamp_s);
                v["joints"] = serde_json::json!(f.joints);
            }
        }
        write_json_atomic(&self.out.join("transforms.json"), &json)?;
        let identity = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        write_json_atomic(
            &self.out.join("calibration.json"),
            &serde_json::json!({
                "world_from_nerf": identity,
                "world_from_base": identity,
                "_note": "captured in the robot base frame (panda_link0): no further calibration",
            }),
        )?;
        let record = CaptureRecord {
            frames_kept: self.kept.len(),
            frames_offered: self.offered,
            joint_states: self.joints.len(),
            skipped: self.skipped.clone(),
            span_s: match (self.kept.first(), self.kept.last()) {
                (Some(a), Some(b)) => b.stamp_s - a.stamp_s,
                _ => 0.0,
            },
            config: self.cfg.clone(),
            flange_from_camera: clipgrasp_grasp::isometry_rows(&self.hand_eye.flange_from_camera),
        };
        write_json_atomic(&self.out.join("capture.json"), &record)?;
        Ok(record)
    }
}

fn encode_png(w: u32, h: u32, rgb: &[u8], path: &Path) -> Result<Vec<u8>> {
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|cause| crate::error::PipelineError::Image {
            path: path.to_path_buf(),
            cause,
        })?;
    Ok(png)
}

/// Intrinsics from a ROS `CameraInfo`: `K` row-major 3x3, the `plumb_bob` / `rational_polynomial`
/// distortion `D` (k1 k2 p1 p2 [k3 ...]; terms beyond p2 must be zero). The pose is identity.
pub fn camera_from_info(
    width: u32,
    height: u32,
    k: &[f64],
    distortion_model: &str,
    d: &[f64],
) -> Result<Camera> {
    if k.len() != 9 {
        return Err(invalid!("K has {} entries, expected 9", k.len()));
    }
    let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
    if !(fx > 0.0
        && fy > 0.0
        && fx.is_finite()
        && fy.is_finite()
        && cx.is_finite()
        && cy.is_finite())
    {
        return Err(invalid!("K = {k:?} has no positive focal length"));
    }
    if width == 0 || height == 0 {
        return Err(invalid!("image size {width}x{height} is empty"));
    }
    let distortion = match distortion_model {
        "" | "plumb_bob" | "rational_polynomial" => {
            if d.iter().skip(4).any(|v| *v != 0.0) || d.iter().any(|v| !v.is_finite()) {
                return Err(invalid!(
                    "distortion D = {d:?}: only k1 k2 p1 p2 are supported (rectify the images, e.g. image_proc's image_rect)"
                ));
            }
            let g = |i: usize| d.get(i).copied().unwrap_or(0.0) as f32;
            let dist = Distortion {
                k1: g(0),
                k2: g(1),
                p1: g(2),
                p2: g(3),
            };
            (!dist.is_identity()).then_some(dist)
        }
        other => {
            return Err(invalid!(
                "distortion model {other:?} is not supported (plumb_bob; or rectify the images)"
            ))
        }
    };
    // ROS's K uses the pixel-centre-at-integer convention: the upper-left pixel's centre is
    // (0, 0); ours is (0.5, 0.5).
    Ok(Camera {
        width,
        height,
        fx: fx as f32,
        fy: fy as f32,
        cx: (cx + 0.5) as f32,
        cy: (cy + 0.5) as f32,
        distortion,
        world_from_camera: Mat4::IDENTITY,
    })
}
