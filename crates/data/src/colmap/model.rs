//! The types of a COLMAP sparse model: cameras (and their intrinsics in clipgrasp's terms),
//! registered images (and their poses in the OpenGL convention), 3D points, and the camera
//! models COLMAP defines.

use clipgrasp_core::{Camera, Distortion};
use glam::{DMat3, DQuat, DVec3};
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

pub(super) fn model_by_name(name: &str) -> Option<(i32, &'static str, usize)> {
    MODELS.iter().copied().find(|m| m.1 == name)
}

pub(super) fn model_by_id(id: i32) -> Option<(i32, &'static str, usize)> {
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
    pub fn intrinsics(&self) -> Result<Intrinsics> {
        let p = &self.params;
        let want = model_by_name(&self.model).map(|m| m.2);
        if want != Some(p.len()) {
            return Err(DataError::CameraParamCount {
                id: self.id,
                model: self.model.clone(),
                got: p.len(),
                want,
            });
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
                return Err(DataError::CameraModel {
                    id: self.id,
                    model: other.to_string(),
                })
            }
        };
        if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
            return Err(DataError::CameraFocal {
                id: self.id,
                fx,
                fy,
            });
        }
        if !(cx.is_finite() && cy.is_finite()) || p.iter().any(|v| !v.is_finite()) {
            return Err(DataError::CameraNotFinite {
                id: self.id,
                params: p.clone(),
            });
        }
        if self.width == 0 || self.height == 0 || self.width > 1 << 16 || self.height > 1 << 16 {
            return Err(DataError::CameraSize {
                id: self.id,
                width: self.width,
                height: self.height,
            });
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
    pub fn world_from_camera_gl(&self) -> Result<(DMat3, DVec3)> {
        let [w, x, y, z] = self.qvec;
        let n = (w * w + x * x + y * y + z * z).sqrt();
        if !n.is_finite() || n < 1e-6 || self.tvec.iter().any(|v| !v.is_finite()) {
            return Err(DataError::ImagePose {
                id: self.id,
                name: self.name.clone(),
                qvec: self.qvec,
                tvec: self.tvec,
            });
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

impl ColmapModel {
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
            .expect_err("should fail")
            .to_string();
        assert!(
            e.contains("FULL_OPENCV") && e.contains("image_undistorter"),
            "{e}"
        );
        let e = cam("PINHOLE", vec![50.0, 32.0, 24.0])
            .intrinsics()
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("3 parameters, expected 4"), "{e}");
        let e = cam("PINHOLE", vec![-50.0, 50.0, 32.0, 24.0])
            .intrinsics()
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("not positive"), "{e}");
    }
}
