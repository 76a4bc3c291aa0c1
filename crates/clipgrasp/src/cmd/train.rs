//! `clipgrasp train rgb`: trains the radiance field of a run folder (`train feature`: see
//! `train_feature.rs`).

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use clipgrasp_data::load_transforms;
use clipgrasp_field::run::{read_run_config, write_json_atomic, RunConfig, RUN_CONFIG, RUN_FORMAT};
use clipgrasp_field::train::{RgbConfig, TrainImages, Trainer};

#[derive(Subcommand, Debug)]
pub enum TrainCommand {
    /// Train the radiance field (density sigma1 + colour) on posed images.
    Rgb(RgbArgs),
    /// Train the CLIP feature field (features + sigma2) on feature maps, against a trained
    /// radiance field.
    Feature(super::train_feature::FeatureArgs),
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
    /// JSON file with `RgbConfig` fields to override (see docs/radiance-field.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
}

pub fn run(cmd: TrainCommand) -> Result<()> {
    match cmd {
        TrainCommand::Rgb(a) => train_rgb(a),
        TrainCommand::Feature(a) => super::train_feature::train_feature(a),
    }
}

pub fn train_rgb(a: RgbArgs) -> Result<()> {
    let run_cfg = if a.resume {
        let mut c = read_run_config(&a.out).context("--resume")?;
        if let Some(d) = &a.data {
            let d = std::path::absolute(d).with_context(|| format!("{}", d.display()))?;
            if d != c.data {
                bail!(
                    "{}: the run was trained on {}, not {}",
                    a.out.display(),
                    c.data.display(),
                    d.display()
                );
            }
        }
        if let Some(s) = a.max_seconds {
            c.rgb.max_seconds = Some(s);
            if a.max_steps.is_none() {
                c.rgb.max_steps = u64::MAX;
            }
        }
        if let Some(s) = a.max_steps {
            c.rgb.max_steps = s;
        }
        c
    } else {
        if a.out.join(RUN_CONFIG).exists() {
            bail!(
                "{}: already holds a run; pass --resume to continue it or choose another --out",
                a.out.display()
            );
        }
        let data = a
            .data
            .as_ref()
            .context("--data <transforms.json> is required for a new run")?;
        let mut rgb = match &a.config {
            Some(p) => {
                let text =
                    std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
                serde_json::from_str::<RgbConfig>(&text)
                    .with_context(|| format!("{}: bad config", p.display()))?
            }
            None => RgbConfig::default(),
        };
        if let Some(s) = a.max_seconds {
            rgb.max_seconds = Some(s);
            if a.max_steps.is_none() {
                // A time budget alone means: train for that long, however many steps it takes.
                rgb.max_steps = u64::MAX;
            }
        }
        if let Some(s) = a.max_steps {
            rgb.max_steps = s;
        }
        if let Some(s) = a.seed {
            rgb.seed = s;
        }
        rgb.validate()?;
        let downscale = a.downscale.unwrap_or(1);
        if downscale == 0 {
            bail!("--downscale must be at least 1");
        }
        let data = std::path::absolute(data).with_context(|| format!("{}", data.display()))?;
        // Parse the dataset before creating anything, so bad input leaves no half-made run.
        let ds = load_transforms(&data)?;
        RunConfig {
            format: RUN_FORMAT.into(),
            data,
            downscale,
            scene_aabb: ds.default_aabb(),
            rgb,
        }
    };
    let t_load = Instant::now();
    let ds = load_transforms(&run_cfg.data)?;
    let images = ds.load_images_rgba(run_cfg.downscale)?;
    let (w, h) = (images[0].0.width, images[0].0.height);
    eprintln!(
        "loaded {} images ({w}x{h} after downscale {}) in {:.1}s",
        images.len(),
        run_cfg.downscale,
        t_load.elapsed().as_secs_f64()
    );
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    write_json_atomic(&a.out.join(RUN_CONFIG), &run_cfg)?;
    let data = TrainImages::new(images);
    let mut trainer = if a.resume && a.out.join("rgb.safetensors").exists() {
        let t = Trainer::resume(run_cfg.rgb.clone(), data, run_cfg.scene_aabb, &a.out)?;
        eprintln!(
            "resumed from step {} ({:.1}s trained)",
            t.state.step, t.state.train_seconds
        );
        t
    } else {
        Trainer::new(run_cfg.rgb.clone(), data, run_cfg.scene_aabb)?
    };
    train_loop(&mut trainer, &a.out)
}

/// One line of `train_log.jsonl`.
#[derive(serde::Serialize)]
struct LogLine {
    step: u64,
    train_seconds: f64,
    psnr: f64,
    rays_per_s: f64,
    stage: usize,
    grid: [usize; 3],
    occupied: f32,
}

fn train_loop(t: &mut Trainer, out: &Path) -> Result<()> {
    // The bar shows schedule progress (steps or time, whichever is further along).
    let bar = indicatif::ProgressBar::new(1000);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position((t.progress() * 1000.0) as u64);
    let tty = std::io::stderr().is_terminal();
    let log_path = out.join("train_log.jsonl");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    let mut last_ckpt = Instant::now();
    let (mut sse_acc, mut n_acc, mut rays_acc, mut secs_acc) = (0.0f64, 0u64, 0usize, 0.0f64);
    while !t.done() {
        let s = t.step()?;
        sse_acc += s.mse;
        n_acc += 1;
        rays_acc += s.rays;
        secs_acc += s.seconds;
        bar.set_position((t.progress() * 1000.0) as u64);
        if t.state.step.is_multiple_of(t.cfg.log_every) || t.done() {
            let psnr = clipgrasp_field::metrics::psnr_from_mse(sse_acc / n_acc as f64);
            let rays_per_s = rays_acc as f64 / secs_acc.max(1e-9);
            let p = t.progress();
            let eta = if p > 0.0 {
                t.state.train_seconds * (1.0 - p) / p
            } else {
                0.0
            };
            bar.set_message(format!(
                "step {}  {:.0} rays/s  psnr {psnr:.2}  stage {}  eta {:.0}s",
                t.state.step, rays_per_s, t.state.stage, eta
            ));
            let line = LogLine {
                step: t.state.step,
                train_seconds: t.state.train_seconds,
                psnr,
                rays_per_s,
                stage: t.state.stage,
                grid: t.field.geom.res,
                occupied: t.occupancy().fill_ratio(),
            };
            writeln!(log, "{}", serde_json::to_string(&line)?)
                .with_context(|| format!("cannot write {}", log_path.display()))?;
            if !tty {
                eprintln!(
                    "step {} ({:.0}s): psnr {psnr:.2}, {rays_per_s:.0} rays/s, stage {}, occupied {:.3}, eta {eta:.0}s",
                    t.state.step, t.state.train_seconds, t.state.stage, line.occupied
                );
            }
            (sse_acc, n_acc, rays_acc, secs_acc) = (0.0, 0, 0, 0.0);
        }
        if last_ckpt.elapsed().as_secs_f64() >= t.cfg.checkpoint_every_s {
            t.save(out)?;
            last_ckpt = Instant::now();
        }
    }
    t.save(out)?;
    bar.finish_and_clear();
    eprintln!(
        "done: {} steps in {:.1}s of training; field in {}",
        t.state.step,
        t.state.train_seconds,
        out.join("rgb.safetensors").display()
    );
    Ok(())
}
