//! `clipgrasp eval rgb`: PSNR and SSIM of a trained radiance field on held-out views;
//! `clipgrasp eval grounding`: text grounding against a generated scene's ground truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use clipgrasp_data::load_transforms;
use clipgrasp_field::metrics::{psnr, ssim};
use clipgrasp_field::run::{open_rgb, write_json_atomic};
use serde::Serialize;

use super::render::{render_frame, save_view};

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
    /// Relevancy: lerf or raw.
    #[arg(long, default_value = "lerf")]
    pub score: clipgrasp_query::Score,
    /// Opacity modes to evaluate, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "product,feature,rgb")]
    pub opacity: Vec<clipgrasp_field::feature::Opacity>,
    /// Text encoder (default: the run's).
    #[arg(long)]
    pub model: Option<String>,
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

#[derive(Serialize)]
struct ViewScore {
    stem: String,
    psnr: f64,
    ssim: f64,
    render_seconds: f64,
}

#[derive(Serialize)]
struct EvalReport {
    run: PathBuf,
    transforms: PathBuf,
    downscale: u32,
    step: u64,
    train_seconds: f64,
    views: Vec<ViewScore>,
    mean_psnr: f64,
    mean_ssim: f64,
}

pub fn run(cmd: EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Rgb(a) => eval_rgb(a),
        EvalCommand::Grounding(a) => eval_grounding(a),
    }
}

fn eval_grounding(a: EvalGroundingArgs) -> Result<()> {
    use clipgrasp_query::eval::{evaluate, markdown, read_queries, EvalParams};
    if a.opacity.is_empty() {
        anyhow::bail!("--opacity: give at least one mode");
    }
    let engine = clipgrasp_query::QueryEngine::open(&a.run, a.model.as_deref())
        .with_context(|| format!("opening {}", a.run.display()))?;
    let queries = a.queries.as_deref().map(read_queries).transpose()?;
    let params = EvalParams {
        score: a.score,
        modes: a.opacity.clone(),
        ..EvalParams::default()
    };
    let t = Instant::now();
    let report = evaluate(&engine, &a.scene, queries, &params, |line| {
        eprintln!("{line}")
    })?;
    let out = a.out.unwrap_or_else(|| a.run.join("eval_grounding.json"));
    write_json_atomic(&out, &report)?;
    let md = markdown(&report);
    let md_path = out.with_extension("md");
    let tmp = md_path.with_extension("md.tmp");
    std::fs::write(&tmp, &md)
        .and_then(|_| std::fs::rename(&tmp, &md_path))
        .with_context(|| format!("cannot write {}", md_path.display()))?;
    println!("{md}");
    eprintln!(
        "evaluated in {:.1}s: {} and {}",
        t.elapsed().as_secs_f64(),
        out.display(),
        md_path.display()
    );
    Ok(())
}

fn eval_rgb(a: EvalRgbArgs) -> Result<()> {
    let rgb = open_rgb(&a.run)?;
    let ds = load_transforms(&a.transforms)?;
    let k = a.downscale.unwrap_or(rgb.config.downscale).max(1);
    let gt = ds.load_images(rgb.config.rgb.background, k)?;
    if let Some(d) = &a.renders {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let mut views = Vec::new();
    for (f, (_, img)) in ds.frames.iter().zip(&gt) {
        let t = Instant::now();
        let v = render_frame(&rgb, f, k);
        let render_seconds = t.elapsed().as_secs_f64();
        let p = psnr(&v.rgb, &img.pixels);
        let s = ssim(&v.rgb, &img.pixels, img.width as usize, img.height as usize);
        println!("{:<24} psnr {p:6.2}  ssim {s:.4}", f.stem);
        if let Some(d) = &a.renders {
            save_view(&v, d, &f.stem)?;
        }
        views.push(ViewScore {
            stem: f.stem.clone(),
            psnr: p,
            ssim: s,
            render_seconds,
        });
    }
    let n = views.len().max(1) as f64;
    let report = EvalReport {
        run: a.run.clone(),
        transforms: a.transforms.clone(),
        downscale: k,
        step: rgb.state.step,
        train_seconds: rgb.state.train_seconds,
        mean_psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        mean_ssim: views.iter().map(|v| v.ssim).sum::<f64>() / n,
        views,
    };
    println!(
        "mean ({} views)         psnr {:6.2}  ssim {:.4}",
        report.views.len(),
        report.mean_psnr,
        report.mean_ssim
    );
    let stem = a
        .transforms
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "views".into());
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.run.join(format!("eval_rgb_{stem}.json")));
    write_json_atomic(&out, &report)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}
