//! The support plane: the table the objects stand on, found in the surface cloud so that
//! queries about the objects do not land on it.
//!
//! A window CLIP crop centred on a table pixel next to a banana shows the banana, so the
//! feature field gives the table around an object much of the object's (and its parts')
//! relevancy; on generated scenes most 3D part misses had their best point on the table
//! (docs/history/benchmarks-log.md, "The support plane"). F3RM and LERF-TOGO crop the table away with a
//! hand-set workspace box; here the plane is found from the geometry alone:
//!
//! - RANSAC (Fischler & Bolles 1981, "Random sample consensus"): planes through three points
//!   drawn with a fixed seed, scored by MSAC's truncated cost (Torr & Zisserman 2000: the sum
//!   of squared distances, each capped at `tolerance` squared), the cheapest wins;
//! - refined by least squares over the points within `tolerance` of it, then over those of the
//!   refined plane, until their number stops changing (at most 8 passes; the normal is the
//!   direction of least variance);
//! - kept only when it holds at least `min_fraction` of the cloud, at most `max_below` of the
//!   other points lie beneath it (a support has nothing under it; its normal points to the
//!   side the other points are on), and at least `min_views_above` of the cameras look at it
//!   from above (a plane through the tops of a few objects, with the table under it
//!   reconstructed too thinly to count, has the cameras on its wrong side).
//!
//! A scene without a dominant plane (the NeRF-Synthetic lego floats on white) gets `None`, and
//! every point is scored as before.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// How the support plane is searched for (serde defaults; lengths in world units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupportParams {
    /// Distance from a candidate plane within which a point supports it; 0 = four merge cells
    /// of the surface cloud.
    pub tolerance: f32,
    /// Planes tried.
    pub iterations: usize,
    /// The plane must hold at least this fraction of the cloud.
    pub min_fraction: f32,
    /// At most this fraction of the points off the plane may lie beneath it.
    pub max_below: f32,
    /// At least this fraction of the cameras must lie above the plane.
    pub min_views_above: f32,
    /// Seed of the plane draws (the result is the same on every machine).
    pub seed: u64,
}

impl Default for SupportParams {
    fn default() -> Self {
        Self {
            tolerance: 0.0,
            iterations: 1024,
            min_fraction: 0.2,
            max_below: 0.3,
            min_views_above: 0.9,
            seed: 0,
        }
    }
}

/// A plane `normal . p + offset = 0`; `normal` is a unit vector toward the objects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SupportPlane {
    pub normal: [f32; 3],
    pub offset: f32,
    /// Fraction of the cloud within the tolerance of the plane.
    pub inlier_fraction: f32,
    /// Root mean square distance of those points from the plane (how rough the table was
    /// reconstructed).
    pub rms: f32,
}

impl SupportPlane {
    /// The default clearance of a grounding: points lower than this above the plane are taken
    /// for the table (see `GroundParams::support_clearance`).
    pub fn clearance(&self) -> f32 {
        CLEARANCE_RMS * self.rms
    }

    /// Signed height of `p` above the plane.
    pub fn height(&self, p: [f32; 3]) -> f32 {
        let n = self.normal;
        n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + self.offset
    }
}

/// The default clearance in multiples of the plane's rms: measured on the ten held-out seeds
/// (docs/history/benchmarks-log.md, "The support plane"): 1.0 kept table points, 3.0 cut the lowest parts.
pub const CLEARANCE_RMS: f32 = 1.5;

/// Least-squares passes at most.
const REFITS: usize = 8;

fn v(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// The support plane of `points` seen from the camera centres `viewpoints` (see the module
/// header); `default_tolerance` stands in for a tolerance of 0. `None` when no plane passes
/// the tests.
pub fn fit_support_plane(
    points: &[[f32; 3]],
    viewpoints: &[[f32; 3]],
    p: &SupportParams,
    default_tolerance: f32,
) -> Option<SupportPlane> {
    let tol = if p.tolerance > 0.0 {
        p.tolerance
    } else {
        default_tolerance
    } as f64;
    let n = points.len();
    if n < 3 || tol.is_nan() || tol <= 0.0 {
        return None;
    }
    let mut rng = SmallRng::seed_from_u64(p.seed);
    // Counting every point for every plane is the cost; a fixed stride keeps it bounded on
    // large clouds (the refinement below uses every point).
    let step = (n / 20_000).max(1);
    let tol2 = tol * tol;
    let mut best: Option<(f64, Vector3<f64>, f64)> = None;
    for _ in 0..p.iterations {
        let [a, b, c] = [0; 3].map(|_| v(points[rng.random_range(0..n)]));
        let normal = (b - a).cross(&(c - a));
        let len = normal.norm();
        if !len.is_finite() || len < 1e-12 {
            continue;
        }
        let normal = normal / len;
        let offset = -normal.dot(&a);
        // MSAC's cost (Torr & Zisserman 2000): squared distances truncated at the tolerance,
        // so of two planes holding as many points the tighter one wins.
        let cost: f64 = points
            .iter()
            .step_by(step)
            .map(|q| (normal.dot(&v(*q)) + offset).powi(2).min(tol2))
            .sum();
        if best.as_ref().is_none_or(|(k, _, _)| cost < *k) {
            best = Some((cost, normal, offset));
        }
    }
    let (_, mut normal, mut offset) = best?;
    // Least squares over the inliers, again over the inliers of that fit, until their number
    // stops changing (a sample's plane is tilted by the noise of its three points).
    let mut inliers: Vec<Vector3<f64>> = Vec::new();
    for _ in 0..REFITS {
        let next: Vec<Vector3<f64>> = points
            .iter()
            .map(|q| v(*q))
            .filter(|q| (normal.dot(q) + offset).abs() < tol)
            .collect();
        if (next.len() as f64) < p.min_fraction as f64 * n as f64 || next.len() < 3 {
            return None;
        }
        if next.len() == inliers.len() {
            break;
        }
        inliers = next;
        let mean = inliers.iter().sum::<Vector3<f64>>() / inliers.len() as f64;
        let cov = inliers
            .iter()
            .map(|q| (q - mean) * (q - mean).transpose())
            .sum::<Matrix3<f64>>();
        let eig = SymmetricEigen::new(cov);
        let k = eig.eigenvalues.imin();
        normal = eig.eigenvectors.column(k).into_owned();
        offset = -normal.dot(&mean);
    }
    let (mut above, mut below) = (0usize, 0usize);
    for q in points {
        let h = normal.dot(&v(*q)) + offset;
        if h > 3.0 * tol {
            above += 1;
        } else if h < -3.0 * tol {
            below += 1;
        }
    }
    if below > above {
        normal = -normal;
        offset = -offset;
        std::mem::swap(&mut above, &mut below);
    }
    let off = above + below;
    if off > 0 && below as f64 > p.max_below as f64 * off as f64 {
        return None;
    }
    let views_above = viewpoints
        .iter()
        .filter(|c| normal.dot(&v(**c)) + offset > 0.0)
        .count();
    if (views_above as f64) < p.min_views_above as f64 * viewpoints.len() as f64 {
        return None;
    }
    let rms = (inliers
        .iter()
        .map(|q| (normal.dot(q) + offset).powi(2))
        .sum::<f64>()
        / inliers.len() as f64)
        .sqrt();
    Some(SupportPlane {
        normal: [normal.x as f32, normal.y as f32, normal.z as f32],
        offset: offset as f32,
        inlier_fraction: (inliers.len() as f64 / n as f64) as f32,
        rms: rms as f32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1 m table at z = 0.2 sampled every 2 cm, jittered by up to 2 mm, plus `objects`.
    fn table(objects: &[[f32; 3]]) -> Vec<[f32; 3]> {
        let mut pts = Vec::new();
        for i in 0..50 {
            for j in 0..50 {
                let jitter = ((i * 7 + j * 13) % 5) as f32 * 0.001 - 0.002;
                pts.push([i as f32 * 0.02 - 0.5, j as f32 * 0.02 - 0.5, 0.2 + jitter]);
            }
        }
        pts.extend_from_slice(objects);
        pts
    }

    /// 40 points on a vertical segment from 1 cm above the table to `top` above it.
    /// Cameras 1 m above the table at z = 0.2.
    const ABOVE: [[f32; 3]; 3] = [[0.5, 0.0, 1.2], [-0.5, 0.3, 1.2], [0.0, -0.5, 1.0]];

    fn column(x: f32, y: f32, top: f32) -> Vec<[f32; 3]> {
        (0..40)
            .map(|k| [x, y, 0.21 + (top - 0.01) * k as f32 / 39.0])
            .collect()
    }

    #[test]
    fn a_table_is_found_with_its_normal_toward_the_objects() {
        let mut objects = column(0.1, 0.1, 0.1);
        objects.extend(column(-0.2, 0.0, 0.15));
        let pts = table(&objects);
        let plane =
            fit_support_plane(&pts, &ABOVE, &SupportParams::default(), 0.005).expect("a table");
        assert!(plane.normal[2] > 0.999, "{plane:?}");
        assert!((plane.height([0.0, 0.0, 0.2])).abs() < 1e-3, "{plane:?}");
        assert!((plane.height([0.3, -0.2, 0.25]) - 0.05).abs() < 1e-3);
        // At most the 2500 table points of 2580 (the columns start 1 cm up); RANSAC may miss a
        // few corners.
        let table_share = 2500.0 / 2580.0;
        assert!(
            plane.inlier_fraction <= table_share && plane.inlier_fraction > 0.95 * table_share,
            "{plane:?}"
        );
        assert!(plane.rms > 0.0005 && plane.rms < 0.002, "{plane:?}");
    }

    #[test]
    fn the_normal_flips_to_the_side_the_objects_are_on() {
        // The same table upside down: the objects hang beneath z = 0.2.
        let objects: Vec<[f32; 3]> = column(0.1, 0.1, 0.1)
            .into_iter()
            .map(|p| [p[0], p[1], 0.4 - p[2]])
            .collect();
        let pts = table(&objects);
        let below: Vec<[f32; 3]> = ABOVE.iter().map(|c| [c[0], c[1], 0.4 - c[2]]).collect();
        let plane = fit_support_plane(&pts, &below, &SupportParams::default(), 0.005)
            .expect("a table seen from below");
        assert!(plane.normal[2] < -0.999, "{plane:?}");
        assert!(plane.height([0.1, 0.1, 0.15]) > 0.0);
        // Seen from above, the objects hanging under it make it no support.
        assert_eq!(
            fit_support_plane(&pts, &ABOVE, &SupportParams::default(), 0.005),
            None
        );
    }

    #[test]
    fn no_plane_when_it_is_too_small_or_has_points_on_both_sides() {
        // A small square (100 points) under a cube of 512: no plane holds 20 % of the cloud.
        let small: Vec<[f32; 3]> = (0..100)
            .map(|k| [(k % 10) as f32 * 0.01, (k / 10) as f32 * 0.01, 0.0])
            .chain((0..512).map(|k| {
                let (i, j, l) = (k % 8, (k / 8) % 8, k / 64);
                [i as f32 * 0.01, j as f32 * 0.01, 0.05 + l as f32 * 0.01]
            }))
            .collect();
        assert_eq!(
            fit_support_plane(&small, &ABOVE, &SupportParams::default(), 0.003),
            None
        );
        // A table with as much above as below it: a wall or a shelf, not a support.
        let mut both = column(0.1, 0.1, 0.2);
        both.extend(
            column(-0.1, 0.1, 0.2)
                .into_iter()
                .map(|p| [p[0], p[1], 0.4 - p[2]]),
        );
        let pts = table(&both);
        assert_eq!(
            fit_support_plane(&pts, &ABOVE, &SupportParams::default(), 0.005),
            None
        );
        assert_eq!(
            fit_support_plane(&pts[..2], &ABOVE, &SupportParams::default(), 0.005),
            None
        );
    }
}
