//! Importing a COLMAP model as posed cameras in the run's frame ([`import_colmap`]), with the
//! settings ([`ColmapImportConfig`]) and the report ([`ColmapImport`]) of the import.

use std::path::{Path, PathBuf};

use clipgrasp_core::{Aabb, Camera};
use glam::{DMat3, DQuat, DVec3, Mat4};
use serde::{Deserialize, Serialize};

use super::format_err;
use super::model::{ColmapImage, ColmapModel, Intrinsics};
use super::normalise::{canonical_yaw, focus_from_axes, percentile};
use crate::{DataError, Result};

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
        let intr = cam.intrinsics().map_err(|e| cfg_err(e.to_string()))?;
        let (rot, centre) = im
            .world_from_camera_gl()
            .map_err(|e| cfg_err(e.to_string()))?;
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
            (Some(yaw), note) => (
                DQuat::from_rotation_z(yaw) * rot,
                Some(yaw.to_degrees()),
                note,
            ),
            (None, note) => (rot, None, note),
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
