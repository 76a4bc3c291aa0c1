//! The two training stages, each owning its loop, checkpoint timing, log and progress:
//! [`train_rgb`] (the radiance field, sigma1 + colour, on posed images) and
//! [`train_feature`] (the CLIP feature field, features + sigma2, on the feature maps of
//! [`crate::encode`], against the frozen radiance field). Both write their config next to
//! their output before the first step, checkpoint atomically every `checkpoint_every_s`
//! seconds and at the end, and continue from the last checkpoint with `resume`.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clipgrasp_core::{write_json_atomic, Progress};
use clipgrasp_encoder::{load_feature_levels, sha256_hex, FeatureIndex};
use clipgrasp_field::{
    load_feature_field, open_rgb, read_feature_config, read_run_config, FeatureConfig,
    FeatureRunConfig, FeatureTargets, FeatureTrainer, FrozenRgb, Opacity, Pca, RgbConfig,
    RunConfig, TargetRay, TrainImages, Trainer, FEATURE_CONFIG, FEATURE_RUN_FORMAT, RUN_CONFIG,
    RUN_FORMAT,
};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{absolute, create_dir, invalid, read, read_config, PipelineError, Result};
use crate::jsonl::JsonLog;

/// How long a training stage runs, and from where. `None` keeps the config's value (or, with
/// `resume`, the run's).
#[derive(Clone, Debug, Default)]
pub struct Budget {
    /// Time budget in seconds (the schedule is compressed to fit). Without `max_steps`, the
    /// step limit is lifted: the stage trains for exactly this long.
    pub max_seconds: Option<f64>,
    /// Steps of the full schedule.
    pub max_steps: Option<u64>,
    pub seed: Option<u64>,
    /// A JSON file of the stage's config fields (`RgbConfig`, `FeatureConfig`) for a new run.
    pub config: Option<PathBuf>,
    /// Continue from the last checkpoint in the output folder.
    pub resume: bool,
}

impl Budget {
    /// Sets a config's `(max_seconds, max_steps)`: a time budget alone lifts the step limit to
    /// `unlimited`.
    fn apply(&self, max_seconds: &mut Option<f64>, max_steps: &mut u64, unlimited: u64) {
        if let Some(s) = self.max_seconds {
            *max_seconds = Some(s);
            if self.max_steps.is_none() {
                *max_steps = unlimited;
            }
        }
        if let Some(s) = self.max_steps {
            *max_steps = s;
        }
    }
}

/// What to train the radiance field on.
#[derive(Clone, Debug, Default)]
pub struct RgbOptions {
    /// Training `transforms*.json` (Blender or nerfstudio); required for a new run.
    pub data: Option<PathBuf>,
    /// Run folder to create (or to continue with `budget.resume`).
    pub out: PathBuf,
    /// Integer image downscale (area filter); 1 by default.
    pub downscale: Option<u32>,
    pub budget: Budget,
}

/// What a training stage did.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOutcome {
    /// Total steps of the run (over every resume).
    pub steps: u64,
    /// Training seconds of the run.
    pub train_seconds: f64,
    /// Step it resumed from (`None`: a fresh run).
    pub resumed_from: Option<u64>,
    /// Mean training loss (MSE) over the last logged steps; NaN when no step ran.
    pub mse: f64,
    /// The field's checkpoint.
    pub field: PathBuf,
}

/// One line of `train_log.jsonl`.
#[derive(Serialize)]
struct LogLine {
    step: u64,
    train_seconds: f64,
    psnr: f64,
    rays_per_s: f64,
    stage: usize,
    grid: [usize; 3],
    occupied: f32,
}

/// The feature field's training log in its run folder (one [`FeatureLogLine`] per status line).
pub const FEATURE_LOG: &str = "feature_log.jsonl";

/// One line of [`FEATURE_LOG`].
#[derive(Serialize)]
struct FeatureLogLine {
    step: u64,
    train_seconds: f64,
    mse: f64,
    rays_per_s: f64,
    occupied: f32,
}

/// Estimated seconds left at schedule progress `p` after `secs` seconds.
fn eta(secs: f64, p: f64) -> f64 {
    if p > 0.0 {
        secs * (1.0 - p) / p
    } else {
        0.0
    }
}

/// The run config of a new radiance-field run, or the one to resume with the new budgets.
fn rgb_run_config(o: &RgbOptions) -> Result<RunConfig> {
    let b = &o.budget;
    let apply = |rgb: &mut RgbConfig| b.apply(&mut rgb.max_seconds, &mut rgb.max_steps, u64::MAX);
    // A run killed before it wrote its config left nothing to resume: `--resume` then starts
    // it afresh (from the same flags), so rerunning one command always works.
    if b.resume && (o.out.join(RUN_CONFIG).exists() || o.data.is_none()) {
        let mut c = read_run_config(&o.out)?;
        if let Some(d) = &o.data {
            let d = absolute(d)?;
            if d != c.data {
                return Err(invalid!(
                    "{}: the run was trained on {}, not {}",
                    o.out.display(),
                    c.data.display(),
                    d.display()
                ));
            }
        }
        apply(&mut c.rgb);
        return Ok(c);
    }
    if o.out.join(RUN_CONFIG).exists() {
        return Err(PipelineError::Exists {
            dir: o.out.clone(),
            what: "a run",
        });
    }
    let Some(data) = &o.data else {
        return Err(invalid!(
            "--data <transforms.json> is required for a new run"
        ));
    };
    let mut rgb = match &b.config {
        Some(p) => read_config::<RgbConfig>(p, "RgbConfig")?,
        None => RgbConfig::default(),
    };
    apply(&mut rgb);
    if let Some(s) = b.seed {
        rgb.seed = s;
    }
    rgb.validate()?;
    let downscale = o.downscale.unwrap_or(1);
    if downscale == 0 {
        return Err(invalid!("--downscale must be at least 1"));
    }
    let data = absolute(data)?;
    // Parse the dataset before creating anything, so bad input leaves no half-made run.
    let ds = clipgrasp_data::load_transforms(&data)?;
    Ok(RunConfig {
        format: RUN_FORMAT.into(),
        data,
        downscale,
        scene_aabb: ds.default_aabb(),
        rgb,
    })
}

/// Trains (or continues) the radiance field of a run folder.
pub fn train_rgb(o: &RgbOptions, progress: &dyn Progress) -> Result<TrainOutcome> {
    let run_cfg = rgb_run_config(o)?;
    let t_load = Instant::now();
    let ds = clipgrasp_data::load_transforms(&run_cfg.data)?;
    let images = ds.load_images_rgba(run_cfg.downscale)?;
    let (w, h) = images.first().map_or((0, 0), |(f, _)| (f.width, f.height));
    progress.log(&format!(
        "loaded {} images ({w}x{h} after downscale {}) in {:.1}s",
        images.len(),
        run_cfg.downscale,
        t_load.elapsed().as_secs_f64()
    ));
    create_dir(&o.out)?;
    write_json_atomic(&o.out.join(RUN_CONFIG), &run_cfg.stored(&o.out))?;
    let data = TrainImages::new(images);
    let field = o.out.join("rgb.safetensors");
    let log_path = o.out.join("train_log.jsonl");
    let (mut t, resumed_from, mut log) = if o.budget.resume && field.exists() {
        let t = Trainer::resume(run_cfg.rgb.clone(), data, run_cfg.scene_aabb, &o.out)?;
        progress.log(&format!(
            "resumed from step {} ({:.1}s trained)",
            t.state.step, t.state.train_seconds
        ));
        let step = t.state.step;
        (t, Some(step), JsonLog::resume(log_path, "step", step)?)
    } else {
        if o.budget.resume {
            progress.log(&format!(
                "nothing to resume in {} (no checkpoint yet): starting a new run",
                o.out.display()
            ));
        }
        (
            Trainer::new(run_cfg.rgb.clone(), data, run_cfg.scene_aabb)?,
            None,
            JsonLog::create(log_path)?,
        )
    };
    let mse = run_steps(&mut t, &o.out, "radiance field", progress, |t, w| {
        let psnr = clipgrasp_field::metrics::psnr_from_mse(w.mse);
        let line = LogLine {
            step: t.state.step,
            train_seconds: t.state.train_seconds,
            psnr,
            rays_per_s: w.rays_per_s,
            stage: t.state.stage,
            grid: t.field.geom.res,
            occupied: t.occupancy().fill_ratio(),
        };
        log.append(&line)?;
        Ok(format!(
            "step {} ({:.0}s): psnr {psnr:.2}, {:.0} rays/s, stage {}, occupied {:.3}, eta {:.0}s",
            t.state.step, t.state.train_seconds, w.rays_per_s, t.state.stage, line.occupied, w.eta
        ))
    })?;
    Ok(TrainOutcome {
        steps: t.state.step,
        train_seconds: t.state.train_seconds,
        resumed_from,
        mse,
        field,
    })
}

/// What the two trainers share, as the loop of [`run_steps`] sees them.
trait Steps {
    /// One optimisation step: (mean squared error, rays, seconds).
    fn step_once(&mut self) -> Result<(f64, usize, f64)>;
    /// Progress through the schedule in `[0, 1]`.
    fn fraction(&self) -> f64;
    fn finished(&self) -> bool;
    /// Steps done and training seconds.
    fn position(&self) -> (u64, f64);
    /// Steps between status lines.
    fn log_every(&self) -> u64;
    fn checkpoint_every_s(&self) -> f64;
    fn checkpoint(&self, dir: &Path) -> Result<()>;
}

impl Steps for Trainer {
    fn step_once(&mut self) -> Result<(f64, usize, f64)> {
        let s = self.step()?;
        Ok((s.mse, s.rays, s.seconds))
    }
    fn fraction(&self) -> f64 {
        self.progress()
    }
    fn finished(&self) -> bool {
        self.done()
    }
    fn position(&self) -> (u64, f64) {
        (self.state.step, self.state.train_seconds)
    }
    fn log_every(&self) -> u64 {
        self.cfg.log_every
    }
    fn checkpoint_every_s(&self) -> f64 {
        self.cfg.checkpoint_every_s
    }
    fn checkpoint(&self, dir: &Path) -> Result<()> {
        Ok(self.save(dir)?)
    }
}

impl Steps for FeatureTrainer<'_> {
    fn step_once(&mut self) -> Result<(f64, usize, f64)> {
        let s = self.step();
        Ok((s.mse, s.rays, s.seconds))
    }
    fn fraction(&self) -> f64 {
        self.progress()
    }
    fn finished(&self) -> bool {
        self.done()
    }
    fn position(&self) -> (u64, f64) {
        (self.state.step, self.state.train_seconds)
    }
    fn log_every(&self) -> u64 {
        self.cfg.log_every.max(1)
    }
    fn checkpoint_every_s(&self) -> f64 {
        self.cfg.checkpoint_every_s
    }
    fn checkpoint(&self, dir: &Path) -> Result<()> {
        Ok(self.save(dir)?)
    }
}

/// The steps between two status lines, summarised.
struct Window {
    /// Mean squared error of the steps.
    mse: f64,
    rays_per_s: f64,
    /// Estimated seconds left.
    eta: f64,
}

/// The training loop of both fields: steps until the schedule is done, a status line every
/// `log_every` steps (`report` writes what else it logs and returns the line), a checkpoint
/// every `checkpoint_every_s` seconds and one at the end. The bar shows schedule progress
/// (steps or time, whichever is further along) in 1/1000. Returns the last window's MSE.
fn run_steps<T: Steps>(
    t: &mut T,
    out: &Path,
    task: &str,
    progress: &dyn Progress,
    mut report: impl FnMut(&T, &Window) -> Result<String>,
) -> Result<f64> {
    progress.begin(task, 1000, "‰");
    progress.set_position((t.fraction() * 1000.0) as u64);
    let mut last_ckpt = Instant::now();
    let (mut sse, mut n, mut rays, mut secs) = (0.0f64, 0u64, 0usize, 0.0f64);
    let mut mse = f64::NAN;
    while !t.finished() {
        let (m, r, s) = t.step_once()?;
        sse += m;
        n += 1;
        rays += r;
        secs += s;
        progress.set_position((t.fraction() * 1000.0) as u64);
        let (step, train_seconds) = t.position();
        if step.is_multiple_of(t.log_every()) || t.finished() {
            mse = sse / n as f64;
            let w = Window {
                mse,
                rays_per_s: rays as f64 / secs.max(1e-9),
                eta: eta(train_seconds, t.fraction()),
            };
            progress.status(&report(t, &w)?);
            (sse, n, rays, secs) = (0.0, 0, 0, 0.0);
        }
        if last_ckpt.elapsed().as_secs_f64() >= t.checkpoint_every_s() {
            t.checkpoint(out)?;
            last_ckpt = Instant::now();
        }
    }
    t.checkpoint(out)?;
    progress.end();
    Ok(mse)
}

/// What to train the feature field on.
#[derive(Clone, Debug, Default)]
pub struct FeatureOptions {
    /// Training `transforms*.json` (default: the one the radiance field was trained on).
    pub data: Option<PathBuf>,
    /// Feature folder written by [`crate::encode`] (with its `index.json`).
    pub features: PathBuf,
    /// Run folder of the radiance field (default: `out`, one folder for both fields).
    pub rgb: Option<PathBuf>,
    /// Run folder to write the feature field into (or to continue with `budget.resume`).
    pub out: PathBuf,
    /// PCA components kept (feature dimension of the field).
    pub components: Option<usize>,
    /// Density the features are trained under.
    pub train_opacity: Option<Opacity>,
    pub budget: Budget,
}

fn file_sha(p: &Path) -> Result<String> {
    Ok(sha256_hex(&read(p)?))
}

/// Trains (or continues) the CLIP feature field of a run (see the module header). Frames are
/// matched to feature maps by the sha256 of their image; the PCA is fitted on a sample of the
/// feature vectors of a new field.
pub fn train_feature(o: &FeatureOptions, progress: &dyn Progress) -> Result<TrainOutcome> {
    let rgb_dir = o.rgb.clone().unwrap_or_else(|| o.out.clone());
    let rgb = open_rgb(&rgb_dir)?;
    let b = &o.budget;
    // A run killed before it wrote its config left nothing to resume: start it afresh.
    let prior = if b.resume && o.out.join(FEATURE_CONFIG).exists() {
        Some(read_feature_config(&o.out)?)
    } else {
        if o.out.join(FEATURE_CONFIG).exists() {
            return Err(PipelineError::Exists {
                dir: o.out.clone(),
                what: "a feature field",
            });
        }
        None
    };
    let mut cfg = match (&prior, &b.config) {
        (Some(p), _) => p.feature.clone(),
        (None, Some(path)) => read_config::<FeatureConfig>(path, "FeatureConfig")?,
        (None, None) => FeatureConfig::default(),
    };
    b.apply(&mut cfg.max_seconds, &mut cfg.max_steps, u64::MAX / 4);
    if let Some(c) = o.components {
        cfg.components = c;
    }
    if let Some(m) = o.train_opacity {
        cfg.train_opacity = m;
    }
    if let Some(s) = b.seed {
        cfg.seed = s;
    }
    cfg.validate()?;

    let data = match (&o.data, &prior) {
        (Some(d), _) => d.clone(),
        (None, Some(p)) => p.data.clone(),
        (None, None) => rgb.config.data.clone(),
    };
    let data = absolute(&data)?;
    let ds = clipgrasp_data::load_transforms(&data)?;
    let index = FeatureIndex::read(&o.features)?;
    let index_path = o.features.join(clipgrasp_encoder::INDEX_FILE);
    if let Some(p) = &prior {
        if p.clip_dim != index.dim {
            return Err(invalid!(
                "{}: features of dimension {} but the feature field in {} was trained on {}",
                o.features.display(),
                index.dim,
                o.out.display(),
                p.clip_dim
            ));
        }
        if let (Some(was), Some(now)) = (&p.model_sha256, &index.model_sha256) {
            if was != now {
                return Err(invalid!(
                    "{}: encoded with other weights of {} (sha256 {}) than the feature field in {} \
                     was trained on ({}); train it into a new --out",
                    o.features.display(),
                    index.model,
                    &now[..12.min(now.len())],
                    o.out.display(),
                    &was[..12.min(was.len())]
                ));
            }
        }
    }

    // The radiance field must have been trained on these images.
    let shas: Vec<String> = ds
        .frames
        .par_iter()
        .map(|f| file_sha(&f.image_path))
        .collect::<Result<_>>()?;
    if rgb.config.data != data {
        if let Ok(rds) = clipgrasp_data::load_transforms(&rgb.config.data) {
            let rgb_shas: HashSet<String> = rds
                .frames
                .iter()
                .filter_map(|f| file_sha(&f.image_path).ok())
                .collect();
            if !shas.iter().any(|s| rgb_shas.contains(s)) {
                return Err(invalid!(
                    "the radiance field in {} was trained on {}, whose images are not those of {}: \
                     a run from another scene?",
                    rgb_dir.display(),
                    rgb.config.data.display(),
                    data.display()
                ));
            }
        }
    }

    // Targets: every cell of every frame's feature map, at every level (the levels share
    // the grid; their raw features are kept apart until each level's PCA is fitted).
    let t_load = Instant::now();
    let by_sha = index.by_sha();
    let levels = index.level_count();
    if let Some(p) = &prior {
        if !p.levels.is_empty() && p.levels.len() != levels {
            return Err(invalid!(
                "{}: {levels} feature levels but the feature field in {} was trained on {}",
                o.features.display(),
                o.out.display(),
                p.levels.len()
            ));
        }
    }
    let mut raw: Vec<Vec<f32>> = vec![Vec::new(); levels];
    let mut rays: Vec<TargetRay> = Vec::new();
    let mut cameras = Vec::new();
    for (f, sha) in ds.frames.iter().zip(&shas) {
        let Some(file) = by_sha.get(sha.as_str()) else {
            return Err(invalid!(
                "{}: no feature map for frame {} (image {}); encode this dataset first",
                index_path.display(),
                f.file_path,
                f.image_path.display()
            ));
        };
        let path = o.features.join(file);
        let fl = load_feature_levels(&path)?;
        if fl.levels.len() != levels {
            return Err(invalid!(
                "{}: {} feature levels, but index.json says {levels}",
                path.display(),
                fl.levels.len()
            ));
        }
        let fm = &fl.levels[0];
        if fl.levels.iter().any(|m| m.dim != index.dim) {
            return Err(invalid!(
                "{}: features of dimension {}, but index.json says {}",
                path.display(),
                fm.dim,
                index.dim
            ));
        }
        if fl.meta.get("image_sha256") != Some(sha) {
            return Err(invalid!(
                "{}: computed from another image than {}",
                path.display(),
                f.image_path.display()
            ));
        }
        let cam = f.camera;
        let sx = cam.width as f32 / fm.image_width.max(1) as f32;
        let sy = cam.height as f32 / fm.image_height.max(1) as f32;
        let ci = cameras.len() as u32;
        for i in 0..fm.h {
            for j in 0..fm.w {
                let (x, y) = fm.centre(i, j);
                rays.push(TargetRay {
                    camera: ci,
                    u: x * sx,
                    v: y * sy,
                });
            }
        }
        for (r, m) in raw.iter_mut().zip(&fl.levels) {
            r.extend_from_slice(&m.data);
        }
        cameras.push(cam);
    }
    let n = rays.len();
    let dim = index.dim;
    if cfg.components > dim && o.components.is_none() && prior.is_none() {
        progress.log(&format!(
            "features have {dim} dims: keeping all {dim} PCA components (default {})",
            cfg.components
        ));
        cfg.components = dim;
    }
    if cfg.components > dim {
        return Err(invalid!(
            "--components {} exceeds the feature dimension {dim}",
            cfg.components
        ));
    }
    // A run killed before its first checkpoint has a config but no field: start it afresh.
    let field_path = o.out.join("feature.safetensors");
    let has_field = field_path.exists();
    let resuming = prior.is_some() && has_field;
    let pcas = if resuming {
        let pcas = load_feature_field(&field_path)?.1;
        if pcas.len() != levels {
            return Err(invalid!(
                "{}: {} feature levels, but the features have {levels}",
                field_path.display(),
                pcas.len()
            ));
        }
        pcas
    } else {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(cfg.seed);
        let take = cfg.pca_samples.min(n);
        let picks: Vec<usize> = (0..take).map(|_| rng.random_range(0..n)).collect();
        raw.iter()
            .map(|r| {
                let mut sample = Vec::with_capacity(take * dim);
                for &p in &picks {
                    sample.extend_from_slice(&r[p * dim..(p + 1) * dim]);
                }
                Pca::fit(&sample, dim, cfg.components)
            })
            .collect::<std::result::Result<Vec<_>, _>>()?
    };
    let frozen = FrozenRgb {
        field: &rgb.field,
        occupancy: &rgb.occupancy,
        step: rgb.march.step,
    };
    let d: usize = pcas.iter().map(|p| p.components).sum();
    let mut values = vec![0.0f32; n * d];
    let mut offset = 0;
    for (pca, r) in pcas.iter().zip(&raw) {
        let c = pca.components;
        values
            .par_chunks_mut(d)
            .zip(r.par_chunks(dim))
            .for_each(|(out, x)| pca.encode_into(x, &mut out[offset..offset + c]));
        offset += c;
    }
    drop(raw);
    let targets = FeatureTargets {
        cameras,
        rays,
        values,
        dim: d,
    };
    let run_cfg = FeatureRunConfig {
        format: FEATURE_RUN_FORMAT.into(),
        rgb_run: absolute(&rgb_dir)?,
        data: data.clone(),
        features: absolute(&o.features)?,
        model: index.model.clone(),
        model_sha256: index.model_sha256.clone(),
        encoder_mode: index.mode.clone(),
        clip_dim: dim,
        image_sha256: shas,
        frames: ds.frames.len(),
        levels: index.levels.iter().map(|l| l.name.clone()).collect(),
        feature: cfg.clone(),
    };
    create_dir(&o.out)?;
    let log_path = o.out.join(FEATURE_LOG);
    let (mut t, resumed_from, mut log) = if resuming {
        let t = FeatureTrainer::resume(cfg.clone(), frozen, targets, &o.out)?;
        progress.log(&format!(
            "resumed from step {} ({:.1}s trained)",
            t.state.step, t.state.train_seconds
        ));
        let step = t.state.step;
        (t, Some(step), JsonLog::resume(log_path, "step", step)?)
    } else {
        if b.resume {
            progress.log(&format!(
                "nothing to resume in {} (no checkpoint yet): starting a new feature field",
                o.out.display()
            ));
        }
        (
            FeatureTrainer::new(cfg.clone(), frozen, targets, pcas)?,
            None,
            JsonLog::create(log_path)?,
        )
    };
    write_json_atomic(&o.out.join(FEATURE_CONFIG), &run_cfg.stored(&o.out))?;
    progress.log(&format!(
        "{} frames, {n} feature rays of {dim} dims at {} level(s) -> {} PCA components per level ({:.1}% of the variance) in {:.1}s; grid {:?}, trained under {} opacity",
        ds.frames.len(),
        t.pcas.len(),
        t.pcas[0].components,
        100.0 * t.pcas.iter().map(|p| p.explained).sum::<f32>() / t.pcas.len() as f32,
        t_load.elapsed().as_secs_f64(),
        t.field.geom.res,
        cfg.train_opacity
    ));
    let mse = run_steps(&mut t, &o.out, "feature field", progress, |t, w| {
        log.append(&FeatureLogLine {
            step: t.state.step,
            train_seconds: t.state.train_seconds,
            mse: w.mse,
            rays_per_s: w.rays_per_s,
            occupied: t.occupancy().fill_ratio(),
        })?;
        Ok(format!(
            "step {}  {:.0} rays/s  mse {:.2e}  occupied {:.3}  eta {:.0}s",
            t.state.step,
            w.rays_per_s,
            w.mse,
            t.occupancy().fill_ratio(),
            w.eta
        ))
    })?;
    Ok(TrainOutcome {
        steps: t.state.step,
        train_seconds: t.state.train_seconds,
        resumed_from,
        mse,
        field: field_path,
    })
}
