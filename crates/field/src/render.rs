//! Volume rendering as pure functions (emission-absorption model of Max 1995, discretised as in
//! NeRF, Mildenhall et al. 2020): `alpha_i = 1 - exp(-sigma_i * delta_i)`,
//! `T_i = prod_{j<i} (1 - alpha_j)`, `w_i = T_i * alpha_i`, `C = sum_i w_i c_i + T_N * bg`.
//!
//! The fused per-ray kernels of [`crate::rgb`] inline the same arithmetic; these functions are the
//! readable reference they are tested against.

/// Weights `w_i = T_i alpha_i` and the transmittance left after the last sample.
pub fn weights(alphas: &[f32]) -> (Vec<f32>, f32) {
    let mut t = 1.0f32;
    let w = alphas
        .iter()
        .map(|&a| {
            let w = t * a;
            t *= 1.0 - a;
            w
        })
        .collect();
    (w, t)
}

/// Composites per-sample values (colours, features, ...) of width `D` over a background.
pub fn composite<const D: usize>(
    alphas: &[f32],
    values: &[[f32; D]],
    background: [f32; D],
) -> [f32; D] {
    let (w, t_end) = weights(alphas);
    let mut out = background.map(|b| b * t_end);
    for (wi, v) in w.iter().zip(values) {
        for c in 0..D {
            out[c] += wi * v[c];
        }
    }
    out
}

/// Gradients of `L` through [`composite`], given `dl_dout`: returns `(dL/dalpha_i, dL/dvalue_i)`.
///
/// Uses the back-to-front recurrence `B_i = alpha_i v_i + (1 - alpha_i) B_{i+1}`, `B_N = bg`,
/// for which `out = B_0` and `d out / d alpha_i = T_i (v_i - B_{i+1})`: no division by
/// `1 - alpha`, so it stays exact for opaque samples.
pub fn composite_backward<const D: usize>(
    alphas: &[f32],
    values: &[[f32; D]],
    background: [f32; D],
    dl_dout: [f32; D],
) -> (Vec<f32>, Vec<[f32; D]>) {
    let n = alphas.len();
    let mut trans = Vec::with_capacity(n);
    let mut t = 1.0f32;
    for &a in alphas {
        trans.push(t);
        t *= 1.0 - a;
    }
    let mut d_alpha = vec![0.0; n];
    let mut d_value = vec![[0.0; D]; n];
    let mut behind = background;
    for i in (0..n).rev() {
        let mut da = 0.0;
        for c in 0..D {
            da += dl_dout[c] * trans[i] * (values[i][c] - behind[c]);
            d_value[i][c] = dl_dout[c] * trans[i] * alphas[i];
            behind[c] = alphas[i] * values[i][c] + (1.0 - alphas[i]) * behind[c];
        }
        d_alpha[i] = da;
    }
    (d_alpha, d_value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_hand_computed() {
        let (w, t) = weights(&[0.5, 0.5, 1.0, 0.3]);
        assert_eq!(w, vec![0.5, 0.25, 0.25, 0.0]);
        assert_eq!(t, 0.0);
        let (w, t) = weights(&[0.2, 0.25]);
        assert!((w[0] - 0.2).abs() < 1e-7 && (w[1] - 0.2).abs() < 1e-7);
        assert!((t - 0.6).abs() < 1e-7);
    }

    #[test]
    fn composite_hand_computed() {
        // 0.2 * red + 0.8 * 0.25 * green + 0.6 * white
        let c = composite(&[0.2, 0.25], &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [1.0; 3]);
        assert!(
            (c[0] - 0.8).abs() < 1e-6 && (c[1] - 0.8).abs() < 1e-6 && (c[2] - 0.6).abs() < 1e-6,
            "{c:?}"
        );
    }

    #[test]
    fn composite_backward_matches_finite_differences() {
        let alphas = [0.3f32, 0.6, 0.99, 0.5];
        let values = [[0.1f32, 0.7], [0.9, 0.2], [0.4, 0.4], [0.0, 1.0]];
        let bg = [1.0f32, 0.5];
        let g = [0.7f32, -1.3];
        let loss = |a: &[f32], v: &[[f32; 2]]| {
            let o = composite(a, v, bg);
            (g[0] * o[0] + g[1] * o[1]) as f64
        };
        let (da, dv) = composite_backward(&alphas, &values, bg, g);
        let h = 1e-3f32;
        for i in 0..alphas.len() {
            let mut p = alphas;
            p[i] += h;
            let mut m = alphas;
            m[i] -= h;
            let fd = (loss(&p, &values) - loss(&m, &values)) / (2.0 * h as f64);
            assert!(
                (fd - da[i] as f64).abs() < 1e-3,
                "alpha {i}: fd {fd} vs {}",
                da[i]
            );
            for c in 0..2 {
                let mut p = values;
                p[i][c] += h;
                let mut m = values;
                m[i][c] -= h;
                let fd = (loss(&alphas, &p) - loss(&alphas, &m)) / (2.0 * h as f64);
                assert!((fd - dv[i][c] as f64).abs() < 1e-3);
            }
        }
    }
}
