//! Training of the CLIP feature field, separately from the radiance field (which stays
//! frozen): rays through the centres of the feature-map cells (the encoder's window centres),
//! targets the PCA coordinates of the cell's CLIP feature, loss `|F - target|^2 / D` averaged
//! over the batch, fused per-ray forward/backward in parallel, sparse Adam, occupancy of
//! sigma2 refreshed during training (`feature` opacity), atomic checkpoints, `--resume`.
//!
//! `train_opacity` chooses the density the features are trained under: `feature` (sigma2
//! alone, the paper's separately trained field, the default) or `product` (sigma1 * sigma2,
//! sigma1 frozen).

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use clipgrasp_core::Camera;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adam::{union_of_marks, SparseAdam};
use crate::checkpoint::{self, Mapped, TrainState};
use crate::error::FieldError;
use crate::feature::{train_ray, FeatureField, FeatureGrads, FeatureScene, Opacity};
use crate::grid::{GridGeom, Occupancy};
use crate::pca::Pca;
use crate::rgb::{shift_for_alpha, RadianceField};

pub const FEATURE_FORMAT: &str = "clipgrasp-feature-field-v1";

/// Every knob of feature-field training. Written into the run as part of `feature_config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeatureConfig {
    /// Seed of PCA sampling, ray sampling and jitter.
    pub seed: u64,
    /// Optimisation steps.
    pub max_steps: u64,
    /// Optional time budget in seconds; the learning-rate schedule is compressed to fit it.
    pub max_seconds: Option<f64>,
    /// Rays per step.
    pub batch_rays: usize,
    /// PCA components `D` kept per scene.
    pub components: usize,
    /// Feature vectors sampled to fit the PCA.
    pub pca_samples: usize,
    /// Grid points of the feature grid (over the radiance field's box).
    pub grid_points: usize,
    /// Density the features are trained under: `feature` (sigma2 alone, the paper) or
    /// `product` (sigma1 * sigma2 with sigma1 frozen).
    pub train_opacity: Opacity,
    /// Marching step of the `feature` mode, in feature voxels.
    pub step_ratio: f32,
    /// Opacity per step of an untrained sigma2 grid (sets its density shift).
    pub alpha_init: f32,
    /// Samples of weight below this are skipped; also the sigma2 occupancy threshold.
    pub weight_threshold: f32,
    /// Early ray termination.
    pub min_transmittance: f32,
    /// Steps between sigma2 occupancy updates.
    pub occupancy_every: u64,
    /// Adam learning rate of the raw sigma2.
    pub lr_density: f32,
    /// Adam learning rate of the features (and the background feature).
    pub lr_feature: f32,
    /// Learning rates decay exponentially to this factor at the end.
    pub lr_final_factor: f32,
    pub adam_beta1: f32,
    pub adam_beta2: f32,
    pub adam_eps: f32,
    /// Seconds between checkpoints.
    pub checkpoint_every_s: f64,
    /// Steps between status lines (and lines of the run's `feature_log.jsonl`).
    pub log_every: u64,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            max_steps: 1500,
            max_seconds: None,
            batch_rays: 4096,
            components: 32,
            pca_samples: 50_000,
            grid_points: 80 * 80 * 80,
            train_opacity: Opacity::Feature,
            step_ratio: 0.5,
            alpha_init: 1e-2,
            weight_threshold: 1e-4,
            min_transmittance: 1e-3,
            occupancy_every: 32,
            lr_density: 0.1,
            lr_feature: 0.05,
            lr_final_factor: 0.1,
            adam_beta1: 0.9,
            adam_beta2: 0.99,
            adam_eps: 1e-8,
            checkpoint_every_s: 60.0,
            log_every: 50,
        }
    }
}

impl FeatureConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |m: &str| Err(FieldError::FeatureConfig(m.to_string()));
        if self.max_steps == 0 || self.batch_rays == 0 || self.occupancy_every == 0 {
            return bad("max_steps, batch_rays and occupancy_every must be positive");
        }
        if self.components == 0 || self.pca_samples < 2 || self.grid_points < 8 {
            return bad("components must be >= 1, pca_samples >= 2, grid_points >= 8");
        }
        if self.train_opacity == Opacity::Rgb {
            return bad("train_opacity must be feature or product (rgb has no sigma2 to train)");
        }
        if self.max_seconds.is_some_and(|s| s.is_nan() || s <= 0.0) {
            return bad("max_seconds must be positive");
        }
        if !(self.step_ratio > 0.0 && self.alpha_init > 0.0 && self.alpha_init < 1.0) {
            return bad("step_ratio must be positive and alpha_init in (0, 1)");
        }
        Ok(())
    }
}

/// One supervised ray: camera index and the continuous pixel position of the cell centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetRay {
    pub camera: u32,
    pub u: f32,
    pub v: f32,
}

/// Training targets: rays and their compressed features (`rays.len() x D`).
#[derive(Clone, Debug)]
pub struct FeatureTargets {
    pub cameras: Vec<Camera>,
    pub rays: Vec<TargetRay>,
    pub values: Vec<f32>,
    pub dim: usize,
}

/// The radiance field the feature field is trained against (frozen).
pub struct FrozenRgb<'a> {
    pub field: &'a RadianceField,
    pub occupancy: &'a Occupancy,
    pub step: f32,
}

fn pca_prefix(level: usize) -> String {
    if level == 0 {
        "pca".into()
    } else {
        format!("pca{level}")
    }
}

/// Saves the feature field, its PCA per feature level (the field's channels are the levels'
/// compressed coordinates one after the other) and training state.
pub fn save_feature_field(
    path: &Path,
    f: &FeatureField,
    pcas: &[Pca],
    state: TrainState,
) -> Result<(), clipgrasp_core::CoreError> {
    let r = f.geom.res;
    let m = f.geom.aabb.min;
    let clip_dim = pcas.first().map_or(0, |p| p.dim);
    let mut meta: HashMap<String, String> = [
        ("format", FEATURE_FORMAT.to_string()),
        ("aabb_min", format!("{} {} {}", m.x, m.y, m.z)),
        ("voxel", f.geom.voxel.to_string()),
        ("dim", f.dim.to_string()),
        ("clip_dim", clip_dim.to_string()),
        ("density_shift", f.density_shift.to_string()),
        ("ref_len", f.ref_len.to_string()),
        ("levels", pcas.len().to_string()),
        ("step", state.step.to_string()),
        ("train_seconds", state.train_seconds.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let names: Vec<[String; 3]> = (0..pcas.len())
        .map(|k| {
            let p = pca_prefix(k);
            [
                format!("{p}_mean"),
                format!("{p}_basis"),
                format!("{p}_variance"),
            ]
        })
        .collect();
    let mut tensors: Vec<(&str, Vec<usize>, &[f32])> = vec![
        ("params", vec![r[0], r[1], r[2], f.stride()], &f.params),
        ("background", vec![f.dim], &f.background),
    ];
    for (k, (pca, n)) in pcas.iter().zip(&names).enumerate() {
        let p = pca_prefix(k);
        meta.insert(format!("{p}_explained"), pca.explained.to_string());
        meta.insert(format!("{p}_scale"), pca.scale.to_string());
        meta.insert(format!("{p}_components"), pca.components.to_string());
        tensors.push((&n[0], vec![pca.dim], &pca.mean));
        tensors.push((&n[1], vec![pca.components, pca.dim], &pca.basis));
        tensors.push((&n[2], vec![pca.components], &pca.variance));
    }
    checkpoint::write_tensors(path, &tensors, meta)
}

/// Loads what [`save_feature_field`] wrote: the field, one PCA per level, the state.
pub fn load_feature_field(path: &Path) -> Result<(FeatureField, Vec<Pca>, TrainState), FieldError> {
    let m = Mapped::open(path)?;
    let (st, meta) = m.parse()?;
    let bad = |msg: String| FieldError::CheckpointInvalid {
        path: path.to_path_buf(),
        message: msg,
    };
    if meta.get("format").map(String::as_str) != Some(FEATURE_FORMAT) {
        return Err(bad(format!(
            "metadata `format` is {:?}, expected {FEATURE_FORMAT:?}",
            meta.get("format")
        )));
    }
    let get = |k: &str| -> Result<f64, FieldError> {
        meta.get(k)
            .and_then(|v| v.parse::<f64>().ok())
            .ok_or_else(|| bad(format!("metadata `{k}` missing or malformed")))
    };
    let (dim, clip_dim) = (get("dim")? as usize, get("clip_dim")? as usize);
    let levels = match meta.get("levels") {
        None => 1,
        Some(_) => get("levels")? as usize,
    };
    if levels == 0 || levels > dim {
        return Err(bad(format!(
            "{levels} feature levels for a {dim}-dim field"
        )));
    }
    let shape = st
        .tensor("params")
        .map_err(|_| bad("missing tensor `params`".into()))?
        .shape()
        .to_vec();
    // `dim` comes from text: "1e999" reads as usize::MAX, so `dim + 1` must not overflow.
    let stride = dim.saturating_add(1);
    if shape.len() != 4 || shape[..3].iter().any(|&d| d < 2) || shape[3] != stride {
        return Err(bad(format!(
            "tensor `params` has shape {shape:?}, expected [nx, ny, nz, {stride}]"
        )));
    }
    let geom = checkpoint::geom_from_meta(&meta, [shape[0], shape[1], shape[2]], path)?;
    let mut f = FeatureField::new(
        geom,
        dim,
        get("density_shift")? as f32,
        get("ref_len")? as f32,
    );
    f.params = m.tensor(&st, "params", &shape)?;
    f.background = m.tensor(&st, "background", &[dim])?;
    let mut pcas = Vec::with_capacity(levels);
    for k in 0..levels {
        let p = pca_prefix(k);
        let comps = if levels == 1 {
            dim
        } else {
            get(&format!("{p}_components"))? as usize
        };
        pcas.push(Pca {
            dim: clip_dim,
            components: comps,
            mean: m.tensor(&st, &format!("{p}_mean"), &[clip_dim])?,
            basis: m.tensor(&st, &format!("{p}_basis"), &[comps, clip_dim])?,
            variance: m.tensor(&st, &format!("{p}_variance"), &[comps])?,
            explained: get(&format!("{p}_explained"))? as f32,
            scale: get(&format!("{p}_scale"))? as f32,
        });
    }
    let total: usize = pcas.iter().map(|p| p.components).sum();
    if total != dim {
        return Err(bad(format!(
            "the levels' PCAs keep {total} components but the field has {dim} channels"
        )));
    }
    let state = TrainState {
        step: get("step")? as u64,
        train_seconds: get("train_seconds")?,
        stage: 0,
    };
    Ok((f, pcas, state))
}

/// What one step did.
#[derive(Clone, Copy, Debug)]
pub struct FeatureStepStats {
    /// Mean squared error per feature coordinate.
    pub mse: f64,
    pub rays: usize,
    pub seconds: f64,
}

/// The training loop of the feature field.
pub struct FeatureTrainer<'a> {
    pub cfg: FeatureConfig,
    pub field: FeatureField,
    /// One PCA per feature level; the field's channels are their coordinates in order.
    pub pcas: Vec<Pca>,
    pub state: TrainState,
    rgb: FrozenRgb<'a>,
    targets: FeatureTargets,
    occ: Occupancy,
    grads: Vec<Mutex<FeatureGrads>>,
    adam: SparseAdam,
    adam_bg: SparseAdam,
    pool: Vec<u32>,
    rng: rand::rngs::SmallRng,
}

impl<'a> FeatureTrainer<'a> {
    /// A fresh feature field over the radiance field's box.
    pub fn new(
        cfg: FeatureConfig,
        rgb: FrozenRgb<'a>,
        targets: FeatureTargets,
        pcas: Vec<Pca>,
    ) -> Result<Self, FieldError> {
        cfg.validate()?;
        let comps: usize = pcas.iter().map(|p| p.components).sum();
        if pcas.is_empty() || targets.dim != comps {
            return Err(FieldError::FeatureConfig(format!(
                "targets have {} dims but the {} level PCAs keep {comps}",
                targets.dim,
                pcas.len()
            )));
        }
        let geom = GridGeom::with_points(rgb.field.geom.aabb, cfg.grid_points);
        let shift = shift_for_alpha(cfg.alpha_init, cfg.step_ratio);
        let field = FeatureField::new(geom, comps, shift, geom.voxel);
        Self::with_field(cfg, rgb, targets, field, pcas, TrainState::default())
    }

    /// Continues from `feature.safetensors` (+ `feature_optim.safetensors`) in `run_dir`.
    pub fn resume(
        cfg: FeatureConfig,
        rgb: FrozenRgb<'a>,
        targets: FeatureTargets,
        run_dir: &Path,
    ) -> Result<Self, FieldError> {
        cfg.validate()?;
        let (field, pcas, state) = load_feature_field(&run_dir.join("feature.safetensors"))?;
        if targets.dim != field.dim {
            return Err(FieldError::FeatureConfig(format!(
                "targets have {} dims but the saved field {}",
                targets.dim, field.dim
            )));
        }
        let mut t = Self::with_field(cfg, rgb, targets, field, pcas, state)?;
        let optim = run_dir.join("feature_optim.safetensors");
        if optim.exists() {
            let m = Mapped::open(&optim)?;
            let (st, meta) = m.parse()?;
            if meta.get("step").and_then(|s| s.parse::<u64>().ok()) == Some(state.step) {
                let n = t.field.params.len();
                let d = t.field.dim;
                t.adam.m = m.tensor(&st, "m", &[n])?;
                t.adam.v = m.tensor(&st, "v", &[n])?;
                t.adam_bg.m = m.tensor(&st, "m_background", &[d])?;
                t.adam_bg.v = m.tensor(&st, "v_background", &[d])?;
                let at: u64 = meta
                    .get("adam_t")
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(state.step);
                t.adam.t = at;
                t.adam_bg.t = at;
            }
        }
        Ok(t)
    }

    fn with_field(
        cfg: FeatureConfig,
        rgb: FrozenRgb<'a>,
        targets: FeatureTargets,
        field: FeatureField,
        pcas: Vec<Pca>,
        state: TrainState,
    ) -> Result<Self, FieldError> {
        let threads = rayon::current_num_threads();
        let (b1, b2, eps) = (cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps);
        let aabb = field.geom.aabb;
        let pool: Vec<u32> = (0..targets.rays.len() as u32)
            .filter(|&i| {
                let r = targets.rays[i as usize];
                let cam = &targets.cameras[r.camera as usize];
                aabb.intersect(&cam.ray_at(r.u, r.v)).is_some()
            })
            .collect();
        if pool.is_empty() {
            return Err(FieldError::NoFeatureRays);
        }
        let mut t = Self {
            occ: Occupancy::full(&field.geom),
            grads: (0..threads)
                .map(|_| Mutex::new(FeatureGrads::new(&field)))
                .collect(),
            adam: SparseAdam::new(field.params.len(), field.stride(), b1, b2, eps),
            adam_bg: SparseAdam::new(field.dim, field.dim, b1, b2, eps),
            rng: rand::rngs::SmallRng::seed_from_u64(
                cfg.seed ^ state.step.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            ),
            pool,
            cfg,
            field,
            pcas,
            state,
            rgb,
            targets,
        };
        t.update_occupancy();
        Ok(t)
    }

    pub fn feat_step(&self) -> f32 {
        self.cfg.step_ratio * self.field.geom.voxel
    }

    fn update_occupancy(&mut self) {
        self.occ = self
            .field
            .occupancy(self.feat_step(), self.cfg.weight_threshold);
    }

    /// Progress through the schedule, in `[0, 1]`.
    pub fn progress(&self) -> f64 {
        let by_steps = self.state.step as f64 / self.cfg.max_steps as f64;
        let by_time = self
            .cfg
            .max_seconds
            .map_or(0.0, |s| self.state.train_seconds / s);
        by_steps.max(by_time).min(1.0)
    }

    pub fn done(&self) -> bool {
        self.progress() >= 1.0
    }

    /// The scene the rays are marched in (both fields).
    pub fn scene(&self) -> FeatureScene<'_> {
        FeatureScene {
            rgb: self.rgb.field,
            rgb_occ: self.rgb.occupancy,
            rgb_step: self.rgb.step,
            feat: &self.field,
            feat_occ: &self.occ,
            feat_step: self.feat_step(),
            weight_threshold: self.cfg.weight_threshold,
            min_transmittance: self.cfg.min_transmittance,
        }
    }

    /// The sigma2 occupancy of the current field.
    pub fn occupancy(&self) -> &Occupancy {
        &self.occ
    }

    /// One optimisation step.
    pub fn step(&mut self) -> FeatureStepStats {
        let start = Instant::now();
        if self.state.step.is_multiple_of(self.cfg.occupancy_every) {
            self.update_occupancy();
        }
        let b = self.cfg.batch_rays;
        let batch: Vec<u32> = (0..b)
            .map(|_| self.pool[self.rng.random_range(0..self.pool.len())])
            .collect();
        let chunk_seed: u64 = self.rng.random();
        let d = self.field.dim;
        let scale = 1.0 / (d * b) as f32;
        let mode = self.cfg.train_opacity;
        let scene = self.scene();
        let (targets, grads) = (&self.targets, &self.grads);
        let sse: f64 = batch
            .par_chunks(128)
            .enumerate()
            .map(|(ci, rays)| {
                let tid = rayon::current_thread_index().unwrap_or(0) % grads.len();
                let mut g = grads[tid].lock().unwrap_or_else(|e| e.into_inner());
                let mut rng = rand::rngs::SmallRng::seed_from_u64(
                    chunk_seed ^ (ci as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
                );
                let mut sse = 0.0f64;
                for &i in rays {
                    let r = targets.rays[i as usize];
                    let ray = targets.cameras[r.camera as usize].ray_at(r.u, r.v);
                    let target = &targets.values[i as usize * d..(i as usize + 1) * d];
                    sse +=
                        train_ray(&scene, mode, &ray, rng.random(), target, scale, &mut g) as f64;
                }
                sse
            })
            .sum();
        self.apply_adam();
        self.state.step += 1;
        let seconds = start.elapsed().as_secs_f64();
        self.state.train_seconds += seconds;
        FeatureStepStats {
            mse: sse / (d * b) as f64,
            rays: b,
            seconds,
        }
    }

    fn apply_adam(&mut self) {
        let f = self.cfg.lr_final_factor.powf(self.progress() as f32);
        let mut bufs: Vec<&mut FeatureGrads> = self
            .grads
            .iter_mut()
            .map(|m| m.get_mut().unwrap_or_else(|e| e.into_inner()))
            .collect();
        let touched = union_of_marks(&bufs.iter().map(|g| g.marks()).collect::<Vec<_>>());
        for g in bufs.iter_mut() {
            g.clear_marks();
        }
        let mut lr = vec![self.cfg.lr_feature * f; self.field.stride()];
        lr[0] = self.cfg.lr_density * f;
        {
            let mut gs: Vec<&mut [f32]> = bufs.iter_mut().map(|g| &mut g.params[..]).collect();
            self.adam
                .step(&mut self.field.params, &mut gs, &touched, &lr);
        }
        let lr_bg = vec![self.cfg.lr_feature * f; self.field.dim];
        let mut gb: Vec<&mut [f32]> = bufs.iter_mut().map(|g| &mut g.background[..]).collect();
        self.adam_bg
            .step(&mut self.field.background, &mut gb, &[0], &lr_bg);
    }

    /// Writes `feature.safetensors` and `feature_optim.safetensors` atomically.
    pub fn save(&self, run_dir: &Path) -> Result<(), FieldError> {
        let p = run_dir.join("feature.safetensors");
        save_feature_field(&p, &self.field, &self.pcas, self.state)?;
        let o = run_dir.join("feature_optim.safetensors");
        let meta = [
            ("step", self.state.step.to_string()),
            ("adam_t", self.adam.t.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let (n, d) = (self.field.params.len(), self.field.dim);
        checkpoint::write_tensors(
            &o,
            &[
                ("m", vec![n], &self.adam.m),
                ("v", vec![n], &self.adam.v),
                ("m_background", vec![d], &self.adam_bg.m),
                ("v_background", vec![d], &self.adam_bg.v),
            ],
            meta,
        )
        .map_err(FieldError::from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the fuzzer in a build with overflow checks (`dim` "1e999" panicked on
    /// `dim + 1`): a dimension no tensor can have is refused.
    #[test]
    fn a_huge_dim_in_the_metadata_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("feature.safetensors");
        let meta: HashMap<String, String> = [
            ("format", FEATURE_FORMAT),
            ("aabb_min", "-0.5 -0.5 -0.5"),
            ("voxel", "0.5"),
            ("dim", "1e999"),
            ("clip_dim", "6"),
            ("density_shift", "-4"),
            ("ref_len", "0.5"),
            ("levels", "2"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        let params = vec![0.0f32; 2 * 2 * 2 * 5];
        let background = vec![0.0f32; 4];
        let tensors: Vec<(&str, Vec<usize>, &[f32])> = vec![
            ("params", vec![2, 2, 2, 5], &params),
            ("background", vec![4], &background),
        ];
        checkpoint::write_tensors(&p, &tensors, meta).expect("write");
        let e = match load_feature_field(&p) {
            Ok(_) => panic!("a dim of 1e999 was accepted"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains("tensor `params` has shape"), "{e}");
    }
}
