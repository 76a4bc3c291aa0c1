//! `clipgrasp render`: renders the frames of a transforms file with a trained radiance field.
//!
//! Per frame `<stem>` it writes `<stem>.png` (8-bit sRGB colour), `<stem>_depth.png` (16-bit
//! grey: distance along the ray in units of 1/1000 scene unit, i.e. millimetres for metric
//! scenes; 0 where the accumulated opacity is below 0.5) and `<stem>_opacity.png` (8-bit grey,
//! accumulated opacity x 255).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use clipgrasp_data::{load_transforms, Frame};
use clipgrasp_field::run::{open_rgb, render_view, LoadedRgb, RenderedView};

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Run folder with a trained radiance field.
    #[arg(long)]
    pub run: PathBuf,
    /// Cameras to render (`transforms*.json`; images need not exist when sizes are given).
    #[arg(long)]
    pub transforms: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Downscale factor (default: the run's training downscale).
    #[arg(long)]
    pub downscale: Option<u32>,
}

pub fn run(a: RenderArgs) -> Result<()> {
    let rgb = open_rgb(&a.run)?;
    let ds = load_transforms(&a.transforms)?;
    let k = a.downscale.unwrap_or(rgb.config.downscale).max(1);
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let bar = indicatif::ProgressBar::new(ds.frames.len() as u64);
    for f in &ds.frames {
        let v = render_frame(&rgb, f, k);
        save_view(&v, &a.out, &f.stem)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    eprintln!(
        "rendered {} frames into {}",
        ds.frames.len(),
        a.out.display()
    );
    Ok(())
}

pub fn render_frame(rgb: &LoadedRgb, f: &Frame, downscale: u32) -> RenderedView {
    render_view(
        &rgb.field,
        &rgb.occupancy,
        &f.camera.downscaled(downscale),
        &rgb.march,
    )
}

/// Writes an image through `<name>.tmp.png` and a rename.
pub fn save_atomic(path: &Path, save: impl FnOnce(&Path) -> image::ImageResult<()>) -> Result<()> {
    let tmp = path.with_extension("tmp.png");
    save(&tmp).with_context(|| format!("cannot write {}", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

pub fn save_view(v: &RenderedView, dir: &Path, stem: &str) -> Result<()> {
    let img = clipgrasp_data::RgbImage {
        width: v.width,
        height: v.height,
        pixels: v.rgb.clone(),
    };
    save_atomic(&dir.join(format!("{stem}.png")), |p| img.save_png(p))?;
    let depth =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(v.width, v.height, |x, y| {
            let i = (y * v.width + x) as usize;
            let d = if v.opacity[i] >= 0.5 {
                (v.depth[i] * 1000.0).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            };
            image::Luma([d])
        });
    save_atomic(&dir.join(format!("{stem}_depth.png")), |p| depth.save(p))?;
    let op = image::GrayImage::from_fn(v.width, v.height, |x, y| {
        image::Luma([(v.opacity[(y * v.width + x) as usize].clamp(0.0, 1.0) * 255.0).round() as u8])
    });
    save_atomic(&dir.join(format!("{stem}_opacity.png")), |p| op.save(p))
}
