//! Hand-eye calibration of the Panda's wrist camera: the `flange_from_camera` file and the
//! eye-in-hand solver of `AX = XB`.
//!
//! **Frames.** `flange` is `panda_link8` (see [`crate::panda`]); `camera` is the wrist
//! camera in the project's OpenGL convention (as `clipgrasp_core::Camera`): it looks down its
//! -Z axis, +Y is up in the image and +X to the right. A pose from OpenCV (looking down +Z,
//! +Y down) becomes this convention by `T_gl = T_cv * diag(1, -1, -1, 1)` (a half turn about
//! the camera's X axis). `target` is a calibration board fixed relative to the robot base.
//!
//! **File** (`hand_eye.json`, [`HandEye`]): the key `flange_from_camera` at the top level, in
//! any form [`crate::SimilarityJson`] accepts (`{"matrix": [[4 rows of 4]]}`, the bare 4x4
//! rows, or `{"rotation_xyzw": [..], "translation": [..]}`), rigid (scale 1 within 1e-6).
//! Optional keys: `camera_convention` (`"opengl"`; anything else is refused, so that an
//! OpenCV pose is not silently taken for an OpenGL one) and `residuals` (what the solver
//! measured, [`HandEyeResiduals`]). Written by [`HandEye::save`] with the atomic writer.
//!
//! **Solver** ([`solve_hand_eye`]). Inputs are `N` recorded pairs `(A_i, B_i)` =
//! (`base_from_flange_i` from the robot's forward kinematics, `target_from_camera_i` from the
//! board seen by the camera). Because the board is fixed, `A_i X B_i^-1 = base_from_target` for
//! every `i`, with `X = flange_from_camera`; for every pair `i < j` the relative motions
//! `A = A_j^-1 A_i` (flange `j` from flange `i`) and `B = B_j^-1 B_i` (camera `j` from camera
//! `i`) satisfy `A X = X B`. Rotation: Park & Martin 1994 ("Robot sensor calibration: solving
//! AX = XB on the Euclidean group", IEEE Trans. Robotics and Automation 10(5)) — with the
//! log map `alpha = log R_A`, `beta = log R_B` the rotation part reads `alpha = R_X beta`, and
//! their closed form `R_X = (M^T M)^-1/2 M^T`, `M = sum beta alpha^T`, is the orthogonal
//! Procrustes solution of `min sum |alpha - R_X beta|^2`; it is computed here by the SVD of
//! `M` (equal to the closed form when `M` has full rank, and a proper rotation even when noise
//! would make it a reflection). Translation: the stacked linear system
//! `(R_A - I) t_X = R_X t_B - t_A`, solved by least squares (nalgebra SVD). The rotation is
//! observable only when the relative rotation axes span more than one direction; input whose
//! rotation vectors are (nearly) parallel, or fewer than 3 poses, is rejected with a
//! [`GraspError`].

use std::path::Path;

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use crate::error::GraspError;
use crate::frames::SimilarityJson;
use crate::panda::{self, EndFrame, Joints, DOF};

/// The file key of the camera pose.
pub const FLANGE_FROM_CAMERA_KEY: &str = "flange_from_camera";

/// The one camera convention the file holds: looks down -Z, +Y up, +X right.
pub const CAMERA_CONVENTION: &str = "opengl";

/// Fewest poses [`solve_hand_eye`] takes (two relative motions with independent axes).
pub const MIN_POSES: usize = 3;

/// Smallest spread of the relative rotation axes (degrees) for the rotation to count as
/// observable: `2 atan(s2 / s1)` of the singular values of the stacked rotation vectors,
/// which for two rotations of equal angle is the angle between their axes.
pub const MIN_AXIS_SPREAD_DEG: f64 = 5.0;

/// Smallest largest relative rotation (degrees): below it nothing rotated.
pub const MIN_ROTATION_DEG: f64 = 1.0;

/// Residuals of a hand-eye solution.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandEyeResiduals {
    /// Poses used.
    pub poses: usize,
    /// Relative motions used (every pair of poses).
    pub motions: usize,
    /// RMS over the motions of the angle between `R_A R_X` and `R_X R_B` (degrees).
    pub rotation_rms_deg: f64,
    /// Largest such angle (degrees).
    pub rotation_max_deg: f64,
    /// RMS over the motions of `|R_A t_X + t_A - R_X t_B - t_X|` (m).
    pub translation_rms_m: f64,
    /// Largest such distance (m).
    pub translation_max_m: f64,
    /// Largest angle between a pose's `A_i X B_i^-1` and the averaged `base_from_target`
    /// (degrees).
    pub target_rotation_max_deg: f64,
    /// Largest distance between a pose's `A_i X B_i^-1` and the averaged `base_from_target`
    /// (m).
    pub target_translation_max_m: f64,
    /// Spread of the relative rotation axes (degrees, see [`MIN_AXIS_SPREAD_DEG`]).
    pub axis_spread_deg: f64,
}

/// One recorded pose pair of an eye-in-hand calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandEyePair {
    /// `base_from_flange` (robot forward kinematics).
    pub base_from_flange: Isometry3<f64>,
    /// `target_from_camera`: the camera (OpenGL convention) in the board's frame.
    pub target_from_camera: Isometry3<f64>,
}

/// The solution of [`solve_hand_eye`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandEyeSolution {
    /// `X`: the camera (OpenGL convention) in `panda_link8`.
    pub flange_from_camera: Isometry3<f64>,
    /// The board in the robot base, averaged over the poses (chordal mean of the rotations,
    /// mean of the translations).
    pub base_from_target: Isometry3<f64>,
    /// What is left over.
    pub residuals: HandEyeResiduals,
}

/// The wrist camera's pose in the Panda flange frame (`panda_link8`). The camera frame is
/// the OpenGL one: the camera looks down its -Z axis, +Y up, +X right.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandEye {
    /// `flange_from_camera` (rigid).
    pub flange_from_camera: Isometry3<f64>,
    /// What the solver measured, when the file came from it.
    pub residuals: Option<HandEyeResiduals>,
}

/// The file's JSON layout (what [`HandEye::to_json`] writes).
#[derive(Serialize)]
struct HandEyeFileOut<'a> {
    camera_convention: &'static str,
    flange_from_camera: SimilarityJson,
    #[serde(skip_serializing_if = "Option::is_none")]
    residuals: Option<&'a HandEyeResiduals>,
}

/// A rigid pose from any [`SimilarityJson`] form; the error says what is wrong.
pub fn rigid_from_json(v: &serde_json::Value) -> Result<Isometry3<f64>, GraspError> {
    let j: SimilarityJson =
        serde_json::from_value(v.clone()).map_err(|_| GraspError::NotAPose {
            value: abbreviate(v),
        })?;
    let s = j.to_similarity()?;
    if (s.scale - 1.0).abs() > 1e-6 {
        return Err(GraspError::NotRigid { scale: s.scale });
    }
    Ok(Isometry3::from_parts(
        Translation3::from(s.translation),
        s.rotation,
    ))
}

fn abbreviate(v: &serde_json::Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}...", s.chars().take(57).collect::<String>())
    } else {
        s
    }
}

fn read_json(path: &Path) -> Result<serde_json::Value, GraspError> {
    let text = std::fs::read_to_string(path).map_err(|cause| GraspError::HandEyeRead {
        path: path.to_path_buf(),
        cause,
    })?;
    serde_json::from_str(&text).map_err(|cause| GraspError::HandEyeJson {
        path: path.to_path_buf(),
        cause,
    })
}

impl HandEye {
    /// A hand-eye transform without residuals.
    pub fn new(flange_from_camera: Isometry3<f64>) -> Self {
        Self {
            flange_from_camera,
            residuals: None,
        }
    }

    /// `camera_from_flange`.
    pub fn camera_from_flange(&self) -> Isometry3<f64> {
        self.flange_from_camera.inverse()
    }

    /// `base_from_camera` at the joint configuration `q` (forward kinematics, then `X`).
    pub fn base_from_camera(&self, q: &Joints) -> Isometry3<f64> {
        panda::fk(q, EndFrame::Flange) * self.flange_from_camera
    }

    /// Parse a file's JSON value; `path` only names the source in errors.
    pub fn from_json_value(v: &serde_json::Value, path: &Path) -> Result<HandEye, GraspError> {
        let bad = |key: &str, reason: String| GraspError::HandEyeBad {
            path: path.to_path_buf(),
            key: key.into(),
            reason,
        };
        if !v.is_object() {
            return Err(bad(
                FLANGE_FROM_CAMERA_KEY,
                format!(
                    "is missing: the file holds {}, expected an object with `{FLANGE_FROM_CAMERA_KEY}`",
                    abbreviate(v)
                ),
            ));
        }
        if let Some(c) = v.get("camera_convention") {
            if c.as_str() != Some(CAMERA_CONVENTION) {
                return Err(bad(
                    "camera_convention",
                    format!(
                        "is {c}, only \"{CAMERA_CONVENTION}\" (looks down -Z, +Y up) is read; convert \
                         an OpenCV pose by T_gl = T_cv * diag(1, -1, -1, 1)"
                    ),
                ));
            }
        }
        let found = v
            .get(FLANGE_FROM_CAMERA_KEY)
            .ok_or_else(|| GraspError::HandEyeMissing {
                path: path.to_path_buf(),
                key: FLANGE_FROM_CAMERA_KEY.into(),
            })?;
        let flange_from_camera =
            rigid_from_json(found).map_err(|r| bad(FLANGE_FROM_CAMERA_KEY, r.to_string()))?;
        let residuals = match v.get("residuals") {
            None | Some(serde_json::Value::Null) => None,
            Some(r) => Some(
                serde_json::from_value::<HandEyeResiduals>(r.clone())
                    .map_err(|e| bad("residuals", format!("is malformed: {e}")))?,
            ),
        };
        Ok(HandEye {
            flange_from_camera,
            residuals,
        })
    }

    /// Read a hand-eye file.
    pub fn load(path: &Path) -> Result<HandEye, GraspError> {
        Self::from_json_value(&read_json(path)?, path)
    }

    /// The file's JSON (`flange_from_camera` in the parts form, the convention, residuals).
    pub fn to_json(&self) -> serde_json::Value {
        let out = HandEyeFileOut {
            camera_convention: CAMERA_CONVENTION,
            flange_from_camera: SimilarityJson::from_similarity(
                &crate::frames::Similarity::from_isometry(&self.flange_from_camera),
            ),
            residuals: self.residuals.as_ref(),
        };
        // A struct of numbers and strings always serialises.
        serde_json::to_value(&out).unwrap_or(serde_json::Value::Null)
    }

    /// Write the file atomically (`clipgrasp_core::write_json_atomic`).
    pub fn save(&self, path: &Path) -> Result<(), clipgrasp_core::CoreError> {
        clipgrasp_core::write_json_atomic(path, &self.to_json())
    }
}

/// Parse a pairs file's JSON: a list (or `{"pairs": [..]}`) of objects with `joints` (seven
/// angles, rad, through [`panda::fk`] to the flange) or `base_from_flange` (a pose), and
/// `target_from_camera` (a pose, camera in the OpenGL convention).
pub fn pairs_from_json_value(
    v: &serde_json::Value,
    path: &Path,
) -> Result<Vec<HandEyePair>, GraspError> {
    let bad = |key: String, reason: String| GraspError::HandEyeBad {
        path: path.to_path_buf(),
        key,
        reason,
    };
    let list = v
        .as_array()
        .or_else(|| v.get("pairs").and_then(|p| p.as_array()))
        .ok_or_else(|| {
            bad(
                "pairs".into(),
                format!(
                    "is missing: expected a list of pose pairs, got {}",
                    abbreviate(v)
                ),
            )
        })?;
    let mut out = Vec::with_capacity(list.len());
    for (i, e) in list.iter().enumerate() {
        let key = |k: &str| format!("pairs[{i}].{k}");
        let base_from_flange = match (e.get("joints"), e.get("base_from_flange")) {
            (Some(_), Some(_)) => {
                return Err(bad(
                    key("joints"),
                    "and `base_from_flange` are both given; give one".into(),
                ))
            }
            (Some(j), None) => {
                let q: Vec<f64> = serde_json::from_value(j.clone()).map_err(|_| {
                    bad(
                        key("joints"),
                        format!("is {}, expected {DOF} numbers", abbreviate(j)),
                    )
                })?;
                if q.len() != DOF {
                    return Err(bad(
                        key("joints"),
                        format!("has {} angles, expected {DOF}", q.len()),
                    ));
                }
                let mut qa = [0.0; DOF];
                qa.copy_from_slice(&q);
                if !panda::within_limits(&qa, 1e-6) {
                    return Err(bad(
                        key("joints"),
                        format!("{qa:?} is outside the Panda's joint limits"),
                    ));
                }
                panda::fk(&qa, EndFrame::Flange)
            }
            (None, Some(p)) => {
                rigid_from_json(p).map_err(|r| bad(key("base_from_flange"), r.to_string()))?
            }
            (None, None) => {
                return Err(GraspError::HandEyeMissing {
                    path: path.to_path_buf(),
                    key: format!("{} (or `base_from_flange`)", key("joints")),
                })
            }
        };
        let t = e
            .get("target_from_camera")
            .ok_or_else(|| GraspError::HandEyeMissing {
                path: path.to_path_buf(),
                key: key("target_from_camera"),
            })?;
        let target_from_camera =
            rigid_from_json(t).map_err(|r| bad(key("target_from_camera"), r.to_string()))?;
        out.push(HandEyePair {
            base_from_flange,
            target_from_camera,
        });
    }
    Ok(out)
}

/// Read a pairs file (see [`pairs_from_json_value`]).
pub fn load_pairs(path: &Path) -> Result<Vec<HandEyePair>, GraspError> {
    pairs_from_json_value(&read_json(path)?, path)
}

fn finite(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

/// The rotation nearest (Frobenius) to `m`: `U diag(1, 1, det(U V^T)) V^T`.
fn project_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let d = (u * v_t).determinant().signum();
            let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
            Rotation3::from_matrix_unchecked(u * fix * v_t)
        }
        _ => Rotation3::identity(),
    }
}

/// Solve `A X = X B` for `X = flange_from_camera` from recorded pose pairs (see the module
/// docs: Park & Martin 1994 for the rotation, linear least squares for the translation) and
/// average `base_from_target`.
pub fn solve_hand_eye(pairs: &[HandEyePair]) -> Result<HandEyeSolution, GraspError> {
    if pairs.len() < MIN_POSES {
        return Err(GraspError::TooFewPoses {
            poses: pairs.len(),
            min: MIN_POSES,
        });
    }
    if let Some(index) = pairs
        .iter()
        .position(|p| !finite(&p.base_from_flange) || !finite(&p.target_from_camera))
    {
        return Err(GraspError::NonFinitePose { index });
    }
    // Relative motions between every pair of poses.
    let mut motions: Vec<(Isometry3<f64>, Isometry3<f64>)> = Vec::new();
    for i in 0..pairs.len() {
        for j in i + 1..pairs.len() {
            let a = pairs[j].base_from_flange.inverse() * pairs[i].base_from_flange;
            let b = pairs[j].target_from_camera.inverse() * pairs[i].target_from_camera;
            motions.push((a, b));
        }
    }
    // Observability: singular values of the stacked rotation vectors of A.
    let alphas: Vec<Vector3<f64>> = motions
        .iter()
        .map(|(a, _)| a.rotation.scaled_axis())
        .collect();
    let betas: Vec<Vector3<f64>> = motions
        .iter()
        .map(|(_, b)| b.rotation.scaled_axis())
        .collect();
    let scatter: Matrix3<f64> = alphas.iter().map(|a| a * a.transpose()).sum();
    let mut ev: Vec<f64> = scatter
        .symmetric_eigenvalues()
        .iter()
        .map(|e| e.max(0.0).sqrt())
        .collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    let spread_deg = if ev[0] > 0.0 {
        2.0 * (ev[1] / ev[0]).atan().to_degrees()
    } else {
        0.0
    };
    let largest_deg = alphas
        .iter()
        .map(|a| a.norm())
        .fold(0.0, f64::max)
        .to_degrees();
    if largest_deg < MIN_ROTATION_DEG || spread_deg < MIN_AXIS_SPREAD_DEG {
        return Err(GraspError::Degenerate {
            spread_deg,
            min_spread_deg: MIN_AXIS_SPREAD_DEG,
            largest_deg,
        });
    }
    // Rotation (Park & Martin): alpha = R_X beta; R_X = argmin sum |alpha - R beta|^2.
    let m: Matrix3<f64> = alphas
        .iter()
        .zip(&betas)
        .map(|(a, b)| a * b.transpose())
        .sum();
    let r_x = UnitQuaternion::from_rotation_matrix(&project_rotation(&m));
    // Translation: (R_A - I) t_X = R_X t_B - t_A, stacked.
    let n = motions.len();
    let mut c = DMatrix::<f64>::zeros(3 * n, 3);
    let mut d = DVector::<f64>::zeros(3 * n);
    for (k, (a, b)) in motions.iter().enumerate() {
        let ra = a.rotation.to_rotation_matrix().into_inner() - Matrix3::identity();
        let rhs = r_x * b.translation.vector - a.translation.vector;
        c.view_mut((3 * k, 0), (3, 3)).copy_from(&ra);
        d.rows_mut(3 * k, 3).copy_from(&rhs);
    }
    let t_x = c
        .svd(true, true)
        .solve(&d, 1e-12)
        .map(|t| Vector3::new(t[0], t[1], t[2]))
        .unwrap_or_else(|_| Vector3::zeros());
    let x = Isometry3::from_parts(Translation3::from(t_x), r_x);
    // Residuals of the motions.
    let (mut r2, mut rmax, mut t2, mut tmax) = (0.0, 0.0f64, 0.0, 0.0f64);
    for (a, b) in &motions {
        let lhs = a * x;
        let rhs = x * b;
        let dr = lhs.rotation.angle_to(&rhs.rotation).to_degrees();
        let dt = (lhs.translation.vector - rhs.translation.vector).norm();
        r2 += dr * dr;
        t2 += dt * dt;
        rmax = rmax.max(dr);
        tmax = tmax.max(dt);
    }
    // base_from_target = A_i X B_i^-1, averaged.
    let targets: Vec<Isometry3<f64>> = pairs
        .iter()
        .map(|p| p.base_from_flange * x * p.target_from_camera.inverse())
        .collect();
    let rsum: Matrix3<f64> = targets
        .iter()
        .map(|t| t.rotation.to_rotation_matrix().into_inner())
        .sum();
    let r_mean = UnitQuaternion::from_rotation_matrix(&project_rotation(&rsum));
    let t_mean = targets
        .iter()
        .map(|t| t.translation.vector)
        .sum::<Vector3<f64>>()
        / targets.len() as f64;
    let base_from_target = Isometry3::from_parts(Translation3::from(t_mean), r_mean);
    let target_rotation_max_deg = targets
        .iter()
        .map(|t| t.rotation.angle_to(&r_mean).to_degrees())
        .fold(0.0, f64::max);
    let target_translation_max_m = targets
        .iter()
        .map(|t| (t.translation.vector - t_mean).norm())
        .fold(0.0, f64::max);
    Ok(HandEyeSolution {
        flange_from_camera: x,
        base_from_target,
        residuals: HandEyeResiduals {
            poses: pairs.len(),
            motions: n,
            rotation_rms_deg: (r2 / n as f64).sqrt(),
            rotation_max_deg: rmax,
            translation_rms_m: (t2 / n as f64).sqrt(),
            translation_max_m: tmax,
            target_rotation_max_deg,
            target_translation_max_m,
            axis_spread_deg: spread_deg,
        },
    })
}
