//! `clipgrasp train feature`: trains the CLIP feature field of a run, separately from (and
//! against) its frozen radiance field, on the feature maps of `clipgrasp encode`.

use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use clipgrasp_data::load_transforms;
use clipgrasp_encoder::cache::sha256_hex;
use clipgrasp_encoder::load_feature_map;
use clipgrasp_field::feature::Opacity;
use clipgrasp_field::feature_run::{
    read_feature_config, FeatureRunConfig, FEATURE_CONFIG, FEATURE_RUN_FORMAT,
};
use clipgrasp_field::feature_train::{
    FeatureConfig, FeatureTargets, FeatureTrainer, FrozenRgb, TargetRay,
};
use clipgrasp_field::pca::Pca;
use clipgrasp_field::run::{open_rgb, write_json_atomic};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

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
    /// Training time budget in seconds (the schedule is compressed to fit).
    #[arg(long)]
    pub max_seconds: Option<f64>,
    /// Optimisation steps.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// PCA components kept (feature dimension of the field).
    #[arg(long)]
    pub components: Option<usize>,
    /// Density the features are trained under: feature (sigma2 alone, the paper) or product.
    #[arg(long)]
    pub train_opacity: Option<Opacity>,
    /// Random seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// JSON file with `FeatureConfig` fields to override (see docs/feature-field.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the feature field in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
}

/// The `index.json` of a feature folder: sha256 of each image -> feature file.
struct FeatureIndex {
    model: String,
    mode: String,
    dim: usize,
    by_sha: HashMap<String, PathBuf>,
}

fn read_index(dir: &Path) -> Result<FeatureIndex> {
    let path = dir.join("index.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "{}: cannot read (is --features a folder written by `clipgrasp encode`?)",
            path.display()
        )
    })?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", path.display()))?;
    let field = |k: &str| {
        v.get(k)
            .with_context(|| format!("{}: no `{k}`", path.display()))
    };
    let model = field("model")?.as_str().unwrap_or_default().to_string();
    let mode = field("mode")?.as_str().unwrap_or_default().to_string();
    let dim = field("dim")?
        .as_u64()
        .with_context(|| format!("{}: `dim` is not a number", path.display()))?
        as usize;
    let mut by_sha = HashMap::new();
    for f in field("frames")?.as_array().into_iter().flatten() {
        if let (Some(s), Some(n)) = (
            f.get("sha256").and_then(|x| x.as_str()),
            f.get("features").and_then(|x| x.as_str()),
        ) {
            by_sha.insert(s.to_string(), dir.join(n));
        }
    }
    Ok(FeatureIndex {
        model,
        mode,
        dim,
        by_sha,
    })
}

fn file_sha(p: &Path) -> Result<String> {
    let bytes = std::fs::read(p).with_context(|| format!("{}: cannot read image", p.display()))?;
    Ok(sha256_hex(&bytes))
}

pub fn train_feature(a: FeatureArgs) -> Result<()> {
    let rgb_dir = a.rgb.clone().unwrap_or_else(|| a.out.clone());
    let rgb = open_rgb(&rgb_dir).with_context(|| format!("--rgb {}", rgb_dir.display()))?;
    let existing = a.out.join(FEATURE_CONFIG);
    let prior = if a.resume {
        Some(read_feature_config(&a.out).context("--resume")?)
    } else {
        if existing.exists() {
            bail!(
                "{}: already holds a feature field; pass --resume to continue it or choose another --out",
                a.out.display()
            );
        }
        None
    };
    let mut cfg = match (&prior, &a.config) {
        (Some(p), _) => p.feature.clone(),
        (None, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a FeatureConfig", path.display()))?
        }
        (None, None) => FeatureConfig::default(),
    };
    if let Some(s) = a.max_seconds {
        cfg.max_seconds = Some(s);
        if a.max_steps.is_none() {
            cfg.max_steps = u64::MAX / 4;
        }
    }
    if let Some(s) = a.max_steps {
        cfg.max_steps = s;
    }
    if let Some(c) = a.components {
        cfg.components = c;
    }
    if let Some(m) = a.train_opacity {
        cfg.train_opacity = m;
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    cfg.validate()?;

    let data = match (&a.data, &prior) {
        (Some(d), _) => d.clone(),
        (None, Some(p)) => p.data.clone(),
        (None, None) => rgb.config.data.clone(),
    };
    let data = std::path::absolute(&data).with_context(|| format!("{}", data.display()))?;
    let ds = load_transforms(&data)?;
    let index = read_index(&a.features)?;
    if let Some(p) = &prior {
        if p.clip_dim != index.dim {
            bail!(
                "{}: features of dimension {} but the feature field in {} was trained on {}",
                a.features.display(),
                index.dim,
                a.out.display(),
                p.clip_dim
            );
        }
    }

    // The radiance field must have been trained on these images.
    let shas: Vec<String> = ds
        .frames
        .par_iter()
        .map(|f| file_sha(&f.image_path))
        .collect::<Result<_>>()?;
    if rgb.config.data != data {
        if let Ok(rds) = load_transforms(&rgb.config.data) {
            let rgb_shas: std::collections::HashSet<String> = rds
                .frames
                .iter()
                .filter_map(|f| file_sha(&f.image_path).ok())
                .collect();
            if !shas.iter().any(|s| rgb_shas.contains(s)) {
                bail!(
                    "the radiance field in {} was trained on {}, whose images are not those of {}: \
                     a run from another scene?",
                    rgb_dir.display(),
                    rgb.config.data.display(),
                    data.display()
                );
            }
        }
    }

    // Targets: every cell of every frame's feature map.
    let t_load = Instant::now();
    let mut raw: Vec<f32> = Vec::new();
    let mut rays: Vec<TargetRay> = Vec::new();
    let mut cameras = Vec::new();
    for (f, sha) in ds.frames.iter().zip(&shas) {
        let Some(path) = index.by_sha.get(sha) else {
            bail!(
                "{}: no feature map for frame {} (image {}); encode this dataset first",
                a.features.join("index.json").display(),
                f.file_path,
                f.image_path.display()
            );
        };
        let fm = load_feature_map(path)?;
        if fm.map.dim != index.dim {
            bail!(
                "{}: features of dimension {}, but index.json says {}",
                path.display(),
                fm.map.dim,
                index.dim
            );
        }
        if fm.meta.get("image_sha256") != Some(sha) {
            bail!(
                "{}: computed from another image than {}",
                path.display(),
                f.image_path.display()
            );
        }
        let cam = f.camera;
        let sx = cam.width as f32 / fm.map.image_width.max(1) as f32;
        let sy = cam.height as f32 / fm.map.image_height.max(1) as f32;
        let ci = cameras.len() as u32;
        for i in 0..fm.map.h {
            for j in 0..fm.map.w {
                let (x, y) = fm.map.centre(i, j);
                rays.push(TargetRay {
                    camera: ci,
                    u: x * sx,
                    v: y * sy,
                });
                raw.extend_from_slice(fm.map.cell(i, j));
            }
        }
        cameras.push(cam);
    }
    let n = rays.len();
    let dim = index.dim;
    if cfg.components > dim && a.components.is_none() && prior.is_none() {
        eprintln!(
            "features have {dim} dims: keeping all {dim} PCA components (default {})",
            cfg.components
        );
        cfg.components = dim;
    }
    if cfg.components > dim {
        bail!(
            "--components {} exceeds the feature dimension {dim}",
            cfg.components
        );
    }
    // A run killed before its first checkpoint has a config but no field: start it afresh.
    let has_field = a.out.join("feature.safetensors").exists();
    let pca = if prior.is_some() && has_field {
        None
    } else {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(cfg.seed);
        let take = cfg.pca_samples.min(n);
        let mut sample = Vec::with_capacity(take * dim);
        for _ in 0..take {
            let r = rng.gen_range(0..n);
            sample.extend_from_slice(&raw[r * dim..(r + 1) * dim]);
        }
        Some(Pca::fit(&sample, dim, cfg.components)?)
    };
    let frozen = FrozenRgb {
        field: &rgb.field,
        occupancy: &rgb.occupancy,
        step: rgb.march.step,
    };
    let encode = |pca: &Pca| {
        let d = pca.components;
        let mut values = vec![0.0f32; n * d];
        values
            .par_chunks_mut(d)
            .zip(raw.par_chunks(dim))
            .for_each(|(o, x)| pca.encode_into(x, o));
        values
    };
    let run_cfg = FeatureRunConfig {
        format: FEATURE_RUN_FORMAT.into(),
        rgb_run: std::path::absolute(&rgb_dir)?,
        data: data.clone(),
        features: std::path::absolute(&a.features)?,
        model: index.model.clone(),
        encoder_mode: index.mode.clone(),
        clip_dim: dim,
        image_sha256: shas.clone(),
        frames: ds.frames.len(),
        feature: cfg.clone(),
    };
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut trainer = if a.resume && has_field {
        let (_, pca, _) =
            clipgrasp_field::feature_train::load_feature_field(&a.out.join("feature.safetensors"))?;
        let targets = FeatureTargets {
            cameras,
            rays,
            values: encode(&pca),
            dim: pca.components,
        };
        let t = FeatureTrainer::resume(cfg.clone(), frozen, targets, &a.out)?;
        eprintln!(
            "resumed from step {} ({:.1}s trained)",
            t.state.step, t.state.train_seconds
        );
        t
    } else {
        let pca = match pca {
            Some(p) => p,
            None => bail!("{}: no feature.safetensors to resume from", a.out.display()),
        };
        let targets = FeatureTargets {
            cameras,
            rays,
            values: encode(&pca),
            dim: pca.components,
        };
        FeatureTrainer::new(cfg.clone(), frozen, targets, pca)?
    };
    drop(raw);
    write_json_atomic(&a.out.join(FEATURE_CONFIG), &run_cfg)?;
    eprintln!(
        "{} frames, {n} feature rays of {dim} dims -> {} PCA components ({:.1}% of the variance) in {:.1}s; grid {:?}, trained under {} opacity",
        ds.frames.len(),
        trainer.pca.components,
        100.0 * trainer.pca.explained,
        t_load.elapsed().as_secs_f64(),
        trainer.field.geom.res,
        cfg.train_opacity
    );
    train_loop(&mut trainer, &a.out)
}

fn train_loop(t: &mut FeatureTrainer<'_>, out: &Path) -> Result<()> {
    let bar = indicatif::ProgressBar::new(1000);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let tty = std::io::stderr().is_terminal();
    let mut last_ckpt = Instant::now();
    let (mut mse_acc, mut n_acc, mut rays_acc, mut secs_acc) = (0.0f64, 0u64, 0usize, 0.0f64);
    let mut last_mse = f64::NAN;
    while !t.done() {
        let s = t.step();
        mse_acc += s.mse;
        n_acc += 1;
        rays_acc += s.rays;
        secs_acc += s.seconds;
        bar.set_position((t.progress() * 1000.0) as u64);
        if t.state.step.is_multiple_of(50) || t.done() {
            last_mse = mse_acc / n_acc as f64;
            let rays_per_s = rays_acc as f64 / secs_acc.max(1e-9);
            let p = t.progress();
            let eta = if p > 0.0 {
                t.state.train_seconds * (1.0 - p) / p
            } else {
                0.0
            };
            let msg = format!(
                "step {}  {:.0} rays/s  mse {last_mse:.2e}  occupied {:.3}  eta {eta:.0}s",
                t.state.step,
                rays_per_s,
                t.occupancy().fill_ratio()
            );
            if tty {
                bar.set_message(msg);
            } else {
                eprintln!("{msg}");
            }
            (mse_acc, n_acc, rays_acc, secs_acc) = (0.0, 0, 0, 0.0);
        }
        if last_ckpt.elapsed().as_secs_f64() >= t.cfg.checkpoint_every_s {
            t.save(out)?;
            last_ckpt = Instant::now();
        }
    }
    t.save(out)?;
    bar.finish_and_clear();
    eprintln!(
        "done: {} steps in {:.1}s, final mse {last_mse:.3e}; field in {}",
        t.state.step,
        t.state.train_seconds,
        out.join("feature.safetensors").display()
    );
    Ok(())
}
