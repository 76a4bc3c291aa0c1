//! `clipgrasp train rgb|feature`: trains a field of a run folder (`clipgrasp_pipeline::train`).

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use clipgrasp_field::Opacity;
use clipgrasp_pipeline::train::{train_feature, train_rgb, Budget, FeatureOptions, RgbOptions};

use crate::progress::Bars;

#[derive(Subcommand, Debug)]
pub enum TrainCommand {
    /// Train the radiance field (density sigma1 + colour) on posed images.
    Rgb(RgbArgs),
    /// Train the CLIP feature field (features + sigma2) on feature maps, against a trained
    /// radiance field.
    Feature(FeatureArgs),
}

/// How long a training runs, and from where (both fields).
#[derive(Args, Debug)]
pub struct BudgetArgs {
    /// Training time budget in seconds (the schedule is compressed to fit). Without
    /// --max-steps, the step limit is lifted: the run trains for exactly this long.
    #[arg(long)]
    pub max_seconds: Option<f64>,
    /// Number of steps of the full schedule.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Random seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// JSON file with config fields to override: `RgbConfig` (docs/radiance-field.md) or
    /// `FeatureConfig` (docs/feature-field.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the field in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
}

impl From<BudgetArgs> for Budget {
    fn from(a: BudgetArgs) -> Self {
        Budget {
            max_seconds: a.max_seconds,
            max_steps: a.max_steps,
            seed: a.seed,
            config: a.config,
            resume: a.resume,
        }
    }
}

#[derive(Args, Debug)]
pub struct RgbArgs {
    /// Training `transforms*.json` (Blender or nerfstudio format).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Run folder to create (or to continue with --resume).
    #[arg(long)]
    pub out: PathBuf,
    /// Downscale images by this integer factor (area filter).
    #[arg(long)]
    pub downscale: Option<u32>,
    #[command(flatten)]
    pub budget: BudgetArgs,
}

#[derive(Args, Debug)]
pub struct FeatureArgs {
    /// Training `transforms*.json` (default: the one the radiance field was trained on).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Feature-map folder written by `clipgrasp encode` (with its `index.json`).
    #[arg(long)]
    pub features: PathBuf,
    /// Run folder of the radiance field (default: --out, one folder for both fields).
    #[arg(long)]
    pub rgb: Option<PathBuf>,
    /// Run folder to write the feature field into (or to continue with --resume).
    #[arg(long)]
    pub out: PathBuf,
    /// PCA components kept (feature dimension of the field).
    #[arg(long)]
    pub components: Option<usize>,
    /// Density the features are trained under: feature (sigma2 alone, the paper) or product.
    #[arg(long)]
    pub train_opacity: Option<Opacity>,
    #[command(flatten)]
    pub budget: BudgetArgs,
}

pub fn run(cmd: TrainCommand) -> Result<()> {
    let bars = Bars::new();
    let (done, what) = match cmd {
        TrainCommand::Rgb(a) => {
            let o = RgbOptions {
                data: a.data,
                out: a.out,
                downscale: a.downscale,
                budget: a.budget.into(),
            };
            (train_rgb(&o, &bars)?, "")
        }
        TrainCommand::Feature(a) => {
            let o = FeatureOptions {
                data: a.data,
                features: a.features,
                rgb: a.rgb,
                out: a.out,
                components: a.components,
                train_opacity: a.train_opacity,
                budget: a.budget.into(),
            };
            (train_feature(&o, &bars)?, "feature ")
        }
    };
    eprintln!(
        "done: {} steps in {:.1}s of training, final {what}mse {:.3e}; field in {}",
        done.steps,
        done.train_seconds,
        done.mse,
        done.field.display()
    );
    Ok(())
}
