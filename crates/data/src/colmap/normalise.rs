//! The scene normalisation of a COLMAP import: the point nearest to every optical axis (the
//! scene centre), and the canonical turn about +Z from the 3D points' horizontal principal
//! axes.

use clipgrasp_core::Camera;
use glam::{DMat3, DVec3, Vec3};

pub(super) fn percentile(sorted: &[f64], q: f64) -> f64 {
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
/// `yaw_points`) along +X, with a note saying how it was chosen; `None` (the note says why)
/// when there are fewer than [`YAW_MIN_POINTS`] points or the two horizontal eigenvalues are
/// within [`YAW_MAX_EIGEN_RATIO`] of each other. The axis's sign: the points' third moment along +X
/// is positive (the longer tail towards +X); when the set is nearly symmetric (|skewness| <
/// 0.05), the mean camera centre (`cameras`, same frame) lies towards +X; when that is at the
/// centre too, the axis as computed.
pub(super) fn canonical_yaw(points: &[DVec3], cameras: &[DVec3]) -> (Option<f64>, String) {
    let pts = yaw_points(points);
    if pts.len() < YAW_MIN_POINTS {
        return (
            None,
            format!(
            "{} 3D points after trimming ({YAW_MIN_POINTS} needed): the turn about +Z left as the up alignment gives it",
            pts.len()
            ),
        );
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
        return (
            None,
            format!(
            "{} 3D points spread about evenly horizontally (minor / major eigenvalue {ratio:.3} >= {YAW_MAX_EIGEN_RATIO}): the turn about +Z left as the up alignment gives it",
            pts.len()
            ),
        );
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
    (
        Some(yaw),
        format!(
            "major horizontal axis of {} 3D points along +X (minor / major eigenvalue {ratio:.3}; sign from the {by}); turned {:.2} degrees about +Z",
            pts.len(),
            yaw.to_degrees()
        ),
    )
}

/// The point nearest to every optical axis (`(centre, unit direction)` per camera) by least
/// squares, `sum (I - d d^T) (p - c) = 0`, when the axes converge (well conditioned) and the
/// point lies in front of at least 3/4 of the cameras.
pub(super) fn focus_from_axes(axes: impl Iterator<Item = (DVec3, DVec3)> + Clone) -> Option<DVec3> {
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
