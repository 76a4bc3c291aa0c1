//! A loaded run ready for queries: both fields, the CLIP text tower of the encoder the feature
//! maps came from, the training cameras, and the surface clouds of each opacity mode (computed
//! once, cached in memory and in the run folder as `surface_<mode>.safetensors`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use clipgrasp_core::Camera;
use clipgrasp_encoder::Clip;
use clipgrasp_field::{
    open_feature, FeatureScene, FieldError, LoadedFeature, Opacity, RenderedView, SurfaceCloud,
};
use serde::{Deserialize, Serialize};

use crate::defaults::{QueryDefaults, QueryDefaultsError};
use crate::ground::{
    ground_points, grow_cluster, threshold, GroundParams, Grounding, LevelChoice, SupportOut,
    Timing, WithinOut,
};
use crate::relevancy::{QueryEmbeddings, Score, Scorer, CANONICAL_NEGATIVES};
use crate::support::{fit_support_plane, SupportParams, SupportPlane};

#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error(transparent)]
    Encoder(#[from] clipgrasp_encoder::EncoderError),
    #[error(transparent)]
    Data(#[from] clipgrasp_data::DataError),
    #[error("empty query text")]
    EmptyText,
    #[error("model {model} embeds text in {got} dims but the feature field of {run} was trained on {want}-dim features (another model?)")]
    Dim {
        model: String,
        run: PathBuf,
        got: usize,
        want: usize,
    },
    #[error("level {level} requested, but the feature field of {run} has {levels} level(s) (0..{levels})")]
    Level {
        level: usize,
        levels: usize,
        run: PathBuf,
    },
    #[error("--within {text:?} grounds nothing in {run}: no surface point is relevant to it")]
    WithinNothing { text: String, run: PathBuf },
    #[error(transparent)]
    Defaults(#[from] QueryDefaultsError),
}

/// How surface clouds are extracted (serde defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SurfaceParams {
    /// Every `stride`-th pixel of every training view casts a ray.
    pub stride: u32,
    /// Rays of lower opacity are dropped.
    pub min_opacity: f32,
    /// Points are merged per cell of this side; 0 = half a feature voxel.
    pub merge_voxel: f32,
}

impl Default for SurfaceParams {
    fn default() -> Self {
        Self {
            stride: 4,
            min_opacity: 0.5,
            merge_voxel: 0.0,
        }
    }
}

/// One grounding request.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundRequest {
    pub text: String,
    /// Part query as the paper's difference, scored only on the minus text's object (found
    /// as a `within` object is; LERF: without the pointwise gate of [`Scorer`]). If the
    /// minus text grounds nothing, everywhere (LERF: with the gate).
    pub minus: Option<String>,
    /// Empty: LERF's canonical negatives.
    pub negatives: Vec<String>,
    /// `None`: the model's score ([`QueryEngine::score_or_default`]).
    pub score: Option<Score>,
    pub opacity: Opacity,
    pub params: GroundParams,
    /// The feature level to score; `None`: the level where the text is most relevant.
    pub level: Option<usize>,
    /// Object-conditioned query (LERF-TOGO): ground this text first and score only the
    /// surface points inside the box of its best cluster grown to the whole object
    /// ([`crate::grow_cluster`], down to [`WITHIN_GROW_KEEP`]).
    pub within: Option<String>,
}

impl GroundRequest {
    /// Defaults: the model's score ([`QueryDefaults`]), product opacity, canonical
    /// negatives, level chosen per query.
    pub fn new(text: &str) -> Self {
        Self {
            text: text.to_string(),
            minus: None,
            negatives: vec![],
            score: None,
            opacity: Opacity::Product,
            params: GroundParams::default(),
            level: None,
            within: None,
        }
    }
}

/// Text embeddings kept in memory per engine (the cache is emptied when full).
const TEXT_CACHE: usize = 1024;

/// Margin (world units) around the box of a `within` object that still counts as inside.
pub const WITHIN_MARGIN: f64 = 0.01;

/// Relative relevancy down to which a `within` object's best cluster grows (see
/// [`grow_cluster`]): its points above the grounding's `keep` are the seeds.
pub const WITHIN_GROW_KEEP: f32 = 0.5;

/// A query scored on a surface cloud: the chosen level and every point's relevancy (NaN
/// outside the object it was scored inside).
#[derive(Clone, Debug)]
pub struct Scored {
    pub level: usize,
    pub scores: Vec<f32>,
    /// Highest relevancy at each level scored (NaN for levels not scored).
    pub level_max: Vec<f32>,
    /// The grounding of the object scored inside: the `within` text, or a difference's
    /// minus text.
    pub within: Option<Box<Grounding>>,
    /// The support plane whose points were left out.
    pub support: Option<SupportOut>,
}

/// Masks each level's scores (NaN outside `mask`) and keeps the level of [`choose_level`]:
/// `(level, its scores, the highest score of every level)` (NaN for levels not given).
pub fn pick_level(
    levels: usize,
    per_level: Vec<(usize, Vec<f32>)>,
    mask: Option<&[bool]>,
) -> (usize, Vec<f32>, Vec<f32>) {
    let mut level_max = vec![f32::NAN; levels];
    let mut kept: Vec<(usize, Vec<f32>)> = Vec::with_capacity(per_level.len());
    for (k, mut scores) in per_level {
        if let Some(m) = mask {
            for (s, &inside) in scores.iter_mut().zip(m) {
                if !inside {
                    *s = f32::NAN;
                }
            }
        }
        if let Some(slot) = level_max.get_mut(k) {
            *slot = scores
                .iter()
                .copied()
                .filter(|s| s.is_finite())
                .fold(f32::NAN, f32::max);
        }
        kept.push((k, scores));
    }
    let chosen = choose_level(&level_max);
    let i = kept
        .iter()
        .position(|(k, _)| Some(*k) == chosen)
        .unwrap_or(0);
    if kept.is_empty() {
        return (0, Vec::new(), level_max);
    }
    let (level, scores) = kept.swap_remove(i);
    (level, scores, level_max)
}

/// The level with the highest maximum relevancy (LangSplat's choice); ties and NaNs go to the
/// finest level. `None` when no level has a finite score.
pub fn choose_level(level_max: &[f32]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (k, &m) in level_max.iter().enumerate() {
        if m.is_finite() && best.is_none_or(|b| m > level_max[b]) {
            best = Some(k);
        }
    }
    best
}

pub struct QueryEngine {
    pub dir: PathBuf,
    pub run: LoadedFeature,
    pub clip: Clip,
    /// The text encoder's query defaults (its folder's `query_defaults.json`).
    pub defaults: QueryDefaults,
    /// Cameras of the training frames (where the surface rays come from).
    pub cameras: Vec<Camera>,
    pub surface: SurfaceParams,
    /// How the support plane of each surface cloud is found.
    pub support: SupportParams,
    clouds: Mutex<HashMap<Opacity, Arc<SurfaceCloud>>>,
    planes: Mutex<HashMap<(Opacity, usize), Option<SupportPlane>>>,
    texts: Mutex<HashMap<String, Vec<f32>>>,
}

fn cache_key(dir: &Path, run: &LoadedFeature, p: &SurfaceParams, mode: Opacity) -> String {
    let stamp = |f: &Path| {
        std::fs::metadata(f)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos())
    };
    format!(
        "{mode}|{}|{}|{}|{}|{}|{}",
        p.stride,
        p.min_opacity,
        p.merge_voxel,
        stamp(&dir.join("feature.safetensors")),
        stamp(&run.config.rgb_run.join("rgb.safetensors")),
        run.field.dim
    )
}

impl QueryEngine {
    /// Opens a run with both fields; `model` overrides the encoder recorded in the run.
    pub fn open(dir: &Path, model: Option<&str>) -> Result<Self, QueryError> {
        let run = open_feature(dir)?;
        let spec = model.unwrap_or(&run.config.model).to_string();
        let clip = Clip::load(&spec)?;
        if clip.model.dim() != run.config.clip_dim {
            return Err(QueryError::Dim {
                model: spec,
                run: dir.to_path_buf(),
                got: clip.model.dim(),
                want: run.config.clip_dim,
            });
        }
        let defaults = match &clip.dir {
            Some(d) => QueryDefaults::read(d)?,
            None => QueryDefaults::default(),
        };
        let ds = clipgrasp_data::load_transforms(&run.config.data)?;
        let cameras = ds.frames.iter().map(|f| f.camera).collect();
        Ok(Self {
            dir: dir.to_path_buf(),
            run,
            clip,
            defaults,
            cameras,
            surface: SurfaceParams::default(),
            support: SupportParams::default(),
            clouds: Mutex::new(HashMap::new()),
            planes: Mutex::new(HashMap::new()),
            texts: Mutex::new(HashMap::new()),
        })
    }

    fn embed_one(&self, text: &str) -> Result<Vec<f32>, QueryError> {
        let text = text.trim();
        if text.is_empty() {
            return Err(QueryError::EmptyText);
        }
        if let Some(e) = self
            .texts
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(text)
        {
            return Ok(e.clone());
        }
        let (_, e) = self.clip.embed_text(text)?;
        let mut texts = self.texts.lock().unwrap_or_else(|e| e.into_inner());
        // Bounded for long-lived front ends (the viewer, the ROS node) fed arbitrary texts.
        if texts.len() >= TEXT_CACHE {
            texts.clear();
        }
        texts.insert(text.to_string(), e.clone());
        Ok(e)
    }

    /// Embeds a query's texts (cached per text).
    pub fn embed(
        &self,
        text: &str,
        minus: Option<&str>,
        negatives: &[String],
    ) -> Result<QueryEmbeddings, QueryError> {
        let negs: Vec<String> = if negatives.is_empty() {
            CANONICAL_NEGATIVES.iter().map(|s| s.to_string()).collect()
        } else {
            negatives.to_vec()
        };
        Ok(QueryEmbeddings {
            text: self.embed_one(text)?,
            minus: minus.map(|m| self.embed_one(m)).transpose()?,
            negatives: negs
                .iter()
                .map(|n| self.embed_one(n))
                .collect::<Result<_, _>>()?,
        })
    }

    /// `Ok` when the run has feature level `level`.
    pub fn check_level(&self, level: usize) -> Result<(), QueryError> {
        let levels = self.run.level_count();
        if level >= levels {
            return Err(QueryError::Level {
                level,
                levels,
                run: self.dir.clone(),
            });
        }
        Ok(())
    }

    /// `score`, or the model's when `None`.
    pub fn score_or_default(&self, score: Option<Score>) -> Score {
        score.unwrap_or(self.defaults.score)
    }

    /// A scorer of the first level (the only one of a one-level run).
    pub fn scorer(&self, q: &QueryEmbeddings, score: Score) -> Result<Scorer, QueryError> {
        self.scorer_at(q, score, 0)
    }

    /// A scorer of feature level `level`.
    pub fn scorer_at(
        &self,
        q: &QueryEmbeddings,
        score: Score,
        level: usize,
    ) -> Result<Scorer, QueryError> {
        self.check_level(level)?;
        Ok(Scorer::at_level(
            &self.run.pcas[level],
            q,
            score,
            self.run.level_channels(level),
        )?)
    }

    /// Scores `q` on `cloud` as `req` asks: inside the `within` object only (for a
    /// difference, inside the minus text's object), at the forced level or at the level
    /// where the query is most relevant.
    pub fn score_cloud(
        &self,
        req: &GroundRequest,
        q: &QueryEmbeddings,
        cloud: &SurfaceCloud,
    ) -> Result<Scored, QueryError> {
        let levels = self.run.level_count();
        let candidates: Vec<usize> = match req.level {
            Some(k) if k < levels => vec![k],
            Some(level) => {
                return Err(QueryError::Level {
                    level,
                    levels,
                    run: self.dir.clone(),
                })
            }
            None => (0..levels).collect(),
        };
        let (above, support) = match self.support_mask(req, cloud) {
            Some((mask, out)) => (Some(mask), Some(out)),
            None => (None, None),
        };
        // The object the query is scored inside: the `within` text's, or for a difference
        // the minus text's (its part lies on it). A difference whose minus text grounds
        // nothing is scored everywhere (LERF: with the pointwise gate).
        let on_object = req.within.is_none() && req.minus.is_some();
        let (mask, within) = match (&req.within, &req.minus) {
            (Some(text), _) => {
                let (m, g) = self.object_region(req, text, cloud, above.as_deref())?;
                (Some(m), Some(g))
            }
            (None, Some(text)) if on_object => {
                match self.object_region(req, text, cloud, above.as_deref()) {
                    Ok((m, g)) => (Some(m), Some(g)),
                    Err(QueryError::WithinNothing { .. }) => (above, None),
                    Err(e) => return Err(e),
                }
            }
            _ => (above, None),
        };
        let ungate = on_object && within.is_some();
        let mut per_level = Vec::with_capacity(candidates.len());
        for k in candidates {
            let mut sc = self.scorer_at(q, self.score_or_default(req.score), k)?;
            if ungate {
                sc = sc.on_the_object();
            }
            per_level.push((k, sc.score_all(&cloud.features, cloud.dim)));
        }
        let (level, scores, level_max) = pick_level(levels, per_level, mask.as_deref());
        Ok(Scored {
            level,
            scores,
            level_max,
            within,
            support,
        })
    }

    /// The surface points of the object `text` grounds on `cloud` (LERF-TOGO): its best
    /// cluster grown to the object's ends ([`grow_cluster`]), boxed with [`WITHIN_MARGIN`],
    /// and `above` the support plane; with the object's grounding.
    fn object_region(
        &self,
        req: &GroundRequest,
        text: &str,
        cloud: &SurfaceCloud,
        above: Option<&[bool]>,
    ) -> Result<(Vec<bool>, Box<Grounding>), QueryError> {
        let object = GroundRequest {
            text: text.to_string(),
            minus: None,
            level: None,
            within: None,
            ..req.clone()
        };
        let t0 = Instant::now();
        let qo = self.embed(text, None, &req.negatives)?;
        let so = self.score_cloud(&object, &qo, cloud)?;
        let scores = so.scores.clone();
        let mut g = self.ground_scored(&object, so, cloud, 0.0, t0);
        let nothing = || QueryError::WithinNothing {
            text: text.to_string(),
            run: self.dir.clone(),
        };
        let core = g.clusters.first().ok_or_else(nothing)?;
        // The object's core grown to its ends (see `grow_cluster`).
        let high = threshold(g.relevancy_range, object.params.keep);
        let seeds: Vec<u32> = (0..cloud.points.len() as u32)
            .filter(|&i| {
                scores[i as usize] >= high && core.obb.contains(cloud.points[i as usize], 0.0)
            })
            .collect();
        let low = threshold(g.relevancy_range, WITHIN_GROW_KEEP);
        if let Some(grown) = grow_cluster(
            &cloud.points,
            &scores,
            &seeds,
            low,
            3.0 * self.merge_voxel(),
        ) {
            g.clusters[0] = grown;
        }
        let c = &g.clusters[0];
        let m: Vec<bool> = cloud
            .points
            .iter()
            .enumerate()
            .map(|(i, p)| above.is_none_or(|a| a[i]) && c.obb.contains(*p, WITHIN_MARGIN))
            .collect();
        if !m.iter().any(|&b| b) {
            return Err(nothing());
        }
        Ok((m, Box::new(g)))
    }

    /// The support plane of `cloud`, the surface cloud of `mode` (found on first use, then
    /// cached per mode and cloud size).
    pub fn support_plane(&self, mode: Opacity, cloud: &SurfaceCloud) -> Option<SupportPlane> {
        let mut planes = self.planes.lock().unwrap_or_else(|e| e.into_inner());
        planes
            .entry((mode, cloud.points.len()))
            .or_insert_with(|| {
                let viewpoints: Vec<[f32; 3]> =
                    self.cameras.iter().map(|c| c.origin().to_array()).collect();
                let plane = fit_support_plane(
                    &cloud.points,
                    &viewpoints,
                    &self.support,
                    4.0 * self.merge_voxel(),
                );
                match &plane {
                    Some(p) => tracing::info!(
                        "support plane ({mode} opacity): normal {:.3?}, {:.0}% of the surface, rms {:.4}",
                        p.normal,
                        100.0 * p.inlier_fraction,
                        p.rms
                    ),
                    None => tracing::info!("no support plane in the {mode} surface cloud"),
                }
                plane
            })
            .clone()
    }

    /// Which points of `cloud` a request scores when the support plane is left out: `true`
    /// above the clearance. `None` when the request keeps the plane or the cloud has none.
    fn support_mask(
        &self,
        req: &GroundRequest,
        cloud: &SurfaceCloud,
    ) -> Option<(Vec<bool>, SupportOut)> {
        if req.params.keep_support {
            return None;
        }
        let plane = self.support_plane(req.opacity, cloud)?;
        // Never under one merge cell: a perfectly flat table would otherwise keep its points.
        let clearance = if req.params.support_clearance > 0.0 {
            req.params.support_clearance
        } else {
            plane.clearance().max(self.merge_voxel())
        };
        let mask: Vec<bool> = cloud
            .points
            .iter()
            .map(|p| plane.height(*p) >= clearance)
            .collect();
        let dropped = mask.iter().filter(|&&b| !b).count();
        Some((
            mask,
            SupportOut {
                plane,
                clearance,
                dropped,
            },
        ))
    }

    fn merge_voxel(&self) -> f32 {
        if self.surface.merge_voxel > 0.0 {
            self.surface.merge_voxel
        } else {
            0.5 * self.run.field.geom.voxel
        }
    }

    /// The surface cloud of `mode` (computed on first use, then cached).
    pub fn surface_cloud(&self, mode: Opacity) -> Arc<SurfaceCloud> {
        if let Some(c) = self
            .clouds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&mode)
        {
            return c.clone();
        }
        let key = cache_key(&self.dir, &self.run, &self.surface, mode);
        let path = self.dir.join(format!("surface_{mode}.safetensors"));
        let cloud =
            SurfaceCloud::load_cached(&path, &key, self.run.field.dim).unwrap_or_else(|| {
                let t = Instant::now();
                let c = self.run.surface_cloud(
                    &self.cameras,
                    mode,
                    self.surface.stride,
                    self.surface.min_opacity,
                    self.merge_voxel(),
                );
                tracing::info!(
                    "surface cloud ({mode} opacity): {} points from {} views in {:.1}s",
                    c.points.len(),
                    self.cameras.len(),
                    t.elapsed().as_secs_f64()
                );
                if let Err(e) = c.save(&path, &key) {
                    tracing::warn!("{}: cannot cache the surface cloud: {e}", path.display());
                }
                c
            });
        let cloud = Arc::new(cloud);
        self.clouds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(mode, cloud.clone());
        cloud
    }

    /// Grounds a text query in 3D.
    pub fn ground(&self, req: &GroundRequest) -> Result<Grounding, QueryError> {
        let t0 = Instant::now();
        let q = self.embed(&req.text, req.minus.as_deref(), &req.negatives)?;
        let text_ms = t0.elapsed().as_secs_f64() * 1e3;
        let cloud = self.surface_cloud(req.opacity);
        let t1 = Instant::now();
        let scored = self.score_cloud(req, &q, &cloud)?;
        Ok(self.ground_scored(req, scored, &cloud, text_ms, t1))
    }

    /// Grounds already scored points (for evaluation loops).
    pub fn ground_scored(
        &self,
        req: &GroundRequest,
        scored: Scored,
        cloud: &SurfaceCloud,
        text_ms: f64,
        t1: Instant,
    ) -> Grounding {
        let scores = &scored.scores;
        let g = ground_points(&cloud.points, scores, &req.params, 3.0 * self.merge_voxel());
        let mut kept = g.kept.clone();
        kept.sort_by(|&a, &b| scores[b as usize].total_cmp(&scores[a as usize]));
        kept.truncate(req.params.max_points);
        let points = kept
            .iter()
            .map(|&i| {
                let p = cloud.points[i as usize];
                [p[0], p[1], p[2], scores[i as usize]]
            })
            .collect();
        let multi = self.run.level_count() > 1;
        Grounding {
            query: req.text.clone(),
            minus: req.minus.clone(),
            negatives: if req.negatives.is_empty() {
                CANONICAL_NEGATIVES.iter().map(|s| s.to_string()).collect()
            } else {
                req.negatives.clone()
            },
            score: Some(self.score_or_default(req.score)),
            opacity: Some(req.opacity),
            frame: "world".into(),
            best: g.best,
            clusters: g.clusters,
            points,
            relevancy_range: g.range,
            surface_points: cloud.points.len(),
            timing_ms: Timing {
                text: text_ms,
                ground: t1.elapsed().as_secs_f64() * 1e3,
            },
            ground_truth: None,
            level: multi.then(|| LevelChoice {
                index: scored.level,
                name: self.run.level_name(scored.level),
                forced: req.level.is_some(),
                max_relevancy: scored
                    .level_max
                    .iter()
                    .map(|m| m.is_finite().then_some(*m))
                    .collect(),
            }),
            within: scored.within.map(|w| WithinOut {
                text: w.query.clone(),
                obb: w.clusters.first().map(|c| c.obb.clone()),
                best: w.best.clone(),
            }),
            support: scored.support,
        }
    }

    /// Relevancy of every pixel of `camera` under `mode` (the scorer picks the level).
    pub fn heatmap(&self, camera: &Camera, scorer: &Scorer, mode: Opacity) -> Vec<f32> {
        self.heatmap_in(&self.run.scene(), camera, scorer, mode)
    }

    /// [`Self::heatmap`] with another march of the same fields (e.g. the viewer's coarser
    /// display settings).
    pub fn heatmap_in(
        &self,
        scene: &FeatureScene<'_>,
        camera: &Camera,
        scorer: &Scorer,
        mode: Opacity,
    ) -> Vec<f32> {
        use rayon::prelude::*;
        // As `render_features` then `score_all`, fused per row: one feature vector per worker
        // instead of a W x H x D buffer.
        let (w, h, d) = (
            camera.width as usize,
            camera.height as usize,
            self.run.field.dim,
        );
        let mut scores = vec![0.0f32; w * h];
        scores.par_chunks_mut(w.max(1)).enumerate().for_each_init(
            || vec![0.0f32; d],
            |f, (y, row)| {
                for (x, s) in row.iter_mut().enumerate() {
                    let ray = camera.pixel_ray(x as u32, y as u32);
                    scene.render_ray(mode, &ray, 0.5, true, f);
                    *s = scorer.score(f);
                }
            },
        );
        scores
    }

    /// The RGB render of `camera` (for overlays).
    pub fn render_rgb(&self, camera: &Camera) -> RenderedView {
        self.run.rgb.render(camera)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_level_of_highest_relevancy_wins() {
        assert_eq!(choose_level(&[0.6, 0.8, 0.7]), Some(1));
        assert_eq!(choose_level(&[0.8, 0.8]), Some(0), "ties go to the finest");
        assert_eq!(choose_level(&[f32::NAN, 0.1]), Some(1));
        assert_eq!(choose_level(&[f32::NAN]), None);
        assert_eq!(choose_level(&[]), None);
    }

    #[test]
    fn within_masks_before_the_level_is_chosen() {
        // Three points; the object covers points 1 and 2. Level 0 is most relevant at point 0
        // (outside the object, 0.9), level 1 inside it (0.7 at point 2).
        let per_level = vec![(0, vec![0.9, 0.5, 0.4]), (1, vec![0.2, 0.6, 0.7])];
        let (level, scores, max) = pick_level(2, per_level.clone(), None);
        assert_eq!((level, max), (0, vec![0.9, 0.7]));
        assert_eq!(scores, vec![0.9, 0.5, 0.4]);
        let mask = [false, true, true];
        let (level, scores, max) = pick_level(2, per_level, Some(&mask));
        assert_eq!(level, 1);
        assert_eq!(max, vec![0.5, 0.7]);
        assert!(scores[0].is_nan());
        assert_eq!(&scores[1..], &[0.6, 0.7]);
        // A forced level: only it is scored, the others stay NaN.
        let (level, _, max) = pick_level(3, vec![(2, vec![0.1, 0.3, 0.2])], Some(&mask));
        assert_eq!(level, 2);
        assert!(max[0].is_nan() && max[1].is_nan());
        assert_eq!(max[2], 0.3);
    }
}
