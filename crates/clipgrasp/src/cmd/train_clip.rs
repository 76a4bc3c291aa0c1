//! `clipgrasp train-clip`: train the compact CLIP on windows of generated scenes, export it in
//! the Hugging Face layout and measure its zero-shot window accuracy
//! (`clipgrasp_pipeline::train_clip`); `--eval MODEL` measures any model folder. See
//! docs/train-clip.md.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use clipgrasp_cliptrain::{EvalReport, TrainClipConfig};
use clipgrasp_pipeline::train_clip::{eval_model, train_clip, TrainClipOptions};

use crate::progress::Bars;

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
    /// Fine-tune: start from this exported model folder (same shape, e.g.
    /// models/clipgrasp-tiny) instead of random weights.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Share of samples that are region crops (ground-truth object, part or table masks,
    /// outside blanked white, as `encode --mode regions` cuts them); default 0.3.
    #[arg(long)]
    pub p_region: Option<f32>,
    /// Smallest window side sampled (pixels of the 256 px view); default 24.
    #[arg(long)]
    pub window_min: Option<u32>,
    /// Centre labelling: a window whose centre pixel is on a non-main part covering at
    /// least this share of it is labelled by that part; default 0 (off).
    #[arg(long)]
    pub part_centre: Option<f32>,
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

fn config_from(args: &TrainClipArgs) -> anyhow::Result<TrainClipConfig> {
    let mut c: TrainClipConfig = match &args.config {
        Some(p) => clipgrasp_pipeline::read_config(p, "TrainClipConfig")?,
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
    set!(c.p_region, args.p_region);
    set!(c.window_min, args.window_min);
    set!(c.part_centre_fraction, args.part_centre);
    if let Some(d) = &args.init {
        if !d.join("model.safetensors").is_file() {
            bail!("--init {}: no model.safetensors there", d.display());
        }
        c.init = Some(d.clone());
    }
    if args.f32 {
        c.export_f16 = false;
    }
    c.validate()?;
    Ok(c)
}

fn print_report(r: &EvalReport) {
    for line in r.summary() {
        println!("{line}");
    }
}

pub fn run(args: TrainClipArgs) -> anyhow::Result<()> {
    let seeds = clipgrasp_pipeline::train_clip::eval_seed_range(&args.eval_seeds)?;
    if let Some(model) = &args.eval {
        let t0 = std::time::Instant::now();
        let r = eval_model(model, seeds).with_context(|| format!("evaluating {model}"))?;
        print_report(&r);
        eprintln!("evaluated in {:.1} s", t0.elapsed().as_secs_f64());
        if let Some(p) = &args.json {
            clipgrasp_core::write_json_atomic(p, &r)?;
        }
        return Ok(());
    }
    let Some(out) = args.out.clone() else {
        bail!("pass --out DIR (train) or --eval MODEL (evaluate)");
    };
    let o = TrainClipOptions {
        config: config_from(&args)?,
        out,
        resume: args.resume,
        max_minutes: args.max_minutes,
        eval_seeds: seeds,
    };
    let done = train_clip(&o, &Bars::new())?;
    eprintln!(
        "trained steps {}..{} in {:.1} min ({:.0} windows/s); model in {}",
        done.first_step,
        done.last_step,
        done.minutes,
        done.windows_per_s,
        o.out.display()
    );
    print_report(&done.report);
    Ok(())
}
