//! Training the compact CLIP of `clipgrasp-cliptrain` on windows of generated scenes (seeds
//! 1000..=1999): the loop with its learning-rate schedule (by steps, or by time with
//! `max_minutes`), checkpoints and HF export every `checkpoint_every` steps, `--resume`, and
//! the zero-shot window accuracy on evaluation scenes (seeds below 1000) at the end
//! ([`eval_model`] measures any model). See docs/train-clip.md.

use std::path::PathBuf;
use std::time::Instant;

use clipgrasp_cliptrain::{
    eval_windows, export_model, EvalConfig, EvalReport, ScenePool, TrainClipConfig, Trainer,
};
use clipgrasp_core::{write_json_atomic, Progress};
use clipgrasp_encoder::Clip;

use crate::error::{create_dir, invalid, PipelineError, Result};
use crate::jsonl::JsonLog;

/// Steps between status lines (every step is in `train_log.jsonl`).
const STATUS_EVERY: usize = 25;

/// Scene seeds at and above this one are the training range.
pub const TRAINING_SEEDS_START: u64 = 1000;

/// The zero-shot window accuracy of `model` (folder or hub id) on the evaluation scenes `seeds`.
pub fn eval_model(model: &str, seeds: Vec<u64>) -> Result<EvalReport> {
    check_eval_seeds(&seeds)?;
    let clip = Clip::load(model)?;
    Ok(eval_windows(
        &clip,
        &EvalConfig {
            seeds,
            ..EvalConfig::default()
        },
    )?)
}

fn check_eval_seeds(seeds: &[u64]) -> Result<()> {
    if seeds.is_empty() {
        return Err(invalid!("no evaluation seeds"));
    }
    if seeds.iter().any(|&s| s >= TRAINING_SEEDS_START) {
        return Err(invalid!(
            "evaluation seeds {TRAINING_SEEDS_START}..=1999 are the training range; evaluate on seeds below {TRAINING_SEEDS_START}"
        ));
    }
    Ok(())
}

/// One line of `train_log.jsonl`: the step's statistics and the seconds since this run began.
#[derive(serde::Serialize)]
struct LogLine<'a> {
    #[serde(flatten)]
    stats: &'a clipgrasp_cliptrain::StepStats,
    elapsed_s: f64,
}

/// `clipgrasp train-clip`.
#[derive(Clone, Debug)]
pub struct TrainClipOptions {
    /// Output folder: the model (config.json, model.safetensors, ...), checkpoint/,
    /// train_log.jsonl, eval.json.
    pub out: PathBuf,
    pub config: TrainClipConfig,
    /// Continue from `out/checkpoint`.
    pub resume: bool,
    /// Train for at most this many minutes (over all resumed runs): the cosine schedule
    /// follows the larger of the step share and the time share, and training stops (with a
    /// checkpoint) when either is complete.
    pub max_minutes: Option<f64>,
    /// Evaluation scene seeds (below 1000).
    pub eval_seeds: Vec<u64>,
}

/// What [`train_clip`] did.
#[derive(Clone, Debug)]
pub struct TrainClipOutcome {
    pub first_step: usize,
    pub last_step: usize,
    pub minutes: f64,
    pub windows_per_s: f64,
    /// Zero-shot accuracy of the exported model (also in `out/eval.json`).
    pub report: EvalReport,
}

/// Trains (or continues) the compact CLIP (see the module header).
pub fn train_clip(o: &TrainClipOptions, progress: &dyn Progress) -> Result<TrainClipOutcome> {
    check_eval_seeds(&o.eval_seeds)?;
    let cfg = &o.config;
    cfg.validate()?;
    let out = &o.out;
    let ckpt = out.join("checkpoint");
    let has_ckpt = ckpt.join("state.json").is_file();
    // A run killed before its first checkpoint left at most its log (or an empty checkpoint
    // folder): `--resume` starts it afresh, so rerunning one command always works. A folder
    // holding anything else is not ours to restart.
    let resume = o.resume && has_ckpt;
    if o.resume && !has_ckpt {
        let foreign = std::fs::read_dir(out).ok().and_then(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .find(|n| n != "train_log.jsonl" && n != "checkpoint")
        });
        if let Some(f) = foreign {
            return Err(invalid!(
                "--resume: {} has no checkpoint/state.json (but holds {f}); choose a new --out",
                out.display()
            ));
        }
        progress.log(&format!(
            "nothing to resume in {} (no checkpoint yet): starting a new run",
            out.display()
        ));
    }
    if !o.resume {
        if has_ckpt {
            return Err(PipelineError::Exists {
                dir: out.clone(),
                what: "a training run",
            });
        }
        let non_empty = std::fs::read_dir(out).is_ok_and(|mut d| d.next().is_some());
        if non_empty {
            return Err(invalid!(
                "{} is not empty; choose a new --out",
                out.display()
            ));
        }
    }
    create_dir(out)?;
    let mut trainer = if resume {
        Trainer::resume(&ckpt, cfg.clone())?
    } else {
        Trainer::new(cfg.clone())?
    };
    let t0 = Instant::now();
    let first_seed = cfg.scene_seed_start;
    progress.log(&format!(
        "rendering {} training scenes (seeds {first_seed}..{}) x {} views at {} px",
        cfg.scenes,
        first_seed + cfg.scenes as u64,
        cfg.views_per_scene,
        cfg.view_px
    ));
    let seeds_train: Vec<u64> = (first_seed..first_seed + cfg.scenes as u64).collect();
    let pool = ScenePool::render(
        &seeds_train,
        (cfg.objects_min, cfg.objects_max),
        cfg.views_per_scene,
        cfg.view_px,
        cfg.spp,
    )?;
    progress.log(&format!(
        "{} views in {:.1} s; training from step {} to {}",
        pool.views.len(),
        t0.elapsed().as_secs_f64(),
        trainer.step,
        cfg.steps
    ));
    // `step` in the log is the 0-based index of the step taken: a run resumed at step n
    // keeps the lines of steps 0..n.
    let log_path = out.join("train_log.jsonl");
    let mut log = match trainer.step.checked_sub(1) {
        Some(last) if resume => JsonLog::resume(log_path, "step", last as u64)?,
        _ => JsonLog::create(log_path)?,
    };
    progress.begin("training", cfg.steps as u64, "steps");
    progress.set_position(trainer.step as u64);
    let start = Instant::now();
    let first = trainer.step;
    let before = trainer.train_seconds;
    let max_s = o.max_minutes.map(|m| m * 60.0);
    let schedule = |step: usize, total_s: f64| {
        let p = step as f64 / cfg.steps as f64;
        max_s.map_or(p, |m| p.max(total_s / m))
    };
    let mut ema: Option<f32> = None;
    let mut over = false;
    while trainer.step < cfg.steps && !over {
        let lr = cfg.lr_at_progress(trainer.step, schedule(trainer.step, trainer.train_seconds));
        let st = trainer.train_step_lr(&pool, lr)?;
        let e = ema.map_or(st.loss, |e| 0.95 * e + 0.05 * st.loss);
        ema = Some(e);
        let secs = start.elapsed().as_secs_f64();
        trainer.train_seconds = before + secs;
        over = schedule(trainer.step, trainer.train_seconds) >= 1.0 && trainer.step < cfg.steps;
        let wps = ((trainer.step - first) * cfg.batch) as f64 / secs.max(1e-9);
        progress.set_position(trainer.step as u64);
        if trainer.step % STATUS_EVERY == 0 || trainer.step == cfg.steps || over {
            progress.status(&format!(
                "step {}: loss {:.3} (avg {e:.3}) acc {:.2} scale {:.1} {wps:.0} win/s",
                trainer.step, st.loss, st.acc, st.temperature_inv
            ));
        }
        log.append(&LogLine {
            stats: &st,
            elapsed_s: secs,
        })?;
        if trainer.step % cfg.checkpoint_every == 0 || trainer.step == cfg.steps || over {
            trainer.save_checkpoint(&ckpt)?;
            export_model(&trainer, out)?;
        }
        if over {
            progress.log(&format!(
                "--max-minutes reached at step {} ({:.1} min of training)",
                trainer.step,
                trainer.train_seconds / 60.0
            ));
        }
    }
    progress.end();
    let secs = start.elapsed().as_secs_f64();
    export_model(&trainer, out)?;
    let clip = Clip::load(&out.to_string_lossy())?;
    let report = eval_windows(
        &clip,
        &EvalConfig {
            seeds: o.eval_seeds.clone(),
            ..EvalConfig::default()
        },
    )?;
    write_json_atomic(&out.join("eval.json"), &report)?;
    Ok(TrainClipOutcome {
        first_step: first,
        last_step: trainer.step,
        minutes: secs / 60.0,
        windows_per_s: ((trainer.step - first) * cfg.batch) as f64 / secs.max(1e-9),
        report,
    })
}

/// Evaluation seeds `A..B` (`--eval-seeds 0..20`): a non-empty range below 1000, since seeds
/// 1000..=1999 are the training range.
pub fn eval_seed_range(s: &str) -> Result<Vec<u64>> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| invalid!("--eval-seeds {s:?}: expected A..B, e.g. 0..20"))?;
    let a: u64 = a
        .trim()
        .parse()
        .map_err(|_| invalid!("--eval-seeds {s:?}: bad start"))?;
    let b: u64 = b
        .trim()
        .parse()
        .map_err(|_| invalid!("--eval-seeds {s:?}: bad end"))?;
    if a >= b {
        return Err(invalid!("--eval-seeds {s:?}: empty range"));
    }
    if b > 1000 {
        return Err(invalid!("--eval-seeds {s:?}: seeds 1000..=1999 are the training range; evaluate on seeds below 1000"));
    }
    Ok((a..b).collect())
}
