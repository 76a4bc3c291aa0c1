//! Smoothness prior of the grids: a squared total-variation (Laplacian) term over the 6-neighbour
//! edges of the grid, applied sparsely to the points a batch touched (Plenoxels: Fridovich-Keil
//! et al., "Plenoxels: Radiance Fields without Neural Networks", CVPR 2022, Sec. 3.5, which
//! regularises density and SH coefficients with TV on a sampled subset of voxels).
//!
//! The prior is `L = (w / 2) * sum over grid edges (i, j) of |x_i - x_j|^2`, with `x` a
//! per-point vector of `stride` channels. Its gradient at point `i` is
//! `w * sum_{j in N6(i)} (x_i - x_j)` (points on the grid's faces have fewer neighbours). Only
//! the touched points get it, so points no ray sees are left alone, as in Plenoxels.

use crate::grid::GridGeom;

/// Adds `weight * sum_{j in N6(i)} (x_i - x_j)` to `out` for every point `i` of `idx`.
/// `values` holds `stride` channels per point of `geom`; `out` holds the same layout for the
/// points from `lo` on (a slice of a gradient buffer split at point boundaries), and every index
/// of `idx` is at least `lo` and inside `out`.
pub fn add_laplacian_grad(
    geom: &GridGeom,
    values: &[f32],
    stride: usize,
    idx: &[u32],
    lo: usize,
    weight: f32,
    out: &mut [f32],
) {
    if weight == 0.0 {
        return;
    }
    let [nx, ny, nz] = geom.res;
    let (sj, si) = (nz, ny * nz);
    for &p in idx {
        let p = p as usize;
        let [i, j, k] = geom.unflatten(p);
        let neighbours = [
            (i > 0).then(|| p - si),
            (i + 1 < nx).then(|| p + si),
            (j > 0).then(|| p - sj),
            (j + 1 < ny).then(|| p + sj),
            (k > 0).then(|| p - 1),
            (k + 1 < nz).then(|| p + 1),
        ];
        let xi = &values[p * stride..(p + 1) * stride];
        let o = &mut out[(p - lo) * stride..(p - lo + 1) * stride];
        for q in neighbours.into_iter().flatten() {
            let xq = &values[q * stride..(q + 1) * stride];
            for c in 0..stride {
                o[c] += weight * (xi[c] - xq[c]);
            }
        }
    }
}

/// The prior itself over the whole grid (for tests and diagnostics):
/// `(w / 2) * sum over edges of |x_i - x_j|^2`.
pub fn laplacian_energy(geom: &GridGeom, values: &[f32], stride: usize, weight: f32) -> f64 {
    let [nx, ny, nz] = geom.res;
    let mut e = 0.0f64;
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                let p = geom.index(i, j, k);
                for (ok, q) in [
                    (i + 1 < nx, geom.index(i + 1, j, k)),
                    (j + 1 < ny, geom.index(i, j + 1, k)),
                    (k + 1 < nz, geom.index(i, j, k + 1)),
                ] {
                    if !ok {
                        continue;
                    }
                    for c in 0..stride {
                        let d = (values[p * stride + c] - values[q * stride + c]) as f64;
                        e += d * d;
                    }
                }
            }
        }
    }
    0.5 * weight as f64 * e
}

#[cfg(test)]
mod tests {
    use super::*;
    use clipgrasp_core::Aabb;
    use glam::Vec3;

    fn geom(res: [usize; 3]) -> GridGeom {
        let max = Vec3::new(
            res[0] as f32 - 1.0,
            res[1] as f32 - 1.0,
            res[2] as f32 - 1.0,
        );
        GridGeom {
            aabb: Aabb::new(Vec3::ZERO, max),
            res,
            voxel: 1.0,
        }
    }

    #[test]
    fn gradient_by_hand_on_a_line() {
        // 3 x 1 x 1 points with values 0, 1, 3: the middle point has neighbours 0 and 3,
        // gradient w * ((1 - 0) + (1 - 3)) = -w; the ends: w * (0 - 1) and w * (3 - 1).
        let g = geom([3, 1, 1]);
        let v = [0.0, 1.0, 3.0];
        let mut out = [0.0f32; 3];
        add_laplacian_grad(&g, &v, 1, &[0, 1, 2], 0, 0.5, &mut out);
        assert_eq!(out, [-0.5, -0.5, 1.0]);
        // energy: 0.5 * 0.5 * (1 + 4)
        assert!((laplacian_energy(&g, &v, 1, 0.5) - 1.25).abs() < 1e-12);
    }

    #[test]
    fn gradient_matches_finite_differences_of_the_energy() {
        let g = geom([3, 4, 5]);
        let stride = 2;
        let n = g.len() * stride;
        let v: Vec<f32> = (0..n).map(|i| ((i * 37 % 11) as f32 * 0.3).sin()).collect();
        let all: Vec<u32> = (0..g.len() as u32).collect();
        let w = 0.7;
        let mut grad = vec![0.0f32; n];
        add_laplacian_grad(&g, &v, stride, &all, 0, w, &mut grad);
        for t in [0, 5, 17, 33, 59, n - 1] {
            let h = 1e-2f32;
            let mut a = v.clone();
            a[t] += h;
            let mut b = v.clone();
            b[t] -= h;
            let fd = (laplacian_energy(&g, &a, stride, w) - laplacian_energy(&g, &b, stride, w))
                / (2.0 * h as f64);
            assert!(
                (fd - grad[t] as f64).abs() < 1e-3,
                "channel value {t}: finite difference {fd}, analytic {}",
                grad[t]
            );
        }
    }

    #[test]
    fn only_touched_points_of_a_slice_get_a_gradient() {
        let g = geom([2, 2, 2]);
        let v: Vec<f32> = (0..8).map(|i| i as f32).collect();
        // a buffer slice covering points 4..8, one touched point (7)
        let mut out = [0.0f32; 4];
        add_laplacian_grad(&g, &v, 1, &[7], 4, 1.0, &mut out);
        // point 7 = (1, 1, 1): neighbours 3, 5, 6 -> (7-3) + (7-5) + (7-6) = 7
        assert_eq!(out, [0.0, 0.0, 0.0, 7.0]);
    }
}
