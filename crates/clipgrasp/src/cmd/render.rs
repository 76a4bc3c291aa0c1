//! `clipgrasp render`: renders the frames of a transforms file with a trained radiance field
//! (`clipgrasp_pipeline::render`; colour, depth and opacity PNGs).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::progress::Bars;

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
    let n = clipgrasp_pipeline::render::render_frames(
        &a.run,
        &a.transforms,
        &a.out,
        a.downscale,
        &Bars::new(),
    )?;
    eprintln!("rendered {n} frames into {}", a.out.display());
    Ok(())
}
