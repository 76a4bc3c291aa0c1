//! CLIP image preprocessing, as transformers' `CLIPImageProcessor` (models/clip/
//! image_processing_clip.py): RGB, resize the shortest side to `shortest_edge` with PIL's
//! bicubic filter ([`crate::resample`], [`Filter::Bicubic`]), centre crop
//! (`top = (h - crop) // 2`), scale by 1/255, normalise with the CLIP mean and std.

use std::path::Path;

use image::RgbImage;
use serde::Deserialize;

use crate::error::{io_err, EncoderError, Result};
use crate::resample::{resize, Filter};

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
            resized = resize(img, nw, nh, Filter::Bicubic);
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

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
