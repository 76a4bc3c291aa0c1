//! Image-quality metrics, with the conventions of the NeRF literature: PSNR from the mean
//! squared error over all pixels and channels of images in `[0, 1]`; SSIM (Wang et al. 2004)
//! with an 11x11 Gaussian window of sigma 1.5, K1 = 0.01, K2 = 0.03, "valid" filtering,
//! computed per channel and averaged (as in the NeRF / mip-NeRF evaluation code).

/// PSNR in dB of `a` against `b` (pixels as RGB triples in `[0, 1]`).
pub fn psnr(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    psnr_from_mse(mse(a, b))
}

pub fn mse(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    assert_eq!(a.len(), b.len(), "images of different sizes");
    let s: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|c| ((p[c] - q[c]) as f64).powi(2)).sum::<f64>())
        .sum();
    s / (3 * a.len().max(1)) as f64
}

pub fn psnr_from_mse(mse: f64) -> f64 {
    -10.0 * mse.max(1e-20).log10()
}

/// Mean SSIM of two `w x h` RGB images.
pub fn ssim(a: &[[f32; 3]], b: &[[f32; 3]], w: usize, h: usize) -> f64 {
    assert_eq!(a.len(), w * h);
    assert_eq!(b.len(), w * h);
    const R: usize = 5;
    let sigma = 1.5f64;
    let mut k = [0.0f64; 2 * R + 1];
    for (i, v) in k.iter_mut().enumerate() {
        let x = i as f64 - R as f64;
        *v = (-0.5 * x * x / (sigma * sigma)).exp();
    }
    let s: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    if w < 2 * R + 1 || h < 2 * R + 1 {
        return f64::NAN;
    }
    let (ow, oh) = (w - 2 * R, h - 2 * R);
    let blur = |img: &[f64]| -> Vec<f64> {
        // Separable valid convolution: rows then columns.
        let mut tmp = vec![0.0; ow * h];
        for y in 0..h {
            for x in 0..ow {
                tmp[y * ow + x] = (0..2 * R + 1).map(|i| k[i] * img[y * w + x + i]).sum();
            }
        }
        let mut out = vec![0.0; ow * oh];
        for y in 0..oh {
            for x in 0..ow {
                out[y * ow + x] = (0..2 * R + 1).map(|i| k[i] * tmp[(y + i) * ow + x]).sum();
            }
        }
        out
    };
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let mut total = 0.0;
    for c in 0..3 {
        let x: Vec<f64> = a.iter().map(|p| p[c] as f64).collect();
        let y: Vec<f64> = b.iter().map(|p| p[c] as f64).collect();
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
        let (mx, my, sxx, syy, sxy) = (blur(&x), blur(&y), blur(&xx), blur(&yy), blur(&xy));
        let mut acc = 0.0;
        for i in 0..ow * oh {
            let (vx, vy) = (
                (sxx[i] - mx[i] * mx[i]).max(0.0),
                (syy[i] - my[i] * my[i]).max(0.0),
            );
            let cov = sxy[i] - mx[i] * my[i];
            acc += ((2.0 * mx[i] * my[i] + c1) * (2.0 * cov + c2))
                / ((mx[i] * mx[i] + my[i] * my[i] + c1) * (vx + vy + c2));
        }
        total += acc / (ow * oh) as f64;
    }
    total / 3.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_hand_computed() {
        let a = vec![[0.0f32; 3]; 4];
        let mut b = a.clone();
        b[0] = [0.2, 0.2, 0.2];
        // mse = 0.04 * 3 / 12 = 0.01 -> 20 dB
        assert!((psnr(&a, &b) - 20.0).abs() < 1e-4);
    }

    #[test]
    fn ssim_identity_and_degradation() {
        let (w, h) = (32, 24);
        let img: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                [
                    (x / w as f32),
                    (y / h as f32),
                    ((x * 0.3).sin() * 0.5 + 0.5),
                ]
            })
            .collect();
        assert!((ssim(&img, &img, w, h) - 1.0).abs() < 1e-9);
        // A constant offset keeps structure: SSIM drops only through the luminance term.
        let shifted: Vec<[f32; 3]> = img.iter().map(|p| p.map(|v| v * 0.5)).collect();
        let s = ssim(&img, &shifted, w, h);
        assert!(s < 0.99 && s > 0.3, "{s}");
    }
}
