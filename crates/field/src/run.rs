//! The run folder of a radiance field: `rgb_config.json` (data, downscale, scene box and the
//! full [`RgbConfig`]: enough to reproduce the run), `rgb.safetensors` (the field),
//! `rgb_optim.safetensors` (resume state), `train_log.jsonl`, and evaluation outputs.

use std::path::{Path, PathBuf};

use clipgrasp_core::{Aabb, Camera};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{self, TrainState};
use crate::error::FieldError;
use crate::grid::Occupancy;
use crate::rgb::{MarchParams, RadianceField};
use crate::train::RgbConfig;

pub const RUN_CONFIG: &str = "rgb_config.json";
pub const RUN_FORMAT: &str = "clipgrasp-run-v1";

/// What `rgb_config.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// Always [`RUN_FORMAT`].
    pub format: String,
    /// The training `transforms*.json`: relative to the run folder when it lies beside it (so
    /// the output folder can be moved), else absolute; [`read_run_config`] resolves it.
    pub data: PathBuf,
    /// Image downscale factor used for training.
    pub downscale: u32,
    /// The scene box the coarse stage covered.
    pub scene_aabb: Aabb,
    pub rgb: RgbConfig,
}

impl RunConfig {
    /// The config as the run folder `dir` stores it: `data` relative to `dir` when it lies
    /// beside it ([`clipgrasp_core::paths`]); [`read_run_config`] resolves it back.
    pub fn stored(&self, dir: &Path) -> Self {
        Self {
            data: clipgrasp_core::store_path(dir, &self.data),
            ..self.clone()
        }
    }
}

/// Reads `rgb_config.json` of a run folder.
pub fn read_run_config(dir: &Path) -> Result<RunConfig, FieldError> {
    let path = dir.join(RUN_CONFIG);
    if !path.is_file() {
        return Err(FieldError::NotARun {
            dir: dir.to_path_buf(),
        });
    }
    let bad = |message: String| FieldError::BadConfig {
        path: path.clone(),
        message,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
    let mut cfg: RunConfig = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    // Stored relative to the run folder when it lies beside it ([`clipgrasp_core::paths`]).
    cfg.data = clipgrasp_core::resolve_path(dir, &cfg.data);
    if cfg.format != RUN_FORMAT {
        return Err(bad(format!(
            "format is {:?}, expected {RUN_FORMAT:?}",
            cfg.format
        )));
    }
    cfg.rgb.validate().map_err(|e| bad(e.to_string()))?;
    Ok(cfg)
}

/// A trained radiance field ready to render.
pub struct LoadedRgb {
    pub config: RunConfig,
    pub field: RadianceField,
    pub state: TrainState,
    pub occupancy: Occupancy,
    pub march: MarchParams,
}

thread_local! {
    /// Radiance fields read from disk by [`open_rgb`] on this thread.
    static RGB_LOADS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// How many radiance fields [`open_rgb`] has read on the calling thread (tests count the
/// reads of one query-to-grasp with it, undisturbed by tests on other threads).
pub fn rgb_loads() -> usize {
    RGB_LOADS.with(std::cell::Cell::get)
}

/// Opens a run folder for rendering.
pub fn open_rgb(dir: &Path) -> Result<LoadedRgb, FieldError> {
    RGB_LOADS.with(|n| n.set(n.get() + 1));
    let config = read_run_config(dir)?;
    let path = dir.join("rgb.safetensors");
    if !path.is_file() {
        return Err(FieldError::NoRgbField {
            dir: dir.to_path_buf(),
        });
    }
    let (field, state) = checkpoint::load_field(&path)?;
    let march = MarchParams {
        step: config.rgb.step_ratio * field.geom.voxel,
        weight_threshold: config.rgb.weight_threshold,
        min_transmittance: config.rgb.min_transmittance,
        background: config.rgb.background,
    };
    let occupancy = field.occupancy(march.step, march.weight_threshold);
    Ok(LoadedRgb {
        config,
        field,
        state,
        occupancy,
        march,
    })
}

impl LoadedRgb {
    /// Renders every pixel of `camera` (see [`render_view`]).
    pub fn render(&self, camera: &Camera) -> RenderedView {
        render_view(&self.field, &self.occupancy, camera, &self.march)
    }
}

/// A rendered view: colour, accumulated opacity, and depth (distance along the ray, weighted
/// mean over the samples; 0 where nothing was hit).
pub struct RenderedView {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<[f32; 3]>,
    pub opacity: Vec<f32>,
    pub depth: Vec<f32>,
}

/// Renders every pixel of `camera` in parallel (pixel centres, no jitter).
pub fn render_view(
    field: &RadianceField,
    occ: &Occupancy,
    camera: &Camera,
    mp: &MarchParams,
) -> RenderedView {
    let (w, h) = (camera.width, camera.height);
    let rows: Vec<Vec<(crate::rgb::RayOutput, f32)>> = (0..h)
        .into_par_iter()
        .map(|y| {
            (0..w)
                .map(|x| {
                    let o = field.render_ray(occ, &camera.pixel_ray(x, y), mp, 0.5);
                    let d = if o.opacity > 1e-3 {
                        o.depth_sum / o.opacity
                    } else {
                        0.0
                    };
                    (o, d)
                })
                .collect()
        })
        .collect();
    let mut v = RenderedView {
        width: w,
        height: h,
        rgb: Vec::with_capacity((w * h) as usize),
        opacity: Vec::new(),
        depth: Vec::new(),
    };
    for (o, d) in rows.into_iter().flatten() {
        v.rgb.push(o.rgb);
        v.opacity.push(o.opacity);
        v.depth.push(d);
    }
    v
}
