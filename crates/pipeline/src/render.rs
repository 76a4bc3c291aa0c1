//! Rendering a trained radiance field to files, and the PNG writer every stage uses.
//!
//! Per frame `<stem>`, [`save_view`] writes `<stem>.png` (8-bit sRGB colour),
//! `<stem>_depth.png` (16-bit grey: distance along the ray in units of 1/1000 scene unit,
//! i.e. millimetres for metric scenes; 0 where the accumulated opacity is below 0.5) and
//! `<stem>_opacity.png` (8-bit grey, accumulated opacity x 255).

use std::path::Path;

use clipgrasp_core::Progress;
use clipgrasp_field::{open_rgb, RenderedView};
use image::{ImageBuffer, ImageEncoder, Luma};

use crate::error::{create_dir, PipelineError, Result};

/// Encodes `img` as PNG and writes it atomically (one writer: `clipgrasp_core::write_atomic`).
pub fn save_png<P>(img: &ImageBuffer<P, Vec<P::Subpixel>>, path: &Path) -> Result<()>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(
            image::EncodableLayout::as_bytes(img.as_raw().as_slice()),
            img.width(),
            img.height(),
            P::COLOR_TYPE,
        )
        .map_err(|cause| PipelineError::Image {
            path: path.to_path_buf(),
            cause,
        })?;
    Ok(clipgrasp_core::write_atomic(path, &bytes)?)
}

/// Writes the colour, depth and opacity PNGs of a rendered view (see the module header).
pub fn save_view(v: &RenderedView, dir: &Path, stem: &str) -> Result<()> {
    let rgb = image::RgbImage::from_fn(v.width, v.height, |x, y| {
        let c = v.rgb[(y * v.width + x) as usize];
        image::Rgb(c.map(clipgrasp_data::quantize8))
    });
    save_png(&rgb, &dir.join(format!("{stem}.png")))?;
    let depth = ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(v.width, v.height, |x, y| {
        let i = (y * v.width + x) as usize;
        let d = if v.opacity[i] >= 0.5 {
            (v.depth[i] * 1000.0).round().clamp(0.0, 65535.0) as u16
        } else {
            0
        };
        Luma([d])
    });
    save_png(&depth, &dir.join(format!("{stem}_depth.png")))?;
    let op = image::GrayImage::from_fn(v.width, v.height, |x, y| {
        Luma([(v.opacity[(y * v.width + x) as usize].clamp(0.0, 1.0) * 255.0).round() as u8])
    });
    save_png(&op, &dir.join(format!("{stem}_opacity.png")))
}

/// Renders every frame of `transforms` with the run's radiance field into `out` (downscale:
/// the run's training downscale unless given); returns the number of frames.
pub fn render_frames(
    run: &Path,
    transforms: &Path,
    out: &Path,
    downscale: Option<u32>,
    progress: &dyn Progress,
) -> Result<usize> {
    let rgb = open_rgb(run)?;
    let ds = clipgrasp_data::load_transforms(transforms)?;
    let k = downscale.unwrap_or(rgb.config.downscale).max(1);
    create_dir(out)?;
    progress.begin("rendering", ds.frames.len() as u64, "frames");
    for f in &ds.frames {
        save_view(&rgb.render(&f.camera.downscaled(k)), out, &f.stem)?;
        progress.advance(1);
    }
    progress.end();
    Ok(ds.frames.len())
}
