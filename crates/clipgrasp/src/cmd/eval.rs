//! `clipgrasp eval rgb`: PSNR and SSIM of a trained radiance field on held-out views;
//! `clipgrasp eval grounding`: text grounding against a generated scene's ground truth
//! (`clipgrasp_pipeline::eval`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::{Args, Subcommand};
use clipgrasp_pipeline::eval::{eval_grounding, eval_rgb, GroundingEvalOptions};

use crate::progress::Bars;

#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// PSNR / SSIM of the radiance field against the images of a transforms file.
    Rgb(EvalRgbArgs),
    /// Text grounding against a generated scene's ground truth, for every opacity mode.
    Grounding(EvalGroundingArgs),
}

#[derive(Args, Debug)]
pub struct EvalGroundingArgs {
    /// Run folder with both fields.
    #[arg(long)]
    pub run: PathBuf,
    /// The generated scene the run was trained on (with `scene.json`).
    #[arg(long)]
    pub scene: PathBuf,
    /// Queries file (JSON list of {text, minus?, kind, targets}); default: derived from scene.json.
    #[arg(long)]
    pub queries: Option<PathBuf>,
    /// Relevancy: raw (cosine, the paper) or lerf (against negatives) [default: the model's,
    /// from query_defaults.json in its folder; lerf without one, raw for the bundled model].
    #[arg(long)]
    pub score: Option<clipgrasp_query::Score>,
    /// Opacity modes to evaluate, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "product,feature,rgb")]
    pub opacity: Vec<clipgrasp_field::Opacity>,
    /// Text encoder (default: the run's).
    #[arg(long)]
    pub model: Option<String>,
    /// Score every query at this feature level (default: each query chooses the level where
    /// it is most relevant; the report names it).
    #[arg(long)]
    pub level: Option<usize>,
    /// Output JSON (default: `<RUN>/eval_grounding.json`, plus `.md` beside it).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct EvalRgbArgs {
    /// Run folder with a trained radiance field.
    #[arg(long)]
    pub run: PathBuf,
    /// Held-out views (`transforms*.json` with images).
    #[arg(long)]
    pub transforms: PathBuf,
    /// Downscale factor (default: the run's training downscale).
    #[arg(long)]
    pub downscale: Option<u32>,
    /// Where to write the JSON (default: `<RUN>/eval_rgb_<transforms stem>.json`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also save the renders into this folder.
    #[arg(long)]
    pub renders: Option<PathBuf>,
}

pub fn run(cmd: EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Rgb(a) => {
            let (r, path) = eval_rgb(
                &a.run,
                &a.transforms,
                a.downscale,
                a.out.as_deref(),
                a.renders.as_deref(),
                &Bars::new(),
            )?;
            for v in &r.views {
                println!("{:<24} psnr {:6.2}  ssim {:.4}", v.stem, v.psnr, v.ssim);
            }
            println!(
                "mean ({} views)         psnr {:6.2}  ssim {:.4}",
                r.views.len(),
                r.mean_psnr,
                r.mean_ssim
            );
            eprintln!("wrote {}", path.display());
        }
        EvalCommand::Grounding(a) => {
            let t = Instant::now();
            let o = GroundingEvalOptions {
                run: a.run,
                scene: a.scene,
                queries: a.queries,
                score: a.score,
                opacity: a.opacity,
                model: a.model,
                level: a.level,
                out: a.out,
            };
            let (_, path, md) = eval_grounding(&o, &Bars::new())?;
            println!("{md}");
            eprintln!(
                "evaluated in {:.1}s: {} and {}",
                t.elapsed().as_secs_f64(),
                path.display(),
                path.with_extension("md").display()
            );
        }
    }
    Ok(())
}
