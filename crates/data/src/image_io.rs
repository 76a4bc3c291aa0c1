//! Image loading: RGBA composited on a background colour, optional integer downscale with an
//! area (box) filter applied after compositing (i.e. on premultiplied colour).

use std::path::Path;

use crate::{DataError, Result};

/// Linear-memory RGB image, row-major, values in `[0, 1]` (sRGB-encoded, as stored).
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height` pixels, row-major.
    pub pixels: Vec<[f32; 3]>,
}

impl RgbImage {
    pub fn get(&self, x: u32, y: u32) -> [f32; 3] {
        self.pixels[(y * self.width + x) as usize]
    }

    /// Saves as 8-bit sRGB PNG (values clamped to `[0, 1]`).
    /// 8 bits per channel, values clamped to `[0, 1]` and rounded.
    pub fn to_rgb8(&self) -> image::RgbImage {
        let mut out = image::RgbImage::new(self.width, self.height);
        for (o, p) in out.pixels_mut().zip(&self.pixels) {
            *o = image::Rgb(p.map(quantize8));
        }
        out
    }
}

/// A `[0, 1]` value as 8 bits: clamped, then rounded.
pub fn quantize8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Premultiplied RGBA image (`rgb * alpha`, `alpha`), row-major, area-downscaled.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbaImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[f32; 4]>,
}

/// Loads `path` as premultiplied RGBA downsampled by `downscale` with a box filter
/// (compositing on a background `bg` afterwards gives exactly [`load_rgb`] with `bg`).
pub fn load_rgba(path: &Path, downscale: u32) -> Result<RgbaImage> {
    let img = open(path)?;
    let rgba = img.to_rgba32f();
    let (w, h) = rgba.dimensions();
    let k = check_downscale(path, w, h, downscale)?;
    let (ow, oh) = (w / k, h / k);
    let raw = rgba.as_raw();
    let inv = 1.0 / (k * k) as f32;
    let mut pixels = Vec::with_capacity((ow * oh) as usize);
    for oy in 0..oh {
        for ox in 0..ow {
            let mut acc = [0.0f32; 4];
            for dy in 0..k {
                for dx in 0..k {
                    let i = (((oy * k + dy) * w + ox * k + dx) * 4) as usize;
                    let a = raw[i + 3];
                    for c in 0..3 {
                        acc[c] += raw[i + c] * a;
                    }
                    acc[3] += a;
                }
            }
            pixels.push(acc.map(|v| v * inv));
        }
    }
    Ok(RgbaImage {
        width: ow,
        height: oh,
        pixels,
    })
}

fn open(path: &Path) -> Result<image::DynamicImage> {
    image::open(path).map_err(|e| image_error(path, e))
}

/// Maps an `image` error to [`DataError`] naming `path`.
pub(crate) fn image_error(path: &Path, e: image::ImageError) -> DataError {
    match e {
        image::ImageError::IoError(cause) => DataError::Io {
            path: path.to_path_buf(),
            cause,
        },
        other => DataError::Image {
            path: path.to_path_buf(),
            message: other.to_string(),
        },
    }
}

fn check_downscale(path: &Path, w: u32, h: u32, downscale: u32) -> Result<u32> {
    let k = downscale.max(1);
    if w / k == 0 || h / k == 0 {
        return Err(DataError::Image {
            path: path.to_path_buf(),
            message: format!("{w}x{h} image is smaller than the downscale factor {k}"),
        });
    }
    Ok(k)
}

/// Loads `path`, composites alpha over `background`, and downsamples by `downscale` (>= 1)
/// with a `k x k` box filter (the output is `floor(w / k) x floor(h / k)`).
pub fn load_rgb(path: &Path, background: [f32; 3], downscale: u32) -> Result<RgbImage> {
    let rgba = load_rgba(path, downscale)?;
    let pixels = rgba
        .pixels
        .iter()
        .map(|p| [0, 1, 2].map(|c| p[c] + (1.0 - p[3]) * background[c]))
        .collect();
    Ok(RgbImage {
        width: rgba.width,
        height: rgba.height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composite_and_area_downscale() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("a.png");
        // 2x2: opaque red, transparent, half-transparent black, opaque white.
        let mut img = image::RgbaImage::new(2, 2);
        img.put_pixel(0, 0, image::Rgba([255, 0, 0, 255]));
        img.put_pixel(1, 0, image::Rgba([0, 255, 0, 0]));
        img.put_pixel(0, 1, image::Rgba([0, 0, 0, 255]));
        img.put_pixel(1, 1, image::Rgba([255, 255, 255, 255]));
        img.save(&path).expect("save");
        let full = load_rgb(&path, [1.0; 3], 1).expect("load");
        assert_eq!(full.get(0, 0), [1.0, 0.0, 0.0]);
        assert_eq!(
            full.get(1, 0),
            [1.0, 1.0, 1.0],
            "transparent becomes background"
        );
        let half = load_rgb(&path, [1.0; 3], 2).expect("load");
        assert_eq!((half.width, half.height), (1, 1));
        let p = half.get(0, 0);
        // mean of red, white, black, white
        assert!(
            (p[0] - 0.75).abs() < 1e-6 && (p[1] - 0.5).abs() < 1e-6 && (p[2] - 0.5).abs() < 1e-6
        );
    }

    #[test]
    fn unreadable_image_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bad.png");
        std::fs::write(&path, b"not a png").expect("write");
        let err = load_rgb(&path, [1.0; 3], 1).expect_err("must fail");
        assert!(err.to_string().contains("bad.png"), "{err}");
        let err = load_rgb(&dir.path().join("missing.png"), [1.0; 3], 1).expect_err("must fail");
        assert!(err.to_string().contains("missing.png"), "{err}");
    }
}
