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
    open_feature, FeatureRunError, LoadedFeature, Opacity, PcaError, RenderedView, SurfaceCloud,
};
use serde::{Deserialize, Serialize};

use crate::ground::{ground_points, GroundParams, Grounding, Timing};
use crate::relevancy::{QueryEmbeddings, Score, Scorer, CANONICAL_NEGATIVES};

#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error(transparent)]
    Run(#[from] FeatureRunError),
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
    #[error(transparent)]
    Pca(#[from] PcaError),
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
    pub minus: Option<String>,
    /// Empty: LERF's canonical negatives.
    pub negatives: Vec<String>,
    pub score: Score,
    pub opacity: Opacity,
    pub params: GroundParams,
}

impl GroundRequest {
    /// Defaults: LERF score, product opacity, canonical negatives.
    pub fn new(text: &str) -> Self {
        Self {
            text: text.to_string(),
            minus: None,
            negatives: vec![],
            score: Score::Lerf,
            opacity: Opacity::Product,
            params: GroundParams::default(),
        }
    }
}

pub struct QueryEngine {
    pub dir: PathBuf,
    pub run: LoadedFeature,
    pub clip: Clip,
    /// Cameras of the training frames (where the surface rays come from).
    pub cameras: Vec<Camera>,
    pub surface: SurfaceParams,
    clouds: Mutex<HashMap<Opacity, Arc<SurfaceCloud>>>,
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
        let ds = clipgrasp_data::load_transforms(&run.config.data)?;
        let cameras = ds.frames.iter().map(|f| f.camera).collect();
        Ok(Self {
            dir: dir.to_path_buf(),
            run,
            clip,
            cameras,
            surface: SurfaceParams::default(),
            clouds: Mutex::new(HashMap::new()),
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
        self.texts
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(text.to_string(), e.clone());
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

    pub fn scorer(&self, q: &QueryEmbeddings, score: Score) -> Result<Scorer, QueryError> {
        Ok(Scorer::new(&self.run.pca, q, score)?)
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
        let scorer = self.scorer(&q, req.score)?;
        Ok(self.ground_with(req, &scorer, &cloud, text_ms, t1))
    }

    /// Grounds with an already built scorer on a cloud (for evaluation loops).
    pub fn ground_with(
        &self,
        req: &GroundRequest,
        scorer: &Scorer,
        cloud: &SurfaceCloud,
        text_ms: f64,
        t1: Instant,
    ) -> Grounding {
        let scores = scorer.score_all(&cloud.features, cloud.dim);
        let g = ground_points(
            &cloud.points,
            &scores,
            &req.params,
            3.0 * self.merge_voxel(),
        );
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
        Grounding {
            query: req.text.clone(),
            minus: req.minus.clone(),
            negatives: if req.negatives.is_empty() {
                CANONICAL_NEGATIVES.iter().map(|s| s.to_string()).collect()
            } else {
                req.negatives.clone()
            },
            score: Some(req.score),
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
        }
    }

    /// Relevancy of every pixel of `camera` under `mode`.
    pub fn heatmap(&self, camera: &Camera, scorer: &Scorer, mode: Opacity) -> Vec<f32> {
        let v = self.run.render_features(camera, mode);
        scorer.score_all(&v.features, v.dim)
    }

    /// The RGB render of `camera` (for overlays).
    pub fn render_rgb(&self, camera: &Camera) -> RenderedView {
        self.run.rgb.render(camera)
    }
}
