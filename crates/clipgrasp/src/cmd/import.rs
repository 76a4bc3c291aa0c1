//! `clipgrasp import colmap`: a COLMAP sparse model as a dataset folder
//! (`clipgrasp_pipeline::import`).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use clipgrasp_pipeline::import::{import_colmap_model, ColmapImportConfig, ColmapImportOptions};

use crate::progress::Bars;

#[derive(Subcommand, Debug)]
pub enum ImportCommand {
    /// A COLMAP model (text or binary; SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV
    /// cameras) -> transforms.json, calibration.json (world_from_nerf), import.json.
    Colmap(ColmapArgs),
}

/// Arguments of `clipgrasp import colmap`.
#[derive(Args, Debug)]
pub struct ColmapArgs {
    /// The model folder, e.g. `project/sparse/0` (cameras, images, points3D as .bin or .txt).
    #[arg(long)]
    pub model: PathBuf,
    /// The folder the model's image names are relative to (default: `images/` of the COLMAP
    /// project, found beside `sparse/`).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Output dataset folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Import settings (JSON, `ColmapImportConfig`); the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Keep the model's frame (no centring, turning or scaling).
    #[arg(long)]
    pub no_normalize: bool,
    /// Mean camera distance to the scene centre after normalising.
    #[arg(long)]
    pub camera_distance: Option<f64>,
    /// Metres per unit of the model, when known: calibration.json is then metric.
    #[arg(long)]
    pub metres_per_unit: Option<f64>,
    /// Every n-th image also to transforms_test.json, the rest to transforms_train.json.
    #[arg(long)]
    pub test_every: Option<usize>,
    /// Import the other images when some are missing (each is named in import.json).
    #[arg(long)]
    pub skip_missing: bool,
    /// Copy the images into <OUT>/images (self-contained) instead of referring to them.
    #[arg(long)]
    pub copy_images: bool,
    /// Write into a non-empty folder that is not an earlier import.
    #[arg(long)]
    pub force: bool,
}

pub fn run(cmd: ImportCommand) -> anyhow::Result<()> {
    let ImportCommand::Colmap(a) = cmd;
    let mut config: ColmapImportConfig = match &a.config {
        Some(p) => clipgrasp_pipeline::read_config(p, "ColmapImportConfig")?,
        None => ColmapImportConfig::default(),
    };
    if a.no_normalize {
        config.normalize = false;
    }
    if let Some(d) = a.camera_distance {
        config.camera_distance = d;
    }
    if let Some(m) = a.metres_per_unit {
        config.metres_per_unit = m;
    }
    if let Some(n) = a.test_every {
        config.test_every = n;
    }
    if a.skip_missing {
        config.skip_missing = true;
    }
    let opts = ColmapImportOptions {
        model: a.model.clone(),
        images: a.images,
        out: a.out.clone(),
        copy_images: a.copy_images,
        force: a.force,
        config,
    };
    let o = import_colmap_model(&opts, &Bars::new())
        .with_context(|| format!("import colmap {}", a.model.display()))?;
    for line in o.summary() {
        println!("{line}");
    }
    Ok(())
}
