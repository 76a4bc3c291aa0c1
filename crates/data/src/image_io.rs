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
    pub fn save_png(&self, path: &Path) -> std::result::Result<(), image::ImageError> {
        let mut out = image::RgbImage::new(self.width, self.height);
        for (o, p) in out.pixels_mut().zip(&self.pixels) {
            *o = image::Rgb(p.map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8));
        }
        out.save(path)
    }
}

/// Loads `path`, composites alpha over `background`, and downsamples by `downscale` (>= 1)
/// with a `k x k` box filter (the output is `floor(w / k) x floor(h / k)`).
pub fn load_rgb(path: &Path, background: [f32; 3], downscale: u32) -> Result<RgbImage> {
    let img = image::open(path).map_err(|e| match e {
        image::ImageError::IoError(source) => DataError::Io {
            path: path.to_path_buf(),
            source,
        },
        other => DataError::Image {
            path: path.to_path_buf(),
            message: other.to_string(),
        },
    })?;
    let rgba = img.to_rgba32f();
    let (w, h) = rgba.dimensions();
    let k = downscale.max(1);
    let (ow, oh) = (w / k, h / k);
    if ow == 0 || oh == 0 {
        return Err(DataError::Image {
            path: path.to_path_buf(),
            message: format!("{w}x{h} image is smaller than the downscale factor {k}"),
        });
    }
    let raw = rgba.as_raw();
    let composite = |x: u32, y: u32| -> [f32; 3] {
        let i = ((y * w + x) * 4) as usize;
        let a = raw[i + 3];
        [0, 1, 2].map(|c| raw[i + c] * a + background[c] * (1.0 - a))
    };
    let inv = 1.0 / (k * k) as f32;
    let mut pixels = Vec::with_capacity((ow * oh) as usize);
    for oy in 0..oh {
        for ox in 0..ow {
            let mut acc = [0.0f32; 3];
            for dy in 0..k {
                for dx in 0..k {
                    let p = composite(ox * k + dx, oy * k + dy);
                    for c in 0..3 {
                        acc[c] += p[c];
                    }
                }
            }
            pixels.push(acc.map(|v| v * inv));
        }
    }
    Ok(RgbImage {
        width: ow,
        height: oh,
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
