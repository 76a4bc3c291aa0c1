//! Coordinate frames of the grasp stage.
//!
//! - `nerf`: the frame of the run's radiance field (what the grounding is computed in; may be
//!   scaled, as NeRF pipelines normalise scenes).
//! - `world`: the metric frame shared by the camera rig and the robot (the paper's fixed
//!   camera frame, Sec. "Robot experiments": the grounded region is moved from NeRF space into
//!   it before grasping).
//! - `base`: the robot base, `panda_link0`.
//!
//! `world_from_nerf` is a similarity (scale, rotation, translation); `world_from_base` is
//! rigid. Both come from a calibration JSON (or the `scene.json` of a generated scene), in
//! which each transform is either `{"scale": s, "rotation_xyzw": [..], "translation": [..]}`
//! (scale optional, default 1), `{"matrix": [[4 rows of 4]]}` or the bare `[[4 rows of 4]]`
//! (row-major, last row 0 0 0 1, the upper 3x3 a rotation times a positive scale). The keys are looked up at the top level
//! of the JSON or under `"calibration"`.

use std::path::Path;

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use crate::error::GraspError;

/// A similarity transform `x -> scale * rotation * x + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// Uniform scale (> 0).
    pub scale: f64,
    /// Rotation.
    pub rotation: UnitQuaternion<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
}

impl Default for Similarity {
    fn default() -> Self {
        Self::identity()
    }
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// A rigid transform (scale 1).
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        Self {
            scale: 1.0,
            rotation: iso.rotation,
            translation: iso.translation.vector,
        }
    }

    /// The rigid part, when the scale is 1 (within 1e-9).
    pub fn to_isometry(&self) -> Option<Isometry3<f64>> {
        ((self.scale - 1.0).abs() < 1e-9)
            .then(|| Isometry3::from_parts(Translation3::from(self.translation), self.rotation))
    }

    /// Maps a point.
    pub fn point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * p.coords * self.scale + self.translation)
    }

    /// Maps a free vector (rotated and scaled, not translated).
    pub fn vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v * self.scale
    }

    /// Maps a unit direction (rotated only).
    pub fn direction(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v
    }

    /// Maps a pose: the rotation is composed, the position mapped as a point.
    pub fn pose(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let p = self.point(&Point3::from(pose.translation.vector));
        Isometry3::from_parts(Translation3::from(p.coords), self.rotation * pose.rotation)
    }

    /// `self * other` (apply `other` first).
    pub fn compose(&self, other: &Similarity) -> Similarity {
        Similarity {
            scale: self.scale * other.scale,
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation * self.scale + self.translation,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Similarity {
        let r = self.rotation.inverse();
        Similarity {
            scale: 1.0 / self.scale,
            rotation: r,
            translation: -(r * self.translation) / self.scale,
        }
    }

    /// Homogeneous matrix.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        let r = self.rotation.to_rotation_matrix().into_inner() * self.scale;
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// From a row-major homogeneous matrix whose 3x3 block is a rotation times a positive
    /// scale (tolerance 1e-4 relative); the error says what is wrong.
    pub fn from_rows(rows: &[[f64; 4]; 4]) -> Result<Similarity, GraspError> {
        if rows.iter().flatten().any(|v| !v.is_finite()) {
            return Err(GraspError::NonFiniteMatrix);
        }
        let last = rows[3];
        if last[0].abs() > 1e-9
            || last[1].abs() > 1e-9
            || last[2].abs() > 1e-9
            || (last[3] - 1.0).abs() > 1e-9
        {
            return Err(GraspError::BadLastRow { last });
        }
        let a = Matrix3::from_fn(|r, c| rows[r][c]);
        let det = a.determinant();
        if det <= 1e-12 {
            return Err(GraspError::BadDeterminant { det });
        }
        let scale = det.cbrt();
        let r = a / scale;
        let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
        // NaN (from entries near f64::MAX) fails too: `from_matrix` below never converges on it.
        if ortho.is_nan() || ortho > 1e-4 {
            return Err(GraspError::NotScaledRotation { ortho });
        }
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
        Ok(Similarity {
            scale,
            rotation,
            translation: Vector3::new(rows[0][3], rows[1][3], rows[2][3]),
        })
    }
}

/// JSON form of a [`Similarity`].
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SimilarityJson {
    /// `{"matrix": [[..4], ..4 rows]}`, row-major.
    Matrix {
        /// Row-major homogeneous matrix.
        matrix: [[f64; 4]; 4],
    },
    /// A bare row-major 4x4 array (as a generated scene's `scene.json` writes it).
    Rows([[f64; 4]; 4]),
    /// Explicit parts.
    Parts {
        /// Uniform scale (default 1).
        #[serde(default = "one")]
        scale: f64,
        /// Unit quaternion, x y z w (normalised on reading).
        rotation_xyzw: [f64; 4],
        /// Translation.
        translation: [f64; 3],
    },
}

fn one() -> f64 {
    1.0
}

impl SimilarityJson {
    /// Validate and convert.
    pub fn to_similarity(&self) -> Result<Similarity, GraspError> {
        match self {
            SimilarityJson::Matrix { matrix } | SimilarityJson::Rows(matrix) => {
                Similarity::from_rows(matrix)
            }
            SimilarityJson::Parts {
                scale,
                rotation_xyzw: q,
                translation: t,
            } => {
                if !(scale.is_finite() && *scale > 0.0) {
                    return Err(GraspError::BadScale { scale: *scale });
                }
                let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
                if !n.is_finite() || n < 1e-6 || t.iter().any(|v| !v.is_finite()) {
                    return Err(GraspError::BadParts {
                        rotation_xyzw: *q,
                        translation: *t,
                    });
                }
                let rotation = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    q[3], q[0], q[1], q[2],
                ));
                Ok(Similarity {
                    scale: *scale,
                    rotation,
                    translation: Vector3::new(t[0], t[1], t[2]),
                })
            }
        }
    }

    /// From a similarity (parts form).
    pub fn from_similarity(s: &Similarity) -> Self {
        let q = s.rotation.coords; // x y z w
        SimilarityJson::Parts {
            scale: s.scale,
            rotation_xyzw: [q.x, q.y, q.z, q.w],
            translation: [s.translation.x, s.translation.y, s.translation.z],
        }
    }
}

/// The transforms that tie the run, the world and the robot together.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// Maps the run's (NeRF) coordinates to the metric world; identity when absent.
    pub world_from_nerf: Similarity,
    /// Pose of the robot base (`panda_link0`) in the world; must be rigid.
    pub world_from_base: Isometry3<f64>,
}

impl Calibration {
    /// `base_from_world`.
    pub fn base_from_world(&self) -> Similarity {
        Similarity::from_isometry(&self.world_from_base.inverse())
    }

    /// `base_from_nerf = base_from_world * world_from_nerf`.
    pub fn base_from_nerf(&self) -> Similarity {
        self.base_from_world().compose(&self.world_from_nerf)
    }

    /// Parse from JSON text; `path` only names the source in errors.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Calibration, GraspError> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|cause| GraspError::CalibrationJson {
                path: path.to_path_buf(),
                cause,
            })?;
        let get = |key: &'static str| -> Result<Option<Similarity>, GraspError> {
            let found = v
                .get(key)
                .or_else(|| v.get("calibration").and_then(|c| c.get(key)));
            let Some(found) = found else { return Ok(None) };
            let bad = |reason: String| GraspError::CalibrationBad {
                path: path.to_path_buf(),
                key,
                reason,
            };
            let j: SimilarityJson = serde_json::from_value(found.clone()).map_err(|e| {
                bad(format!(
                    "is neither {{matrix}}, a 4x4 array nor {{scale, rotation_xyzw, translation}}: {e}"
                ))
            })?;
            j.to_similarity().map(Some).map_err(|e| bad(e.to_string()))
        };
        let world_from_nerf = get("world_from_nerf")?.unwrap_or_default();
        let base = get("world_from_base")?.ok_or(GraspError::CalibrationMissing {
            path: path.to_path_buf(),
            key: "world_from_base",
        })?;
        let world_from_base = base
            .to_isometry()
            .ok_or_else(|| GraspError::CalibrationBad {
                path: path.to_path_buf(),
                key: "world_from_base",
                reason: format!("has scale {}, a robot base must be rigid", base.scale),
            })?;
        Ok(Calibration {
            world_from_nerf,
            world_from_base,
        })
    }

    /// The table-top height (world z) of a calibration text: `table_height` at the top level
    /// or under `calibration` (a generated scene's `scene.json` has it); `None` when absent.
    pub fn table_height_from_json_str(text: &str, path: &Path) -> Result<Option<f64>, GraspError> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|cause| GraspError::CalibrationJson {
                path: path.to_path_buf(),
                cause,
            })?;
        let Some(h) = v
            .get("table_height")
            .or_else(|| v.get("calibration").and_then(|c| c.get("table_height")))
        else {
            return Ok(None);
        };
        match h.as_f64() {
            Some(z) if z.is_finite() => Ok(Some(z)),
            _ => Err(GraspError::CalibrationBad {
                path: path.to_path_buf(),
                key: "table_height",
                reason: format!("is {h}, expected a finite number"),
            }),
        }
    }

    /// Read a calibration (or `scene.json`) file and its optional `table_height`.
    pub fn load_with_table(path: &Path) -> Result<(Calibration, Option<f64>), GraspError> {
        let text = std::fs::read_to_string(path).map_err(|cause| GraspError::CalibrationRead {
            path: path.to_path_buf(),
            cause,
        })?;
        Ok((
            Self::from_json_str(&text, path)?,
            Self::table_height_from_json_str(&text, path)?,
        ))
    }

    /// Read a calibration (or `scene.json`) file.
    pub fn load(path: &Path) -> Result<Calibration, GraspError> {
        let text = std::fs::read_to_string(path).map_err(|cause| GraspError::CalibrationRead {
            path: path.to_path_buf(),
            cause,
        })?;
        Self::from_json_str(&text, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_huge_entry_is_refused_not_iterated_forever() {
        // Found by clipgrasp-fuzz: an entry of f64::MAX made |R^T R - I| NaN, the check passed
        // and `Rotation3::from_matrix` looped forever.
        let text = r#"{"world_from_base": {"matrix": [[2, 0, 0, 0], [0, 2, 0, 0],
            [1.7976931348623157e308, 0, 2, 0], [0, 0, 0, 1]]}}"#;
        let e = Calibration::from_json_str(text, Path::new("c.json")).expect_err("not rigid");
        assert_eq!(
            e.to_string(),
            "calibration c.json: `world_from_base` 3x3 block is not a scaled rotation (|R^T R - I| = NaN)"
        );
    }

    fn sample() -> Similarity {
        Similarity {
            scale: 0.25,
            rotation: UnitQuaternion::from_euler_angles(0.3, -0.7, 1.9),
            translation: Vector3::new(0.4, -0.2, 0.05),
        }
    }

    #[test]
    fn hand_computed_point() {
        // 90 degrees about z, scale 2, translate (1, 0, 0): (1, 0, 0) -> (1, 2, 0).
        let s = Similarity {
            scale: 2.0,
            rotation: UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
            translation: Vector3::new(1.0, 0.0, 0.0),
        };
        let p = s.point(&Point3::new(1.0, 0.0, 0.0));
        assert!((p - Point3::new(1.0, 2.0, 0.0)).norm() < 1e-12);
        assert!((s.direction(&Vector3::x()) - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn compose_inverse_and_matrix_agree() {
        let a = sample();
        let b = Similarity {
            scale: 3.0,
            ..sample().inverse()
        };
        let p = Point3::new(0.1, 0.7, -0.3);
        let ab = a.compose(&b);
        assert!((ab.point(&p) - a.point(&b.point(&p))).norm() < 1e-12);
        assert!((a.inverse().point(&a.point(&p)) - p).norm() < 1e-12);
        let m = ab.to_matrix();
        let h = m * p.to_homogeneous();
        assert!((Point3::from_homogeneous(h).expect("w = 1") - ab.point(&p)).norm() < 1e-12);
        let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
        let back = Similarity::from_rows(&rows).expect("valid");
        assert!((back.scale - ab.scale).abs() < 1e-12);
        assert!(back.rotation.angle_to(&ab.rotation) < 1e-9);
    }

    #[test]
    fn calibration_json_forms_and_errors() {
        let path = Path::new("calib.json");
        let text = r#"{"calibration": {"world_from_nerf": {"scale": 0.5, "rotation_xyzw": [0,0,0,1], "translation": [0,0,0.1]},
                       "world_from_base": {"matrix": [[1,0,0,-0.5],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}"#;
        let c = Calibration::from_json_str(text, path).expect("valid");
        // nerf (1, 0, 0) -> world (0.5, 0, 0.1) -> base (1.0, 0, 0.1).
        let p = c.base_from_nerf().point(&Point3::new(1.0, 0.0, 0.0));
        assert!((p - Point3::new(1.0, 0.0, 0.1)).norm() < 1e-12, "{p}");
        let missing = Calibration::from_json_str(
            r#"{"world_from_nerf": {"matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}"#,
            path,
        );
        assert!(matches!(
            missing,
            Err(GraspError::CalibrationMissing {
                key: "world_from_base",
                ..
            })
        ));
        let scaled = Calibration::from_json_str(
            r#"{"world_from_base": {"scale": 2, "rotation_xyzw": [0,0,0,1], "translation": [0,0,0]}}"#,
            path,
        );
        assert!(matches!(
            scaled,
            Err(GraspError::CalibrationBad {
                key: "world_from_base",
                ..
            })
        ));
        let shear = Calibration::from_json_str(
            r#"{"world_from_base": {"matrix": [[1,0.3,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}"#,
            path,
        );
        assert!(
            matches!(shear, Err(GraspError::CalibrationBad { .. })),
            "{shear:?}"
        );
        assert!(matches!(
            Calibration::from_json_str("{", path),
            Err(GraspError::CalibrationJson { .. })
        ));
        assert_eq!(
            Calibration::table_height_from_json_str(text, path).ok(),
            Some(None)
        );
        // A generated scene's scene.json: bare row-major arrays.
        let scene = r#"{"table_height": 0.0, "world_from_base": [[1,0,0,-0.5],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#;
        let c = Calibration::from_json_str(scene, path).expect("scene.json form");
        assert!(
            (c.world_from_base.translation.vector - Vector3::new(-0.5, 0.0, 0.0)).norm() < 1e-12
        );
        assert_eq!(c.world_from_nerf, Similarity::identity());
        assert_eq!(
            Calibration::table_height_from_json_str(r#"{"table_height": 0.02}"#, path).ok(),
            Some(Some(0.02))
        );
        assert_eq!(
            Calibration::table_height_from_json_str(
                r#"{"calibration": {"table_height": -0.5}}"#,
                path
            )
            .ok(),
            Some(Some(-0.5))
        );
        assert!(matches!(
            Calibration::table_height_from_json_str(r#"{"table_height": "low"}"#, path),
            Err(GraspError::CalibrationBad {
                key: "table_height",
                ..
            })
        ));
    }
}
