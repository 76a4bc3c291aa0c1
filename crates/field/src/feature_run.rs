//! The feature field's part of a run folder: `feature_config.json` ([`FeatureRunConfig`]:
//! where the radiance field, the training frames and the feature maps came from, the encoder
//! model, and the full [`FeatureConfig`]), `feature.safetensors` (grid + PCA),
//! `feature_optim.safetensors` (resume state). Opening it checks that the parts belong
//! together, and offers per-view feature rendering and the surface point cloud used by 3D
//! grounding.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use clipgrasp_core::Camera;
use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::FieldError;
use crate::feature::{FeatureField, FeatureScene, Opacity};
use crate::feature_train::{load_feature_field, FeatureConfig};
use crate::grid::Occupancy;
use crate::pca::Pca;
use crate::run::{open_rgb, LoadedRgb};

pub const FEATURE_CONFIG: &str = "feature_config.json";
pub const FEATURE_RUN_FORMAT: &str = "clipgrasp-feature-run-v1";

/// What `feature_config.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureRunConfig {
    /// Always [`FEATURE_RUN_FORMAT`].
    pub format: String,
    /// The radiance-field run the feature field was trained against (`.`: the same folder,
    /// when both fields share one run; empty in older files means the same).
    ///
    /// This path and the next three are stored relative to the run folder when they lie
    /// beside it, else absolute ([`clipgrasp_core::paths`]: an output folder can be moved);
    /// [`read_feature_config`] resolves them, [`FeatureRunConfig::stored`] makes them so.
    pub rgb_run: PathBuf,
    /// The training `transforms*.json`.
    pub data: PathBuf,
    /// The feature-map folder.
    pub features: PathBuf,
    /// Encoder model id or folder (text queries must be embedded with the same model).
    pub model: String,
    /// sha256 of that model's weights when the features were encoded (absent in older runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_sha256: Option<String>,
    /// Encoder mode of the feature maps (`window`, `dense`, `oracle`).
    pub encoder_mode: String,
    /// Dimension of the CLIP features before compression.
    pub clip_dim: usize,
    /// sha256 of every training image (ties the run to its scene).
    pub image_sha256: Vec<String>,
    /// The training frames' cameras are re-read from `data`; their count, for checks.
    pub frames: usize,
    /// Names of the feature levels, finest first (empty: one level).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub levels: Vec<String>,
    pub feature: FeatureConfig,
}

impl FeatureRunConfig {
    /// The paths as the run folder `dir` stores them (see the field docs).
    pub fn stored(&self, dir: &Path) -> Self {
        use clipgrasp_core::{store_model, store_path};
        let mut c = self.clone();
        if !c.rgb_run.as_os_str().is_empty() {
            c.rgb_run = store_path(dir, &c.rgb_run);
        }
        c.data = store_path(dir, &c.data);
        c.features = store_path(dir, &c.features);
        c.model = store_model(dir, &c.model);
        c
    }

    /// The paths the run folder `dir` means by its stored ones.
    fn resolve_paths(&mut self, dir: &Path) {
        use clipgrasp_core::{resolve_model, resolve_path};
        if !self.rgb_run.as_os_str().is_empty() {
            self.rgb_run = resolve_path(dir, &self.rgb_run);
        }
        self.data = resolve_path(dir, &self.data);
        self.features = resolve_path(dir, &self.features);
        self.model = resolve_model(dir, &self.model);
    }
}

/// A radiance field and a feature field ready to query.
pub struct LoadedFeature {
    pub config: FeatureRunConfig,
    pub rgb: LoadedRgb,
    pub field: FeatureField,
    /// One PCA per feature level ([`LoadedFeature::level_channels`]).
    pub pcas: Vec<Pca>,
    pub occupancy: Occupancy,
    pub feat_step: f32,
}

/// Reads `feature_config.json` of a run folder.
pub fn read_feature_config(dir: &Path) -> Result<FeatureRunConfig, FieldError> {
    let path = dir.join(FEATURE_CONFIG);
    if !path.is_file() {
        return Err(FieldError::NoFeatureField {
            dir: dir.to_path_buf(),
        });
    }
    let bad = |message: String| FieldError::BadConfig {
        path: path.clone(),
        message,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
    let mut cfg: FeatureRunConfig = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    cfg.resolve_paths(dir);
    if cfg.format != FEATURE_RUN_FORMAT {
        return Err(bad(format!(
            "format is {:?}, expected {FEATURE_RUN_FORMAT:?}",
            cfg.format
        )));
    }
    cfg.feature.validate().map_err(|e| bad(e.to_string()))?;
    Ok(cfg)
}

/// Opens a run folder with both fields.
pub fn open_feature(dir: &Path) -> Result<LoadedFeature, FieldError> {
    let config = read_feature_config(dir)?;
    let rgb_dir = if config.rgb_run.as_os_str().is_empty() {
        dir.to_path_buf()
    } else {
        config.rgb_run.clone()
    };
    let rgb = open_rgb(&rgb_dir)?;
    let path = dir.join("feature.safetensors");
    if !path.is_file() {
        return Err(FieldError::NoFeatureField {
            dir: dir.to_path_buf(),
        });
    }
    let (field, pcas, _) = load_feature_field(&path)?;
    if let Some(pca) = pcas.iter().find(|p| p.dim != config.clip_dim) {
        return Err(FieldError::BadConfig {
            path: path.clone(),
            message: format!(
                "PCA of {}-dim features but {FEATURE_CONFIG} says {}",
                pca.dim, config.clip_dim
            ),
        });
    }
    if !config.levels.is_empty() && config.levels.len() != pcas.len() {
        return Err(FieldError::BadConfig {
            path: path.clone(),
            message: format!(
                "{} feature levels but {FEATURE_CONFIG} names {}",
                pcas.len(),
                config.levels.len()
            ),
        });
    }
    let feat_step = config.feature.step_ratio * field.geom.voxel;
    let occupancy = field.occupancy(feat_step, config.feature.weight_threshold);
    Ok(LoadedFeature {
        config,
        rgb,
        field,
        pcas,
        occupancy,
        feat_step,
    })
}

impl LoadedFeature {
    /// Number of feature levels.
    pub fn level_count(&self) -> usize {
        self.pcas.len()
    }

    /// The channel range of level `k` in the field's features.
    pub fn level_channels(&self, k: usize) -> std::ops::Range<usize> {
        let start: usize = self.pcas[..k].iter().map(|p| p.components).sum();
        start..start + self.pcas[k].components
    }

    /// Name of level `k` (`level-<k>` when the run has no names).
    pub fn level_name(&self, k: usize) -> String {
        self.config
            .levels
            .get(k)
            .cloned()
            .unwrap_or_else(|| format!("level-{k}"))
    }
}

/// A rendered feature view: `D` compressed coordinates per pixel (normalised by nothing:
/// background included) and the opacity.
pub struct FeatureView {
    pub width: u32,
    pub height: u32,
    pub dim: usize,
    pub features: Vec<f32>,
    pub opacity: Vec<f32>,
}

/// Surface points of the scene under an opacity mode: for each ray, the median termination
/// point (transmittance 0.5) and the weight-averaged feature of the ray, merged per cell of
/// side `merge_voxel`.
#[derive(Clone, Debug, Default)]
pub struct SurfaceCloud {
    pub dim: usize,
    pub points: Vec<[f32; 3]>,
    /// `points.len() x dim`.
    pub features: Vec<f32>,
    /// Rays merged into each point.
    pub counts: Vec<u32>,
}

impl SurfaceCloud {
    /// Reads a cloud cached by [`SurfaceCloud::save`] when it was saved under `key` with
    /// features of `dim` values; `None` for a missing, stale or unreadable cache.
    pub fn load_cached(path: &Path, key: &str, dim: usize) -> Option<SurfaceCloud> {
        let m = crate::checkpoint::Mapped::open(path).ok()?;
        let (st, meta) = m.parse().ok()?;
        if meta.get("key").map(String::as_str) != Some(key) {
            return None;
        }
        let n: usize = meta.get("points")?.parse().ok()?;
        let pts = m.tensor(&st, "points", &[n, 3]).ok()?;
        let features = m.tensor(&st, "features", &[n, dim]).ok()?;
        let counts = m.tensor(&st, "counts", &[n]).ok()?;
        Some(SurfaceCloud {
            dim,
            points: pts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            features,
            counts: counts.iter().map(|&c| c as u32).collect(),
        })
    }

    /// Caches the cloud at `path` (safetensors: `points [n, 3]`, `features [n, dim]`,
    /// `counts [n]`, metadata `key` and `points`), atomically.
    pub fn save(&self, path: &Path, key: &str) -> Result<(), clipgrasp_core::CoreError> {
        let n = self.points.len();
        let pts: Vec<f32> = self.points.iter().flatten().copied().collect();
        let counts: Vec<f32> = self.counts.iter().map(|&v| v as f32).collect();
        let meta = [("key", key.to_string()), ("points", n.to_string())]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        crate::checkpoint::write_tensors(
            path,
            &[
                ("points", vec![n, 3], &pts),
                ("features", vec![n, self.dim], &self.features),
                ("counts", vec![n], &counts),
            ],
            meta,
        )
    }
}

impl LoadedFeature {
    pub fn scene(&self) -> FeatureScene<'_> {
        FeatureScene {
            rgb: &self.rgb.field,
            rgb_occ: &self.rgb.occupancy,
            rgb_step: self.rgb.march.step,
            feat: &self.field,
            feat_occ: &self.occupancy,
            feat_step: self.feat_step,
            weight_threshold: self.config.feature.weight_threshold,
            min_transmittance: self.config.feature.min_transmittance,
        }
    }

    /// Renders the features of every pixel of `camera` under `mode` (pixel centres, rows in
    /// parallel).
    pub fn render_features(&self, camera: &Camera, mode: Opacity) -> FeatureView {
        let (w, h, d) = (camera.width, camera.height, self.field.dim);
        let scene = self.scene();
        let mut features = vec![0.0f32; (w * h) as usize * d];
        let mut opacity = vec![0.0f32; (w * h) as usize];
        features
            .par_chunks_mut(w as usize * d)
            .zip(opacity.par_chunks_mut(w as usize))
            .enumerate()
            .for_each(|(y, (frow, orow))| {
                for x in 0..w as usize {
                    let ray = camera.pixel_ray(x as u32, y as u32);
                    orow[x] = scene
                        .render_ray(mode, &ray, 0.5, true, &mut frow[x * d..(x + 1) * d])
                        .opacity;
                }
            });
        FeatureView {
            width: w,
            height: h,
            dim: d,
            features,
            opacity,
        }
    }

    /// The surface cloud seen from `cameras` (every `stride`-th pixel), rays of opacity below
    /// `min_opacity` dropped, points merged per cell of `merge_voxel`.
    pub fn surface_cloud(
        &self,
        cameras: &[Camera],
        mode: Opacity,
        stride: u32,
        min_opacity: f32,
        merge_voxel: f32,
    ) -> SurfaceCloud {
        let d = self.field.dim;
        let scene = self.scene();
        let stride = stride.max(1);
        let per_cam: Vec<Vec<(Vec3, Vec<f32>)>> = cameras
            .par_iter()
            .map(|cam| {
                let mut v = Vec::new();
                let mut f = vec![0.0f32; d];
                for y in (0..cam.height).step_by(stride as usize) {
                    for x in (0..cam.width).step_by(stride as usize) {
                        let ray = cam.pixel_ray(x, y);
                        let r = scene.render_ray(mode, &ray, 0.5, false, &mut f);
                        let op = r.opacity;
                        if op < min_opacity {
                            continue;
                        }
                        let p = ray.at(r.median_t.unwrap_or(r.depth_sum / op));
                        v.push((p, f.iter().map(|x| x / op).collect()));
                    }
                }
                v
            })
            .collect();
        let mut cloud = SurfaceCloud {
            dim: d,
            ..Default::default()
        };
        let mut sums: Vec<[f32; 3]> = Vec::new();
        let mut index: HashMap<[i32; 3], usize> = HashMap::new();
        let inv = 1.0 / merge_voxel.max(1e-6);
        for (p, f) in per_cam.into_iter().flatten() {
            let key = [
                (p.x * inv).floor() as i32,
                (p.y * inv).floor() as i32,
                (p.z * inv).floor() as i32,
            ];
            let i = *index.entry(key).or_insert_with(|| {
                sums.push([0.0; 3]);
                cloud.counts.push(0);
                cloud.features.extend(std::iter::repeat_n(0.0, d));
                sums.len() - 1
            });
            for a in 0..3 {
                sums[i][a] += p[a];
            }
            cloud.counts[i] += 1;
            for (acc, x) in cloud.features[i * d..(i + 1) * d].iter_mut().zip(&f) {
                *acc += x;
            }
        }
        for (i, s) in sums.iter().enumerate() {
            let n = cloud.counts[i] as f32;
            cloud.points.push([s[0] / n, s[1] / n, s[2] / n]);
            cloud.features[i * d..(i + 1) * d]
                .iter_mut()
                .for_each(|x| *x /= n);
        }
        cloud
    }
}
