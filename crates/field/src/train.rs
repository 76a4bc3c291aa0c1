//! Training of the radiance field: random rays from all training images, fused per-ray
//! forward/backward in parallel (one gradient buffer per rayon thread), sparse Adam on the grid
//! points a batch touched, coarse-to-fine growth (a coarse grid over the scene box finds the
//! occupied region; the grid then shrinks to it and grows, DVGO style), occupancy updates for
//! empty-space skipping, and atomic checkpoints for `--resume`.
//!
//! The schedule runs on a progress `p in [0, 1]`: `p = max(step / max_steps, t / max_seconds)`,
//! so a run given a time budget passes through every stage within it.

use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use clipgrasp_core::{Aabb, Camera};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adam::{union_of_marks, Partition, SparseAdam};
use crate::checkpoint::{self, TrainState};
use crate::error::FieldError;
use crate::grid::{GridGeom, Occupancy};
use crate::rgb::{shift_for_alpha, train_ray, Grads, MarchParams, RadianceField, RayLoss};
use crate::tv::add_laplacian_grad;

/// Every knob of radiance-field training. Written next to the run as `rgb_config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RgbConfig {
    /// Seed of ray sampling and jitter.
    pub seed: u64,
    /// Number of optimisation steps of the full schedule.
    pub max_steps: u64,
    /// Optional time budget in seconds of training (data loading and checkpoint writes
    /// excluded); the schedule is compressed to fit it.
    pub max_seconds: Option<f64>,
    /// Rays per step.
    pub batch_rays: usize,
    /// Background colour the images are composited on (and rendered with).
    pub background: [f32; 3],
    /// Train with a random background colour per ray, composited under the images' alpha
    /// (as instant-ngp does): transparent pixels then cannot be explained by background-coloured
    /// density. No effect on images without alpha.
    pub random_background: bool,
    /// Grid points of the coarse stage (over the whole scene box).
    pub coarse_points: usize,
    /// Steps of the coarse stage (fixed: it must learn the occupied region whatever the budget).
    pub coarse_steps: u64,
    /// SH degree of the coarse stage.
    pub coarse_sh_degree: u32,
    /// Grid points of each fine stage (over the occupied box found by the coarse stage).
    pub fine_points: Vec<usize>,
    /// Progress at which each fine stage starts (same length as `fine_points`, increasing); the
    /// first fine stage never starts before `coarse_steps`.
    pub fine_at: Vec<f64>,
    /// Smallest time budget (`max_seconds`) for which each fine stage runs (missing entries
    /// are 0). A finer grid pays off only with time to train it: the default adds the
    /// 8M-point stage to runs of 20 minutes or more and leaves shorter ones, and every run
    /// without a time budget (`--max-steps`), as they were. The stages that run are the
    /// longest prefix whose thresholds the budget meets; entries beyond `fine_points` are
    /// ignored. A config file without this field (older runs, hand-written configs) gets
    /// none: every fine stage runs.
    #[serde(default)]
    pub fine_min_seconds: Vec<f64>,
    /// SH degree of the fine stages (0, 1 or 2).
    pub sh_degree: u32,
    /// Ray-marching step in voxels of the current grid.
    pub step_ratio: f32,
    /// Opacity per coarse step of an untrained grid (sets the density shift).
    pub alpha_init: f32,
    /// Opacity threshold (per coarse step) of the occupied box computed after the coarse stage.
    pub bbox_alpha_threshold: f32,
    /// Connected components of that occupied set smaller than this fraction of the largest
    /// are ignored for the box (floaters).
    pub bbox_min_component: f64,
    /// Margin, in coarse voxels, added around that box.
    pub bbox_margin_voxels: f32,
    /// Weight threshold below which samples are skipped in the fine stages (also the occupancy
    /// threshold, which makes empty-space skipping lossless).
    pub weight_threshold: f32,
    /// Weight (and occupancy) threshold of the coarse stage; below `alpha_init`, so that only
    /// space the coarse grid has learned to be empty is skipped.
    pub coarse_weight_threshold: f32,
    /// Early ray termination: stop when the transmittance falls below this.
    pub min_transmittance: f32,
    /// Steps between occupancy-grid updates.
    pub occupancy_every: u64,
    /// Adam learning rate of the raw density at the start of the schedule.
    pub lr_density: f32,
    /// Adam learning rate of the SH coefficients at the start of the schedule.
    pub lr_sh: f32,
    /// Learning rates decay exponentially to this factor at the end of the schedule.
    pub lr_final_factor: f32,
    /// Weight of the smoothness prior on the raw density (`tv::add_laplacian_grad`, Plenoxels'
    /// TV), per touched point: the prior's gradient `w * sum_j (x_i - x_j)` over the 6
    /// neighbours is scaled by `w = tv_density / touched points`, like the photometric loss,
    /// which is a mean over the batch's rays. 0 turns it off.
    pub tv_density: f32,
    /// Weight of the same prior on the SH coefficients.
    pub tv_sh: f32,
    /// Weight of DVGO's per-sample colour loss relative to the photometric loss
    /// (`rgb::RayLoss::per_sample`; DVGO uses 0.01 in its fine stage). 0 turns it off.
    pub rgb_per_sample: f32,
    pub adam_beta1: f32,
    pub adam_beta2: f32,
    pub adam_eps: f32,
    /// Seconds between checkpoints.
    pub checkpoint_every_s: f64,
    /// Steps between log lines.
    pub log_every: u64,
}

impl Default for RgbConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            max_steps: 12_000,
            max_seconds: None,
            batch_rays: 8192,
            background: [1.0; 3],
            random_background: true,
            coarse_points: 64 * 64 * 64,
            coarse_steps: 300,
            coarse_sh_degree: 0,
            fine_points: vec![1_000_000, 4_000_000, 8_000_000],
            fine_at: vec![0.0, 0.3, 0.6],
            fine_min_seconds: vec![0.0, 0.0, 1200.0],
            sh_degree: 1,
            step_ratio: 0.5,
            alpha_init: 1e-4,
            bbox_alpha_threshold: 1e-2,
            bbox_min_component: 0.05,
            bbox_margin_voxels: 2.0,
            weight_threshold: 1e-4,
            coarse_weight_threshold: 1e-5,
            min_transmittance: 1e-4,
            occupancy_every: 64,
            lr_density: 0.3,
            lr_sh: 0.1,
            lr_final_factor: 0.3,
            tv_density: 0.0,
            tv_sh: 0.0,
            rgb_per_sample: 0.1,
            adam_beta1: 0.9,
            adam_beta2: 0.99,
            adam_eps: 1e-8,
            checkpoint_every_s: 60.0,
            log_every: 100,
        }
    }
}

impl RgbConfig {
    /// Fine stages a run with this config uses: the longest prefix whose
    /// `fine_min_seconds` the time budget meets (a run without a time budget counts as
    /// budget 0), at least one.
    pub fn fine_stages(&self) -> usize {
        let budget = self.max_seconds.unwrap_or(0.0);
        let n = (0..self.fine_points.len())
            .take_while(|&k| self.fine_min_seconds.get(k).copied().unwrap_or(0.0) <= budget)
            .count();
        n.max(1)
    }

    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |m: String| Err(FieldError::RgbConfig(m));
        if self.fine_points.len() != self.fine_at.len() {
            return bad(format!(
                "fine_points has {} entries but fine_at has {}",
                self.fine_points.len(),
                self.fine_at.len()
            ));
        }
        if self.fine_at.windows(2).any(|w| w[0] > w[1])
            || self.fine_at.iter().any(|&p| !(0.0..=1.0).contains(&p))
        {
            return bad(format!(
                "fine_at {:?} must increase within [0, 1]",
                self.fine_at
            ));
        }
        if self.fine_points.is_empty() {
            return bad("fine_points must name at least one fine stage".into());
        }
        if self.fine_min_seconds.first().is_some_and(|&s| s != 0.0)
            || self
                .fine_min_seconds
                .iter()
                .any(|s| !s.is_finite() || *s < 0.0)
        {
            return bad(format!(
                "fine_min_seconds {:?} must be finite and >= 0, the first 0",
                self.fine_min_seconds
            ));
        }
        if self.sh_degree > 2 || self.coarse_sh_degree > 2 {
            return bad("SH degrees above 2 are not supported".into());
        }
        if self.batch_rays == 0
            || self.max_steps == 0
            || self.occupancy_every == 0
            || self.log_every == 0
        {
            return bad(
                "batch_rays, max_steps, occupancy_every and log_every must be positive".into(),
            );
        }
        if self.max_seconds.is_some_and(|s| s.is_nan() || s <= 0.0) {
            return bad("max_seconds must be positive".into());
        }
        let valid = self.step_ratio > 0.0 && self.alpha_init > 0.0 && self.alpha_init < 1.0;
        if !valid {
            return bad("step_ratio must be positive and alpha_init in (0, 1)".into());
        }
        Ok(())
    }
}

/// Training images in memory: one contiguous buffer of premultiplied RGBA pixels, one camera
/// per image.
#[derive(Debug)]
pub struct TrainImages {
    pub cameras: Vec<Camera>,
    /// Start of each image in `pixels` (plus the total at the end).
    pub offsets: Vec<usize>,
    pub pixels: Vec<[f32; 4]>,
    /// Whether each image has any transparent pixel. Random backgrounds are used only for
    /// images that do: an RGB image (alpha 1 everywhere, e.g. a JPEG) shows its real background.
    pub has_alpha: Vec<bool>,
}

impl TrainImages {
    pub fn new(images: Vec<(Camera, clipgrasp_data::RgbaImage)>) -> Self {
        let mut offsets = vec![0];
        let mut pixels = Vec::with_capacity(images.iter().map(|(_, i)| i.pixels.len()).sum());
        let mut cameras = Vec::with_capacity(images.len());
        let mut has_alpha = Vec::with_capacity(images.len());
        for (c, img) in images {
            pixels.extend_from_slice(&img.pixels);
            offsets.push(pixels.len());
            cameras.push(c);
            has_alpha.push(img.pixels.iter().any(|p| p[3] < 0.999));
        }
        Self {
            cameras,
            offsets,
            pixels,
            has_alpha,
        }
    }

    /// Camera and pixel coordinates of a global pixel index.
    #[inline]
    fn locate(&self, g: usize) -> (usize, u32, u32) {
        let img = self.offsets.partition_point(|&o| o <= g) - 1;
        let local = g - self.offsets[img];
        let w = self.cameras[img].width as usize;
        (img, (local % w) as u32, (local / w) as u32)
    }
}

/// The radiance field's optimiser: one sparse Adam per parameter array, stepped together.
struct Adam {
    density: SparseAdam,
    sh: SparseAdam,
}

impl Adam {
    fn new(f: &RadianceField, cfg: &RgbConfig) -> Self {
        let (b1, b2, eps) = (cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps);
        Self {
            density: SparseAdam::new(f.density.len(), 1, b1, b2, eps),
            sh: SparseAdam::new(f.sh.len(), f.channels(), b1, b2, eps),
        }
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug)]
pub struct StepStats {
    pub mse: f64,
    pub rays: usize,
    pub seconds: f64,
}

/// The training loop state.
pub struct Trainer {
    pub cfg: RgbConfig,
    pub field: RadianceField,
    pub state: TrainState,
    scene_aabb: Aabb,
    data: TrainImages,
    occ: Occupancy,
    grads: Vec<Mutex<Grads>>,
    adam: Adam,
    pool: Vec<u32>,
    rng: rand::rngs::SmallRng,
}

fn coarse_geom(cfg: &RgbConfig, scene: Aabb) -> GridGeom {
    GridGeom::with_points(scene, cfg.coarse_points)
}

impl Trainer {
    /// A fresh run over `scene_aabb`.
    pub fn new(cfg: RgbConfig, data: TrainImages, scene_aabb: Aabb) -> Result<Self, FieldError> {
        cfg.validate()?;
        let geom = coarse_geom(&cfg, scene_aabb);
        let ref_len = geom.voxel;
        let shift = shift_for_alpha(cfg.alpha_init, cfg.step_ratio);
        let field = RadianceField::new(geom, cfg.coarse_sh_degree, shift, ref_len);
        Self::with_field(cfg, data, scene_aabb, field, TrainState::default())
    }

    /// Continues from the checkpoint in `run_dir` (Adam moments restored when present and
    /// matching; otherwise they restart from zero).
    pub fn resume(
        cfg: RgbConfig,
        data: TrainImages,
        scene_aabb: Aabb,
        run_dir: &Path,
    ) -> Result<Self, FieldError> {
        cfg.validate()?;
        let (field, state) = checkpoint::load_field(&run_dir.join("rgb.safetensors"))?;
        let mut t = Self::with_field(cfg, data, scene_aabb, field, state)?;
        let optim = run_dir.join("rgb_optim.safetensors");
        if optim.exists() {
            let m = checkpoint::Mapped::open(&optim)?;
            let (st, meta) = m.parse()?;
            let n = t.field.density.len();
            let ns = t.field.sh.len();
            if meta.get("step").and_then(|s| s.parse::<u64>().ok()) == Some(state.step) {
                let a = &mut t.adam;
                a.density.m = m.tensor(&st, "m_density", &[n])?;
                a.density.v = m.tensor(&st, "v_density", &[n])?;
                a.sh.m = m.tensor(&st, "m_sh", &[ns])?;
                a.sh.v = m.tensor(&st, "v_sh", &[ns])?;
                a.density.t = meta
                    .get("adam_t")
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(state.step);
                a.sh.t = a.density.t;
            } else {
                tracing::warn!(
                    "{}: from another step, Adam moments restart",
                    optim.display()
                );
            }
        }
        Ok(t)
    }

    fn with_field(
        cfg: RgbConfig,
        data: TrainImages,
        scene_aabb: Aabb,
        field: RadianceField,
        state: TrainState,
    ) -> Result<Self, FieldError> {
        let threads = rayon::current_num_threads();
        let rng = rand::rngs::SmallRng::seed_from_u64(
            cfg.seed ^ state.step.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let mut t = Self {
            occ: Occupancy::full(&field.geom),
            grads: (0..threads)
                .map(|_| Mutex::new(Grads::new(&field)))
                .collect(),
            adam: Adam::new(&field, &cfg),
            pool: Vec::new(),
            cfg,
            field,
            state,
            scene_aabb,
            data,
            rng,
        };
        t.rebuild_pool()?;
        t.update_occupancy();
        Ok(t)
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

    pub fn march_params(&self) -> MarchParams {
        let coarse = self.state.stage == 0;
        MarchParams {
            step: self.cfg.step_ratio * self.field.geom.voxel,
            weight_threshold: if coarse {
                self.cfg.coarse_weight_threshold
            } else {
                self.cfg.weight_threshold
            },
            min_transmittance: self.cfg.min_transmittance,
            background: self.cfg.background,
        }
    }

    pub fn occupancy(&self) -> &Occupancy {
        &self.occ
    }

    fn update_occupancy(&mut self) {
        let mp = self.march_params();
        self.occ = self.field.occupancy(mp.step, mp.weight_threshold);
    }

    /// Training pixels whose rays cross the field's box.
    fn rebuild_pool(&mut self) -> Result<(), FieldError> {
        let aabb = self.field.geom.aabb;
        let d = &self.data;
        let per_image: Vec<Vec<u32>> = (0..d.cameras.len())
            .into_par_iter()
            .map(|i| {
                let c = &d.cameras[i];
                let mut v = Vec::new();
                for y in 0..c.height {
                    for x in 0..c.width {
                        if aabb.intersect(&c.pixel_ray(x, y)).is_some() {
                            v.push((d.offsets[i] + (y * c.width + x) as usize) as u32);
                        }
                    }
                }
                v
            })
            .collect();
        self.pool = per_image.concat();
        if self.pool.is_empty() {
            return Err(FieldError::NoRays {
                min: aabb.min.to_array(),
                max: aabb.max.to_array(),
            });
        }
        Ok(())
    }

    /// Moves to the stage the progress calls for (shrinking/growing the grid as needed).
    fn advance_stage(&mut self) -> Result<(), FieldError> {
        let p = self.progress();
        let want = if self.state.step < self.cfg.coarse_steps {
            0
        } else {
            self.cfg
                .fine_at
                .iter()
                .filter(|&&a| a <= p)
                .count()
                .max(1)
                .min(self.cfg.fine_stages())
        };
        if want <= self.state.stage {
            return Ok(());
        }
        let points = self.cfg.fine_points[want - 1];
        let aabb = if self.state.stage == 0 {
            let coarse_step = self.cfg.step_ratio * self.field.geom.voxel;
            let margin = self.cfg.bbox_margin_voxels * self.field.geom.voxel;
            match self.field.occupied_bounds(
                coarse_step,
                self.cfg.bbox_alpha_threshold,
                self.cfg.bbox_min_component,
            ) {
                Some(b) => b.expanded(margin).intersection(&self.scene_aabb),
                None => self.scene_aabb,
            }
        } else {
            self.field.geom.aabb
        };
        let geom = GridGeom::with_points(aabb, points);
        tracing::info!(
            "stage {want}: grid {}x{}x{} (voxel {:.4}) over {:?}..{:?}",
            geom.res[0],
            geom.res[1],
            geom.res[2],
            geom.voxel,
            geom.aabb.min.to_array(),
            geom.aabb.max.to_array()
        );
        self.field = self.field.resampled(geom, self.cfg.sh_degree);
        self.state.stage = want;
        self.adam = Adam::new(&self.field, &self.cfg);
        self.grads = (0..self.grads.len())
            .map(|_| Mutex::new(Grads::new(&self.field)))
            .collect();
        self.rebuild_pool()?;
        self.update_occupancy();
        Ok(())
    }

    /// One optimisation step.
    pub fn step(&mut self) -> Result<StepStats, FieldError> {
        let start = Instant::now();
        self.advance_stage()?;
        if self.state.step.is_multiple_of(self.cfg.occupancy_every) {
            self.update_occupancy();
        }
        let b = self.cfg.batch_rays;
        let batch: Vec<u32> = (0..b)
            .map(|_| self.pool[self.rng.random_range(0..self.pool.len())])
            .collect();
        let chunk_seed: u64 = self.rng.random();
        let mp = self.march_params();
        let loss = RayLoss {
            scale: 1.0 / (3.0 * b as f32),
            per_sample: self.cfg.rgb_per_sample,
        };
        let random_bg = self.cfg.random_background;
        let (field, occ, data, grads) = (&self.field, &self.occ, &self.data, &self.grads);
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
                for &gidx in rays {
                    let (img, x, y) = data.locate(gidx as usize);
                    let ray = data.cameras[img].pixel_ray(x, y);
                    let px = data.pixels[gidx as usize];
                    let mut mp = mp;
                    if random_bg && data.has_alpha[img] {
                        mp.background = [
                            rng.random::<f32>(),
                            rng.random::<f32>(),
                            rng.random::<f32>(),
                        ];
                    }
                    let bg = mp.background;
                    let target = [0, 1, 2].map(|c| px[c] + (1.0 - px[3]) * bg[c]);
                    sse += train_ray(
                        field,
                        occ,
                        &ray,
                        &mp,
                        rng.random::<f32>(),
                        target,
                        loss,
                        &mut g,
                    ) as f64;
                }
                sse
            })
            .sum();
        self.apply_adam();
        self.state.step += 1;
        let seconds = start.elapsed().as_secs_f64();
        self.state.train_seconds += seconds;
        Ok(StepStats {
            mse: sse / (3 * b) as f64,
            rays: b,
            seconds,
        })
    }

    fn lr_factor(&self) -> f32 {
        self.cfg.lr_final_factor.powf(self.progress() as f32)
    }

    /// Sparse Adam over the union of touched points; gradients are summed over the per-thread
    /// buffers and zeroed. Runs in parallel over disjoint index ranges.
    fn apply_adam(&mut self) {
        let f = self.lr_factor();
        let mut bufs: Vec<&mut Grads> = self
            .grads
            .iter_mut()
            .map(|m| m.get_mut().unwrap_or_else(|e| e.into_inner()))
            .collect();
        // Sorted union of the touched points, read off the per-buffer bitsets.
        let touched = union_of_marks(&bufs.iter().map(|g| g.marks()).collect::<Vec<_>>());
        for g in bufs.iter_mut() {
            g.clear_marks();
        }
        if touched.is_empty() {
            return;
        }
        let ch = self.field.channels();
        // The smoothness prior's gradient goes into the first buffer, read off the field before
        // any point moves.
        let (tv_d, tv_s) = (self.cfg.tv_density, self.cfg.tv_sh);
        if (tv_d > 0.0 || tv_s > 0.0) && !bufs.is_empty() {
            let per_point = 1.0 / touched.len() as f32;
            let field = &self.field;
            let part = Partition::new(&touched);
            let Grads { density, sh, .. } = &mut *bufs[0];
            part.parts
                .par_iter()
                .zip(part.split(density, 1))
                .zip(part.split(sh, ch))
                .for_each(|((idx, (lo, gd)), (_, gs))| {
                    let g = &field.geom;
                    add_laplacian_grad(g, &field.density, 1, idx, lo, tv_d * per_point, gd);
                    add_laplacian_grad(g, &field.sh, ch, idx, lo, tv_s * per_point, gs);
                });
        }
        let mut gd: Vec<&mut [f32]> = Vec::with_capacity(bufs.len());
        let mut gs: Vec<&mut [f32]> = Vec::with_capacity(bufs.len());
        for g in bufs.iter_mut() {
            let Grads { density, sh, .. } = &mut **g;
            gd.push(density);
            gs.push(sh);
        }
        let lr_s = vec![self.cfg.lr_sh * f; ch];
        self.adam.density.step(
            &mut self.field.density,
            &mut gd,
            &touched,
            &[self.cfg.lr_density * f],
        );
        self.adam
            .sh
            .step(&mut self.field.sh, &mut gs, &touched, &lr_s);
    }

    /// Writes `rgb.safetensors` and `rgb_optim.safetensors` into `run_dir` atomically.
    pub fn save(&self, run_dir: &Path) -> Result<(), FieldError> {
        let p = run_dir.join("rgb.safetensors");
        checkpoint::save_field(&p, &self.field, self.state)?;
        let o = run_dir.join("rgb_optim.safetensors");
        let meta = [
            ("step", self.state.step.to_string()),
            ("adam_t", self.adam.density.t.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let (n, ns) = (self.field.density.len(), self.field.sh.len());
        checkpoint::write_tensors(
            &o,
            &[
                ("m_density", vec![n], &self.adam.density.m),
                ("v_density", vec![n], &self.adam.density.v),
                ("m_sh", vec![ns], &self.adam.sh.m),
                ("v_sh", vec![ns], &self.adam.sh.v),
            ],
            meta,
        )
        .map_err(FieldError::from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fine_stages_follow_the_time_budget() {
        let c = RgbConfig::default();
        c.validate().unwrap_or_else(|e| panic!("{e}"));
        // no time budget, or a short one: the two stages of before
        assert_eq!(c.fine_stages(), 2);
        let with = |s: f64| RgbConfig {
            max_seconds: Some(s),
            ..RgbConfig::default()
        };
        assert_eq!(with(600.0).fine_stages(), 2);
        assert_eq!(with(1199.9).fine_stages(), 2);
        assert_eq!(with(1200.0).fine_stages(), 3);
        assert_eq!(with(1800.0).fine_stages(), 3);
        // a config without thresholds (older runs) runs every stage
        let old: RgbConfig =
            serde_json::from_str(r#"{"fine_points": [1000, 2000], "fine_at": [0.0, 0.5]}"#)
                .unwrap_or_else(|e| panic!("{e}"));
        assert!(old.fine_min_seconds.is_empty());
        old.validate().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(old.fine_stages(), 2);
        // thresholds are a prefix: a later stage never runs without the earlier ones
        let gap = RgbConfig {
            fine_min_seconds: vec![0.0, 900.0, 0.0],
            max_seconds: Some(600.0),
            ..RgbConfig::default()
        };
        assert_eq!(gap.fine_stages(), 1);
        // entries beyond the fine stages are ignored (a config that sets fine_points alone
        // over the defaults)
        let one = RgbConfig {
            fine_points: vec![1000],
            fine_at: vec![0.0],
            max_seconds: Some(1800.0),
            ..RgbConfig::default()
        };
        one.validate().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(one.fine_stages(), 1);
        for bad in [vec![5.0], vec![0.0, -1.0], vec![0.0, f64::NAN]] {
            let c = RgbConfig {
                fine_min_seconds: bad.clone(),
                ..RgbConfig::default()
            };
            assert!(c.validate().is_err(), "{bad:?} accepted");
        }
    }
}
