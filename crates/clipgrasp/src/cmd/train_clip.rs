//! `clipgrasp train-clip`: train the compact CLIP of `clipgrasp-cliptrain` on windows of
//! generated scenes (seeds 1000..=1999), export it in the Hugging Face layout, and measure
//! its zero-shot window accuracy on evaluation scenes (seeds below 1000); `--eval MODEL`
//! measures any model folder. See docs/train-clip.md.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use clipgrasp_cliptrain::data::ScenePool;
use clipgrasp_cliptrain::Trainer;
use clipgrasp_cliptrain::{eval_windows, export_model, EvalConfig, EvalReport, TrainClipConfig};
use clipgrasp_encoder::Clip;

/// Arguments of `clipgrasp train-clip`.
#[derive(Args, Debug)]
pub struct TrainClipArgs {
    /// Output folder: the model (config.json, model.safetensors, ...), checkpoint/,
    /// train_log.jsonl, eval.json.
    #[arg(long, required_unless_present = "eval")]
    pub out: Option<PathBuf>,
    /// Only evaluate this model folder (or hub id) on evaluation scenes; trains nothing.
    #[arg(long, conflicts_with = "out")]
    pub eval: Option<String>,
    /// Evaluation scene seeds `A..B` (end exclusive, below 1000).
    #[arg(long, default_value = "0..20")]
    pub eval_seeds: String,
    /// Write the evaluation report (JSON) here too (with --eval).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// JSON file with a TrainClipConfig (flags below override it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Number of training scenes (seeds 1000..1000+N).
    #[arg(long)]
    pub scenes: Option<usize>,
    /// Views rendered per training scene.
    #[arg(long)]
    pub views: Option<u32>,
    /// Seed of the initialisation and the window sampling.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Optimiser steps (may grow on --resume).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Windows per batch.
    #[arg(long)]
    pub batch: Option<usize>,
    /// Peak learning rate.
    #[arg(long)]
    pub lr: Option<f64>,
    /// Checkpoint + export every N steps.
    #[arg(long)]
    pub checkpoint_every: Option<usize>,
    /// Train for at most this many minutes (over all resumed runs): the cosine schedule
    /// follows the larger of the step share and the time share, and training stops (with a
    /// checkpoint) when either is complete.
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// Continue from OUT/checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Export f32 weights instead of f16.
    #[arg(long)]
    pub f32: bool,
    /// Vision input side (pixels).
    #[arg(long)]
    pub image_size: Option<usize>,
    /// Vision patch side.
    #[arg(long)]
    pub patch: Option<usize>,
    /// Vision width.
    #[arg(long)]
    pub vision_width: Option<usize>,
    /// Vision blocks.
    #[arg(long)]
    pub vision_layers: Option<usize>,
    /// Text width.
    #[arg(long)]
    pub text_width: Option<usize>,
    /// Text blocks.
    #[arg(long)]
    pub text_layers: Option<usize>,
    /// Joint embedding width.
    #[arg(long)]
    pub proj: Option<usize>,
}

fn parse_range(s: &str) -> anyhow::Result<Vec<u64>> {
    let (a, b) = s
        .split_once("..")
        .with_context(|| format!("--eval-seeds {s:?}: expected A..B, e.g. 0..20"))?;
    let a: u64 = a
        .trim()
        .parse()
        .with_context(|| format!("--eval-seeds {s:?}: bad start"))?;
    let b: u64 = b
        .trim()
        .parse()
        .with_context(|| format!("--eval-seeds {s:?}: bad end"))?;
    if a >= b {
        bail!("--eval-seeds {s:?}: empty range");
    }
    if b > 1000 {
        bail!("--eval-seeds {s:?}: seeds 1000..=1999 are the training range; evaluate on seeds below 1000");
    }
    Ok((a..b).collect())
}

fn config_from(args: &TrainClipArgs) -> anyhow::Result<TrainClipConfig> {
    let mut c: TrainClipConfig = match &args.config {
        Some(p) => {
            let s = std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
            serde_json::from_str(&s)
                .with_context(|| format!("{}: not a TrainClipConfig", p.display()))?
        }
        None => TrainClipConfig::default(),
    };
    macro_rules! set {
        ($f:expr, $v:expr) => {
            if let Some(v) = $v {
                $f = v;
            }
        };
    }
    set!(c.scenes, args.scenes);
    set!(c.views_per_scene, args.views);
    set!(c.seed, args.seed);
    set!(c.steps, args.steps);
    set!(c.batch, args.batch);
    set!(c.lr, args.lr);
    set!(c.checkpoint_every, args.checkpoint_every);
    set!(c.model.image_size, args.image_size);
    set!(c.model.patch_size, args.patch);
    set!(c.model.vision_width, args.vision_width);
    set!(c.model.vision_layers, args.vision_layers);
    set!(c.model.text_width, args.text_width);
    set!(c.model.text_layers, args.text_layers);
    set!(c.model.projection_dim, args.proj);
    if args.f32 {
        c.export_f16 = false;
    }
    c.validate()?;
    Ok(c)
}

fn print_report(r: &EvalReport) {
    println!(
        "zero-shot top-1 on {} windows (seeds {:?}..{:?}, window {} px):",
        r.windows,
        r.config.seeds.first().copied().unwrap_or(0),
        r.config.seeds.last().map_or(0, |s| s + 1),
        r.config.window
    );
    for t in &r.tasks {
        println!(
            "  {:<22} {:>6.1} %  ({}/{} windows, {:.1} candidates)",
            t.task,
            100.0 * t.accuracy,
            t.correct,
            t.windows,
            t.mean_candidates
        );
    }
}

fn write_json(path: &Path, v: &impl serde::Serialize) -> anyhow::Result<()> {
    let s = serde_json::to_vec_pretty(v)?;
    clipgrasp_cliptrain::error::write_atomic(path, &s)?;
    Ok(())
}

pub fn run(args: TrainClipArgs) -> anyhow::Result<()> {
    let seeds = parse_range(&args.eval_seeds)?;
    if let Some(model) = &args.eval {
        let ecfg = EvalConfig {
            seeds,
            ..EvalConfig::default()
        };
        let clip = Clip::load(model).with_context(|| format!("loading CLIP from {model}"))?;
        let t0 = Instant::now();
        let r = eval_windows(&clip, &ecfg)?;
        print_report(&r);
        eprintln!("evaluated in {:.1} s", t0.elapsed().as_secs_f64());
        if let Some(p) = &args.json {
            write_json(p, &r)?;
        }
        return Ok(());
    }
    let Some(out) = args.out.clone() else {
        bail!("pass --out DIR (train) or --eval MODEL (evaluate)");
    };
    let cfg = config_from(&args)?;
    let ckpt = out.join("checkpoint");
    let has_ckpt = ckpt.join("state.json").is_file();
    if args.resume && !has_ckpt {
        bail!("--resume: {} has no checkpoint/state.json", out.display());
    }
    if !args.resume {
        if has_ckpt {
            bail!(
                "{} already holds a training run; pass --resume to continue it or choose a new --out",
                out.display()
            );
        }
        if out.is_dir() && std::fs::read_dir(&out)?.next().is_some() {
            bail!("{} is not empty; choose a new --out", out.display());
        }
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut trainer = if args.resume {
        Trainer::resume(&ckpt, cfg.clone())?
    } else {
        Trainer::new(cfg.clone())?
    };
    let t0 = Instant::now();
    let seeds_train: Vec<u64> =
        (cfg.scene_seed_start..cfg.scene_seed_start + cfg.scenes as u64).collect();
    eprintln!(
        "rendering {} training scenes (seeds {}..{}) x {} views at {} px",
        cfg.scenes,
        seeds_train[0],
        seeds_train[seeds_train.len() - 1] + 1,
        cfg.views_per_scene,
        cfg.view_px
    );
    let pool = ScenePool::render(
        &seeds_train,
        (cfg.objects_min, cfg.objects_max),
        cfg.views_per_scene,
        cfg.view_px,
        cfg.spp,
    )?;
    eprintln!(
        "{} views in {:.1} s; training from step {} to {}",
        pool.views.len(),
        t0.elapsed().as_secs_f64(),
        trainer.step,
        cfg.steps
    );
    let bar = ProgressBar::new(cfg.steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} [{elapsed}<{eta}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(trainer.step as u64);
    let log_path = out.join("train_log.jsonl");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("{}", log_path.display()))?;
    let start = Instant::now();
    let first = trainer.step;
    let before = trainer.train_seconds;
    let max_s = args.max_minutes.map(|m| m * 60.0);
    let progress = |step: usize, total_s: f64| {
        let p = step as f64 / cfg.steps as f64;
        max_s.map_or(p, |m| p.max(total_s / m))
    };
    let mut ema: Option<f32> = None;
    let mut over = false;
    while trainer.step < cfg.steps && !over {
        let lr = cfg.lr_at_progress(trainer.step, progress(trainer.step, trainer.train_seconds));
        let st = trainer.train_step_lr(&pool, lr)?;
        let e = ema.map_or(st.loss, |e| 0.95 * e + 0.05 * st.loss);
        ema = Some(e);
        let secs = start.elapsed().as_secs_f64();
        trainer.train_seconds = before + secs;
        over = progress(trainer.step, trainer.train_seconds) >= 1.0 && trainer.step < cfg.steps;
        let wps = ((trainer.step - first) * cfg.batch) as f64 / secs.max(1e-9);
        bar.set_position(trainer.step as u64);
        bar.set_message(format!(
            "loss {:.3} (avg {e:.3}) acc {:.2} scale {:.1} {wps:.0} win/s",
            st.loss, st.acc, st.temperature_inv
        ));
        let mut j = serde_json::to_value(&st)?;
        j["elapsed_s"] = secs.into();
        writeln!(log, "{j}")?;
        if trainer.step % cfg.checkpoint_every == 0 || trainer.step == cfg.steps || over {
            trainer.save_checkpoint(&ckpt)?;
            export_model(&trainer, &out)?;
        }
        if over {
            bar.println(format!(
                "--max-minutes reached at step {} ({:.1} min of training)",
                trainer.step,
                trainer.train_seconds / 60.0
            ));
        }
    }
    bar.finish();
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "trained steps {first}..{} in {:.1} min ({:.0} windows/s); model in {}",
        trainer.step,
        secs / 60.0,
        ((trainer.step - first) * cfg.batch) as f64 / secs.max(1e-9),
        out.display()
    );
    export_model(&trainer, &out)?;
    let clip = Clip::load(&out.to_string_lossy()).context("re-loading the exported model")?;
    let r = eval_windows(
        &clip,
        &EvalConfig {
            seeds,
            ..EvalConfig::default()
        },
    )?;
    print_report(&r);
    write_json(&out.join("eval.json"), &r)?;
    Ok(())
}
