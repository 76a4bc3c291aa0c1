//! CLIP image preprocessing, as transformers' `CLIPImageProcessor` (models/clip/
//! image_processing_clip.py): RGB, resize the shortest side to `shortest_edge` with PIL's
//! bicubic filter (Pillow's `ImagingResample`: separable convolution, support scaled with the
//! downscale factor, a = -0.5, 8-bit fixed-point coefficients, horizontal pass then vertical,
//! each rounded to u8), centre crop (`top = (h - crop) // 2`), scale by 1/255, normalise with
//! the CLIP mean and std.

use std::path::Path;

use image::RgbImage;
use serde::Deserialize;

use crate::error::{io_err, EncoderError, Result};

/// CLIP's (OpenAI) normalisation mean.
pub const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
/// CLIP's (OpenAI) normalisation std.
pub const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_6, 0.275_777_1];

/// Preprocessing settings (`preprocessor_config.json`, or CLIP's defaults at the model's size).
#[derive(Debug, Clone)]
pub struct Preprocess {
    /// Target of the shortest side after resizing.
    pub shortest_edge: usize,
    /// Square centre crop size.
    pub crop: usize,
    /// Normalisation mean per channel.
    pub mean: [f32; 3],
    /// Normalisation std per channel.
    pub std: [f32; 3],
}

#[derive(Deserialize)]
struct RawPre {
    size: Option<serde_json::Value>,
    crop_size: Option<serde_json::Value>,
    image_mean: Option<[f32; 3]>,
    image_std: Option<[f32; 3]>,
}

fn size_of(v: &serde_json::Value) -> Option<usize> {
    if let Some(n) = v.as_u64() {
        return Some(n as usize);
    }
    for k in ["shortest_edge", "height", "width"] {
        if let Some(n) = v.get(k).and_then(|x| x.as_u64()) {
            return Some(n as usize);
        }
    }
    None
}

impl Preprocess {
    /// CLIP defaults at `image_size`.
    pub fn clip(image_size: usize) -> Self {
        Self {
            shortest_edge: image_size,
            crop: image_size,
            mean: CLIP_MEAN,
            std: CLIP_STD,
        }
    }

    /// `preprocessor_config.json` in `dir` if present, else CLIP defaults at `image_size`.
    pub fn from_model_dir(dir: &Path, image_size: usize) -> Result<Self> {
        let p = dir.join("preprocessor_config.json");
        let mut out = Self::clip(image_size);
        if !p.is_file() {
            return Ok(out);
        }
        let s = std::fs::read_to_string(&p).map_err(io_err(&p))?;
        let raw: RawPre = serde_json::from_str(&s).map_err(|e| EncoderError::Json {
            path: p.clone(),
            msg: e.to_string(),
        })?;
        if let Some(n) = raw.size.as_ref().and_then(size_of) {
            out.shortest_edge = n;
        }
        if let Some(n) = raw.crop_size.as_ref().and_then(size_of) {
            out.crop = n;
        }
        if let Some(m) = raw.image_mean {
            out.mean = m;
        }
        if let Some(s) = raw.image_std {
            out.std = s;
        }
        if out.crop == 0 || out.shortest_edge < out.crop {
            return Err(EncoderError::Config(format!(
                "{}: crop {} larger than resize {}",
                p.display(),
                out.crop,
                out.shortest_edge
            )));
        }
        Ok(out)
    }

    /// Resize + crop + normalise to CHW f32 (`crop x crop`), appended to `out`.
    pub fn apply(&self, img: &RgbImage, out: &mut Vec<f32>) {
        let (w, h) = (img.width() as usize, img.height() as usize);
        // transformers: new_long = int(size * long / short), in floating point
        let se = self.shortest_edge;
        let (nw, nh) = if w <= h {
            (se, (se as f64 * h as f64 / w as f64) as usize)
        } else {
            ((se as f64 * w as f64 / h as f64) as usize, se)
        };
        let resized;
        let src = if (nw, nh) == (w, h) {
            img
        } else {
            resized = resize_bicubic_pil(img, nw, nh);
            &resized
        };
        let top = (nh - self.crop) / 2;
        let left = (nw - self.crop) / 2;
        normalize_into(
            src, left, top, self.crop, self.crop, &self.mean, &self.std, out,
        );
    }
}

/// Write the `cw x ch` region at (`left`, `top`) of `img` as normalised CHW f32, appended.
pub fn normalize_into(
    img: &RgbImage,
    left: usize,
    top: usize,
    cw: usize,
    ch: usize,
    mean: &[f32; 3],
    std: &[f32; 3],
    out: &mut Vec<f32>,
) {
    let start = out.len();
    out.resize(start + 3 * cw * ch, 0.0);
    normalize_to_slice(img, left, top, cw, ch, mean, std, &mut out[start..]);
}

/// As [`normalize_into`], into a slice of exactly `3 * cw * ch` values.
pub fn normalize_to_slice(
    img: &RgbImage,
    left: usize,
    top: usize,
    cw: usize,
    ch: usize,
    mean: &[f32; 3],
    std: &[f32; 3],
    dst: &mut [f32],
) {
    let raw = img.as_raw();
    let w = img.width() as usize;
    let plane = cw * ch;
    for c in 0..3 {
        let (m, s) = (mean[c], std[c]);
        for (r, y) in (top..top + ch).enumerate() {
            let row = &raw[(y * w + left) * 3..(y * w + left + cw) * 3];
            let o = &mut dst[c * plane + r * cw..c * plane + (r + 1) * cw];
            for (d, px) in o.iter_mut().zip(row.chunks_exact(3)) {
                let v = (px[c] as f64 * (1.0 / 255.0)) as f32;
                *d = (v - m) / s;
            }
        }
    }
}

/// Load an image file as RGB (alpha dropped, as PIL's `convert("RGB")`).
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    let img = image::open(path).map_err(|e| EncoderError::Image {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    Ok(img.to_rgb8())
}

const PRECISION_BITS: u32 = 32 - 8 - 2;

fn bicubic_filter(x: f64) -> f64 {
    let a = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc`: per output index, the first input
/// index and integer weights.
fn coeffs(in_size: usize, out_size: usize) -> (Vec<(usize, usize)>, Vec<i32>, usize) {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let mut bounds = Vec::with_capacity(out_size);
    let mut k = vec![0i32; out_size * ksize];
    let mut kf = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        let xmin = ((center - support + 0.5) as i64).max(0) as usize; // C truncation
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize - xmin;
        let mut ww = 0.0;
        for x in 0..xmax {
            let w = bicubic_filter((x as f64 + xmin as f64 - center + 0.5) * ss);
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

#[inline]
fn clip8(v: i32) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resize an RGB image exactly as Pillow's `Image.resize(size, Image.BICUBIC)` does.
pub fn resize_bicubic_pil(img: &RgbImage, out_w: usize, out_h: usize) -> RgbImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let src = img.as_raw();
    // horizontal pass
    let tmp: Vec<u8> = if out_w == w {
        src.clone()
    } else {
        let (b, k, ks) = coeffs(w, out_w);
        let mut t = vec![0u8; out_w * h * 3];
        for y in 0..h {
            for xx in 0..out_w {
                let (xmin, xmax) = b[xx];
                let kk = &k[xx * ks..xx * ks + xmax];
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
    // vertical pass
    let out: Vec<u8> = if out_h == h {
        tmp
    } else {
        let (b, k, ks) = coeffs(h, out_h);
        let mut o = vec![0u8; out_w * out_h * 3];
        for yy in 0..out_h {
            let (ymin, ymax) = b[yy];
            let kk = &k[yy * ks..yy * ks + ymax];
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
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn identity_and_constant() {
        let img = RgbImage::from_fn(7, 5, |x, y| image::Rgb([(x * 30) as u8, (y * 40) as u8, 9]));
        let same = resize_bicubic_pil(&img, 7, 5);
        assert_eq!(same.as_raw(), img.as_raw());
        let flat = RgbImage::from_pixel(13, 9, image::Rgb([200, 17, 90]));
        for (w, h) in [(5, 4), (40, 31)] {
            let r = resize_bicubic_pil(&flat, w, h);
            assert!(r.pixels().all(|p| p.0 == [200, 17, 90]));
        }
    }

    #[test]
    fn crop_geometry() {
        let p = Preprocess::clip(4);
        let img = RgbImage::from_fn(4, 6, |_, y| image::Rgb([(y * 50) as u8, 0, 0]));
        let mut v = Vec::new();
        p.apply(&img, &mut v);
        assert_eq!(v.len(), 3 * 16);
        // top = (6 - 4) / 2 = 1, so the first row is image row 1 (value 50)
        let expect = ((50.0f64 / 255.0) as f32 - CLIP_MEAN[0]) / CLIP_STD[0];
        assert!((v[0] - expect).abs() < 1e-6);
    }
}
