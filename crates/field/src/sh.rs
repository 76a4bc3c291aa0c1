//! Real spherical harmonics up to degree 2, the view-dependent colour basis of Plenoxels
//! (Fridovich-Keil et al., "Plenoxels: Radiance Fields without Neural Networks", CVPR 2022).
//! Constants and sign conventions follow the common graphics definition (as in svox2 and 3DGS).

use glam::Vec3;

const C0: f32 = 0.282_094_8;
const C1: f32 = 0.488_602_5;
const C2: [f32; 5] = [
    1.092_548_4,
    -1.092_548_4,
    0.315_391_57,
    -1.092_548_4,
    0.546_274_2,
];

/// Number of basis functions of degree `d` (`(d + 1)^2`).
pub const fn basis_len(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// Fills `out` with the first `N` basis values for the unit direction `d` (`N` in 1, 4, 9).
#[inline(always)]
pub fn eval<const N: usize>(d: Vec3, out: &mut [f32; N]) {
    out[0] = C0;
    if N > 1 {
        out[1] = -C1 * d.y;
        out[2] = C1 * d.z;
        out[3] = -C1 * d.x;
    }
    if N > 4 {
        let (x, y, z) = (d.x, d.y, d.z);
        out[4] = C2[0] * x * y;
        out[5] = C2[1] * y * z;
        out[6] = C2[2] * (2.0 * z * z - x * x - y * y);
        out[7] = C2[3] * x * z;
        out[8] = C2[4] * (x * x - y * y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Monte-Carlo orthonormality on the sphere: E[Y_i Y_j] * 4 pi = delta_ij.
    #[test]
    fn basis_is_orthonormal() {
        let n = 200_000;
        let mut gram = [[0.0f64; 9]; 9];
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for i in 0..n {
            // Fibonacci sphere: near-uniform directions.
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            let d = Vec3::new((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32);
            let mut y = [0.0f32; 9];
            eval::<9>(d, &mut y);
            for a in 0..9 {
                for b in 0..9 {
                    gram[a][b] += (y[a] * y[b]) as f64;
                }
            }
        }
        for a in 0..9 {
            for b in 0..9 {
                let v = gram[a][b] / n as f64 * 4.0 * std::f64::consts::PI;
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 2e-3, "gram[{a}][{b}] = {v}");
            }
        }
    }
}
