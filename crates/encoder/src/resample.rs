//! The one image resampler of the encoders: Pillow's `Image.resize` (`ImagingResample`,
//! libImaging/Resample.c) for 8-bit RGB, bit for bit. A separable convolution, horizontal pass
//! then vertical, each rounded and clamped to u8; the filter's support is scaled with the
//! downscale factor (so downscaling averages, as an antialiasing filter), and each output's
//! weights are normalised to sum 1 and turned into fixed-point integers with
//! [`PRECISION_BITS`] fractional bits (`precompute_coeffs` + `normalize_coeffs_8bpc`).
//!
//! Two filters are used: [`Filter::Bicubic`] (a = -0.5), by CLIP's preprocessing
//! (transformers' `CLIPImageProcessor` resizes with PIL's bicubic), and [`Filter::Bilinear`]
//! (the triangle filter), by SAM's `ResizeLongestSide` (torchvision's `resize` of a PIL image).

use image::RgbImage;

/// Fractional bits of the fixed-point weights (Pillow's `PRECISION_BITS`, `32 - 8 - 2`).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// A resampling filter of Pillow's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filter {
    /// `Image.BICUBIC`: the cubic convolution kernel with a = -0.5, support 2.
    Bicubic,
    /// `Image.BILINEAR`: the triangle filter, support 1.
    Bilinear,
}

impl Filter {
    /// Half width of the kernel at scale 1.
    fn support(self) -> f64 {
        match self {
            Filter::Bicubic => 2.0,
            Filter::Bilinear => 1.0,
        }
    }

    /// The kernel's value at `x` (in input pixels at scale 1).
    fn eval(self, x: f64) -> f64 {
        let x = x.abs();
        match self {
            Filter::Bicubic => {
                let a = -0.5;
                if x < 1.0 {
                    ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
                } else if x < 2.0 {
                    (((x - 5.0) * x + 8.0) * x - 4.0) * a
                } else {
                    0.0
                }
            }
            Filter::Bilinear => {
                if x < 1.0 {
                    1.0 - x
                } else {
                    0.0
                }
            }
        }
    }
}

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc` for one axis: per output index, the
/// first input index and the number of taps, the integer weights (`ksize` per output, row-major)
/// and `ksize`.
fn coeffs(
    filter: Filter,
    in_size: usize,
    out_size: usize,
) -> (Vec<(usize, usize)>, Vec<i32>, usize) {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filter.support() * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let mut bounds = Vec::with_capacity(out_size);
    let mut k = vec![0i32; out_size * ksize];
    let mut kf = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        let xmin = ((center - support + 0.5) as i64).max(0) as usize; // C truncation
        let xmax = (((center + support + 0.5) as i64).min(in_size as i64) as usize)
            .saturating_sub(xmin)
            .min(ksize);
        let mut ww = 0.0;
        for x in 0..xmax {
            let w = filter.eval((x as f64 + xmin as f64 - center + 0.5) * ss);
            kf[x] = w;
            ww += w;
        }
        for x in 0..xmax {
            let v = if ww != 0.0 { kf[x] / ww } else { kf[x] };
            let s = v * (1u32 << PRECISION_BITS) as f64;
            k[xx * ksize + x] = if v < 0.0 {
                (-0.5 + s) as i32
            } else {
                (0.5 + s) as i32
            };
        }
        bounds.push((xmin, xmax));
    }
    (bounds, k, ksize)
}

/// A fixed-point sum back to u8, clamped.
#[inline]
fn clip8(v: i32) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes an RGB image exactly as Pillow's `Image.resize((out_w, out_h), filter)` does. An
/// axis whose size does not change is copied, not filtered (as Pillow).
pub fn resize(img: &RgbImage, out_w: usize, out_h: usize, filter: Filter) -> RgbImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let src = img.as_raw();
    // Horizontal pass.
    let tmp: Vec<u8> = if out_w == w {
        src.clone()
    } else {
        let (b, k, ks) = coeffs(filter, w, out_w);
        let mut t = vec![0u8; out_w * h * 3];
        for y in 0..h {
            for xx in 0..out_w {
                let (xmin, xn) = b[xx];
                let kk = &k[xx * ks..xx * ks + xn];
                for c in 0..3 {
                    let mut ss: i32 = 1 << (PRECISION_BITS - 1);
                    for (x, &kv) in kk.iter().enumerate() {
                        ss += src[(y * w + xmin + x) * 3 + c] as i32 * kv;
                    }
                    t[(y * out_w + xx) * 3 + c] = clip8(ss);
                }
            }
        }
        t
    };
    // Vertical pass.
    let out: Vec<u8> = if out_h == h {
        tmp
    } else {
        let (b, k, ks) = coeffs(filter, h, out_h);
        let mut o = vec![0u8; out_w * out_h * 3];
        for yy in 0..out_h {
            let (ymin, yn) = b[yy];
            let kk = &k[yy * ks..yy * ks + yn];
            for x in 0..out_w {
                for c in 0..3 {
                    let mut ss: i32 = 1 << (PRECISION_BITS - 1);
                    for (y, &kv) in kk.iter().enumerate() {
                        ss += tmp[((ymin + y) * out_w + x) * 3 + c] as i32 * kv;
                    }
                    o[(yy * out_w + x) * 3 + c] = clip8(ss);
                }
            }
        }
        o
    };
    RgbImage::from_raw(out_w as u32, out_h as u32, out).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_and_constant() {
        let img = RgbImage::from_fn(7, 5, |x, y| image::Rgb([(x * 30) as u8, (y * 40) as u8, 9]));
        let flat = RgbImage::from_pixel(13, 9, image::Rgb([200, 17, 90]));
        for filter in [Filter::Bicubic, Filter::Bilinear] {
            let same = resize(&img, 7, 5, filter);
            assert_eq!(same.as_raw(), img.as_raw());
            for (w, h) in [(5, 4), (40, 31), (13, 9)] {
                let r = resize(&flat, w, h, filter);
                assert_eq!((r.width(), r.height()), (w as u32, h as u32));
                assert!(r.pixels().all(|p| p.0 == [200, 17, 90]));
            }
        }
    }
}
