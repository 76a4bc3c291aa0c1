//! Pinhole camera with optional OpenCV (Brown-Conrady `k1 k2 p1 p2`) distortion.
//!
//! Camera frame: OpenGL convention (looks down -Z, +Y up, +X right), as in NeRF and nerfstudio.
//! Image frame: `u` right, `v` down, pixel `(i, j)` centred at `(i + 0.5, j + 0.5)`.
//! Distortion acts on normalised image coordinates `x = (u - cx) / fx`, `y = (v - cy) / fy`
//! (the OpenCV definition, `y` down), exactly as nerfstudio's `OPENCV` camera model.

use glam::{Mat3, Mat4, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::CoreError;
use crate::geometry::Ray;

/// Tolerance of [`rigid_from_rows`] on `|R^T R - I|`.
pub const ROTATION_TOLERANCE: f32 = 1e-3;

/// Builds a rigid transform from a row-major 4x4 matrix (`transform_matrix` in JSON), checking
/// that it is finite, affine, and that its rotation is orthonormal within
/// [`ROTATION_TOLERANCE`] with determinant +1.
pub fn rigid_from_rows(rows: &[[f32; 4]; 4]) -> Result<Mat4, CoreError> {
    for (r, row) in rows.iter().enumerate() {
        for (c, &v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(CoreError::PoseNonFinite {
                    row: r,
                    col: c,
                    value: v,
                });
            }
        }
    }
    let last = rows[3];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Err(CoreError::PoseNotAffine { row: last });
    }
    let m = Mat4::from_cols_array_2d(rows).transpose();
    let r = Mat3::from_mat4(m);
    let rtr = r.transpose() * r;
    let dev = (rtr - Mat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0.0f32, |a, v| a.max(v.abs()));
    if dev > ROTATION_TOLERANCE {
        return Err(CoreError::PoseNotOrthonormal {
            deviation: dev,
            tolerance: ROTATION_TOLERANCE,
        });
    }
    let det = r.determinant();
    if det < 0.0 {
        return Err(CoreError::PoseReflection { det });
    }
    Ok(m)
}

/// OpenCV radial-tangential distortion coefficients (nerfstudio `k1 k2 p1 p2`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f32,
    pub k2: f32,
    pub p1: f32,
    pub p2: f32,
}

impl Distortion {
    pub fn is_identity(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0
    }

    /// Maps undistorted normalised coordinates to distorted ones.
    pub fn distort(&self, p: Vec2) -> Vec2 {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * self.k2);
        Vec2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Inverts [`Distortion::distort`] by Newton's method (converges in a few iterations for
    /// the mild distortions of real lenses).
    pub fn undistort(&self, target: Vec2) -> Vec2 {
        let mut p = target;
        for _ in 0..12 {
            let (x, y) = (p.x, p.y);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * self.k2);
            let d_radial = self.k1 + 2.0 * self.k2 * r2; // d radial / d r2
            let f = self.distort(p) - target;
            // Jacobian of distort.
            let fx_x = radial + 2.0 * x * x * d_radial + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let fx_y = 2.0 * x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let fy_x = 2.0 * x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let fy_y = radial + 2.0 * y * y * d_radial + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = fx_x * fy_y - fx_y * fy_x;
            if det.abs() < 1e-12 {
                break;
            }
            let step = Vec2::new(f.x * fy_y - f.y * fx_y, f.y * fx_x - f.x * fy_x) / det;
            p -= step;
            if step.length_squared() < 1e-14 {
                break;
            }
        }
        p
    }
}

/// A posed pinhole camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub distortion: Option<Distortion>,
    /// Camera (OpenGL convention) to world.
    pub world_from_camera: Mat4,
}

impl Camera {
    /// Camera of the Blender format: square pixels, principal point at the image centre,
    /// horizontal field of view `camera_angle_x` (radians).
    pub fn from_fov_x(
        width: u32,
        height: u32,
        camera_angle_x: f32,
        world_from_camera: Mat4,
    ) -> Self {
        let fx = 0.5 * width as f32 / (0.5 * camera_angle_x).tan();
        Self {
            width,
            height,
            fx,
            fy: fx,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            distortion: None,
            world_from_camera,
        }
    }

    /// Camera centre in world coordinates.
    pub fn origin(&self) -> Vec3 {
        self.world_from_camera.w_axis.truncate()
    }

    /// The same camera at `1/k` of the resolution (integer division of the size, intrinsics
    /// scaled so that the image plane covers the same field of view).
    pub fn downscaled(&self, k: u32) -> Self {
        let k = k.max(1);
        let (w, h) = (self.width / k, self.height / k);
        let sx = w as f32 / self.width as f32;
        let sy = h as f32 / self.height as f32;
        Self {
            width: w,
            height: h,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            ..*self
        }
    }

    /// Direction in camera coordinates (OpenGL, not normalised, z = -1) through the continuous
    /// image point `(u, v)`.
    pub fn camera_dir(&self, u: f32, v: f32) -> Vec3 {
        let mut p = Vec2::new((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        if let Some(d) = self.distortion.filter(|d| !d.is_identity()) {
            p = d.undistort(p);
        }
        Vec3::new(p.x, -p.y, -1.0)
    }

    /// World-space ray through the continuous image point `(u, v)`, unit direction.
    pub fn ray_at(&self, u: f32, v: f32) -> Ray {
        let d = self
            .world_from_camera
            .transform_vector3(self.camera_dir(u, v));
        Ray {
            origin: self.origin(),
            dir: d.normalize(),
        }
    }

    /// World-space ray through the centre of pixel `(i, j)`.
    pub fn pixel_ray(&self, i: u32, j: u32) -> Ray {
        self.ray_at(i as f32 + 0.5, j as f32 + 0.5)
    }

    /// Projects a world point to continuous image coordinates and its depth along the optical
    /// axis (positive in front of the camera); `None` behind the camera.
    pub fn project(&self, world: Vec3) -> Option<(Vec2, f32)> {
        let pc = self.world_from_camera.inverse().transform_point3(world);
        let depth = -pc.z;
        if depth <= 1e-9 {
            return None;
        }
        let mut p = Vec2::new(pc.x / depth, -pc.y / depth);
        if let Some(d) = self.distortion.filter(|d| !d.is_identity()) {
            p = d.distort(p);
        }
        Some((
            Vec2::new(p.x * self.fx + self.cx, p.y * self.fy + self.cy),
            depth,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn look_down_z_from(z: f32) -> Mat4 {
        Mat4::from_translation(Vec3::new(0.0, 0.0, z))
    }

    #[test]
    fn centre_ray_of_identity_camera_looks_down_minus_z() {
        let cam = Camera::from_fov_x(100, 80, std::f32::consts::FRAC_PI_2, look_down_z_from(4.0));
        assert!((cam.fx - 50.0).abs() < 1e-4);
        let r = cam.ray_at(50.0, 40.0);
        assert!((r.dir - Vec3::NEG_Z).length() < 1e-6);
        assert_eq!(r.origin, Vec3::new(0.0, 0.0, 4.0));
        // Right edge of a 90° field of view: 45° to the right.
        let r = cam.ray_at(100.0, 40.0);
        let e = Vec3::new(1.0, 0.0, -1.0).normalize();
        assert!((r.dir - e).length() < 1e-6);
        // Top row is +Y (image v grows downward).
        let r = cam.ray_at(50.0, 0.0);
        assert!(r.dir.y > 0.0);
    }

    #[test]
    fn project_inverts_ray() {
        let pose = Mat4::from_rotation_translation(
            glam::Quat::from_euler(glam::EulerRot::XYZ, 0.3, -0.7, 0.2),
            Vec3::new(1.0, 2.0, 3.0),
        );
        let mut cam = Camera::from_fov_x(640, 480, 0.9, pose);
        cam.distortion = Some(Distortion {
            k1: -0.12,
            k2: 0.03,
            p1: 0.001,
            p2: -0.002,
        });
        for &(u, v) in &[(10.0, 20.0), (320.0, 240.0), (600.5, 470.25)] {
            let r = cam.ray_at(u, v);
            let (uv, depth) = cam.project(r.at(2.5)).expect("in front");
            assert!((uv - Vec2::new(u, v)).length() < 1e-2, "{uv:?} vs {u},{v}");
            assert!(depth > 0.0);
        }
    }

    #[test]
    fn undistort_inverts_distort() {
        let d = Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.002,
            p2: -0.001,
        };
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.5, 0.4)] {
            let p = Vec2::new(x, y);
            assert!((d.undistort(d.distort(p)) - p).length() < 1e-5);
        }
    }

    #[test]
    fn downscale_keeps_field_of_view() {
        let cam = Camera::from_fov_x(800, 800, 0.69, Mat4::IDENTITY);
        let small = cam.downscaled(2);
        assert_eq!((small.width, small.height), (400, 400));
        let a = cam.ray_at(800.0, 0.0).dir;
        let b = small.ray_at(400.0, 0.0).dir;
        assert!((a - b).length() < 1e-6);
    }

    #[test]
    fn pose_validation() {
        let id = [
            [1.0, 0.0, 0.0, 0.5],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let m = rigid_from_rows(&id).expect("identity is rigid");
        assert_eq!(
            m.w_axis.x, 0.5,
            "row-major translation lands in the last column"
        );
        let mut bad = id;
        bad[0][0] = 1.01;
        assert!(matches!(
            rigid_from_rows(&bad),
            Err(CoreError::PoseNotOrthonormal { .. })
        ));
        let mut nan = id;
        nan[1][2] = f32::NAN;
        assert!(matches!(
            rigid_from_rows(&nan),
            Err(CoreError::PoseNonFinite { row: 1, col: 2, .. })
        ));
        let mut refl = id;
        refl[0][0] = -1.0;
        assert!(matches!(
            rigid_from_rows(&refl),
            Err(CoreError::PoseReflection { .. })
        ));
    }
}
