//! Grounding evaluated against the ground truth of a generated scene (`scene.json` plus the
//! instance and part maps of its test views), for every opacity mode.
//!
//! Prompts derived from `scene.json` (or read from a file):
//! - class: "a {noun}", targets every object of the class;
//! - colour + class: "a {colour} {noun}";
//! - attribute: "a {colour} object", targets the objects of that main colour (objects whose
//!   accent colour it is are neither positives nor negatives);
//! - part: "the {part} of a {noun}" minus "a {noun}" (the paper's difference), targets that
//!   part of every object of the class;
//! - part within: "the {part} of a {noun}" within "a {noun}" (LERF-TOGO's object-conditioned
//!   query: the part relevancy only inside the grounded object), the same targets.
//!
//! Each query is scored at the feature level it chooses (the run's only level, or the level
//! of highest relevancy); the report names the level per query.
//!
//! Metrics:
//! - 3D localisation: the highest-relevancy surface point lies in a target's oriented box grown
//!   by `box_margin` (objects: the object box; parts: the part box);
//! - 2D localisation (LERF's metric) on every test view where a target covers at least
//!   `min_mask_pixels`: the highest-relevancy pixel lies in the target mask;
//! - mIoU: the heatmap thresholded at half of the view's range against the target mask, mean
//!   over (query, view) pairs; boundary IoU: the same restricted to the pixels within
//!   `boundary_px` of the mask's edge (where sigma1 * sigma2 and sigma2 alone differ most);
//! - attribute precision / recall: an object is retrieved when at least `attribute_fraction` of
//!   its surface points are kept by the grounding.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use clipgrasp_core::Progress;
use clipgrasp_field::Opacity;
use clipgrasp_synth::{read_scene, read_view, ObjectGt, SceneGt, ViewGt};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::engine::{GroundRequest, QueryEngine};
use crate::error::QueryError;
use crate::ground::{
    threshold, ClusterOut, GroundParams, GroundTruthSource, Grounding, ObbOut, Timing,
};
use crate::relevancy::Score;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Query(#[from] QueryError),
    #[error(transparent)]
    Synth(#[from] clipgrasp_synth::SynthError),
    #[error("{path}: {message}")]
    Queries { path: PathBuf, message: String },
    #[error("the run {run} was not trained on the scene {scene}: {missing} of its {total} training images are not among the scene's views")]
    OtherScene {
        run: PathBuf,
        scene: PathBuf,
        missing: usize,
        total: usize,
    },
    #[error("{path}: cannot read: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{scene}: {message}")]
    Scene { scene: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

/// Settings of [`ground_truth_grounding`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GtGroundingParams {
    /// Views used, spread evenly over all the scene's views.
    pub views: usize,
    /// Every n-th pixel in x and y.
    pub pixel_stride: u32,
    /// At most this many points (evenly subsampled).
    pub max_points: usize,
}

impl Default for GtGroundingParams {
    fn default() -> Self {
        Self {
            views: 8,
            pixel_stride: 2,
            max_points: 4000,
        }
    }
}

/// A grounding whose points are an object's (or part's) true surface: the depth pixels of that
/// instance (and part) in a few views of the generated scene, back-projected to the world.
/// It stands in for the feature-field grounding so that the grasp stage is measured alone;
/// its one cluster's box is the target's true box, and `score`/`opacity` are `None`.
pub fn ground_truth_grounding(
    scene_dir: &Path,
    gt: &SceneGt,
    object: &ObjectGt,
    part: Option<&str>,
    p: &GtGroundingParams,
) -> Result<Grounding, EvalError> {
    if p.views == 0 || p.pixel_stride == 0 || p.max_points == 0 {
        return Err(EvalError::Invalid(
            "views, pixel stride and max points must be at least 1".into(),
        ));
    }
    let target = object.target(part)?;
    let n = gt.views.len();
    if n == 0 {
        return Err(EvalError::Scene {
            scene: scene_dir.to_path_buf(),
            message: "scene.json lists no views".into(),
        });
    }
    let k = p.views.min(n);
    let mut pts: Vec<[f32; 3]> = Vec::new();
    for i in 0..k {
        let v = read_view(scene_dir, gt, i * n / k)?;
        for y in (0..v.height()).step_by(p.pixel_stride as usize) {
            for x in (0..v.width()).step_by(p.pixel_stride as usize) {
                let pix = (y * v.width() + x) as usize;
                if v.instance[pix] != object.id || target.part_id.is_some_and(|q| v.part[pix] != q)
                {
                    continue;
                }
                if let Some(w) = v.back_project(x, y) {
                    pts.push(w.to_array());
                }
            }
        }
    }
    if pts.is_empty() {
        return Err(EvalError::Scene {
            scene: scene_dir.to_path_buf(),
            message: format!("{} is not seen in any of the {k} views used", target.name),
        });
    }
    let seen = pts.len();
    if pts.len() > p.max_points {
        let step = pts.len() as f64 / p.max_points as f64;
        pts = (0..p.max_points)
            .map(|i| pts[((i as f64 * step) as usize).min(seen - 1)])
            .collect();
    }
    let sum = pts.iter().fold([0.0f64; 3], |acc, q| {
        [
            acc[0] + q[0] as f64,
            acc[1] + q[1] as f64,
            acc[2] + q[2] as f64,
        ]
    });
    let m = pts.len() as f64;
    let b = target.obb;
    Ok(Grounding {
        query: target.name,
        minus: None,
        negatives: vec![],
        score: None,
        opacity: None,
        frame: "world".into(),
        best: None,
        clusters: vec![ClusterOut {
            centroid: sum.map(|v| (v / m) as f32),
            score: 1.0,
            mean_score: 1.0,
            points: pts.len(),
            obb: ObbOut {
                center: b.center.to_array(),
                axes: b.axes.map(|a| a.to_array()),
                half_extents: b.half_extents.to_array(),
            },
        }],
        points: pts.iter().map(|q| [q[0], q[1], q[2], 1.0]).collect(),
        relevancy_range: [1.0, 1.0],
        surface_points: pts.len(),
        timing_ms: Timing::default(),
        ground_truth: Some(GroundTruthSource {
            object: object.id,
            part: part.map(str::to_string),
            views: k,
            pixels_seen: seen,
        }),
        level: None,
        within: None,
        support: None,
    })
}

/// What a query asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryKind {
    Class,
    ColourClass,
    Attribute,
    Part,
    PartWithin,
}

/// A target: an object, or one of its parts (global part id).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TargetRef {
    pub instance: u16,
    #[serde(default)]
    pub part: Option<u16>,
}

/// One evaluation prompt and what it should find.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalQuery {
    pub text: String,
    #[serde(default)]
    pub minus: Option<String>,
    /// Object-conditioned: scored only inside the grounding of this text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub within: Option<String>,
    pub kind: QueryKind,
    pub targets: Vec<TargetRef>,
    /// Objects that count neither as positives nor negatives (attribute queries).
    #[serde(default)]
    pub ignore: Vec<u16>,
}

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalParams {
    /// `None`: the model's score ([`crate::QueryDefaults`]); a report records the one used.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub score: Option<Score>,
    pub ground: GroundParams,
    /// Margin of the target boxes for 3D localisation (world units).
    pub box_margin: f32,
    /// Views where the target covers fewer pixels are skipped for 2D metrics.
    pub min_mask_pixels: usize,
    /// Half-width in pixels of the boundary band.
    pub boundary_px: i32,
    /// Share of an object's surface points that must be kept for it to be retrieved.
    pub attribute_fraction: f32,
    pub modes: Vec<Opacity>,
    /// Score every query at this feature level (default: each query chooses its level).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub level: Option<usize>,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self {
            score: None,
            ground: GroundParams::default(),
            box_margin: 0.01,
            min_mask_pixels: 20,
            boundary_px: 2,
            attribute_fraction: 0.25,
            modes: Opacity::ALL.to_vec(),
            level: None,
        }
    }
}

/// Prompts derived from a scene's ground truth (deduplicated, in a stable order).
pub fn derive_queries(gt: &SceneGt) -> Vec<EvalQuery> {
    let mut by_text: BTreeMap<(QueryKind, String), EvalQuery> = BTreeMap::new();
    let mut add = |text: String, minus: Option<String>, kind, t: TargetRef, ignore: Vec<u16>| {
        let within = (kind == QueryKind::PartWithin)
            .then(|| minus.clone())
            .flatten();
        let minus = if within.is_some() { None } else { minus };
        let e = by_text
            .entry((kind, text.clone()))
            .or_insert_with(|| EvalQuery {
                text,
                minus,
                within,
                kind,
                targets: vec![],
                ignore,
            });
        if !e.targets.contains(&t) {
            e.targets.push(t);
        }
    };
    let article = clipgrasp_synth::with_article;
    for o in &gt.objects {
        let obj = TargetRef {
            instance: o.id,
            part: None,
        };
        add(article(&o.noun), None, QueryKind::Class, obj, vec![]);
        add(
            article(&format!("{} {}", o.colour, o.noun)),
            None,
            QueryKind::ColourClass,
            obj,
            vec![],
        );
        let ignore: Vec<u16> = gt
            .objects
            .iter()
            .filter(|x| x.colour != o.colour && x.accent_colour.as_deref() == Some(&o.colour))
            .map(|x| x.id)
            .collect();
        add(
            article(&format!("{} object", o.colour)),
            None,
            QueryKind::Attribute,
            obj,
            ignore,
        );
        for p in o.parts.iter().filter(|p| !p.main) {
            for kind in [QueryKind::Part, QueryKind::PartWithin] {
                // PartWithin: the second text is the object to score within.
                add(
                    format!("the {} of {}", p.name, article(&o.noun)),
                    Some(article(&o.noun)),
                    kind,
                    TargetRef {
                        instance: o.id,
                        part: Some(p.id),
                    },
                    vec![],
                );
            }
        }
    }
    let mut v: Vec<EvalQuery> = by_text.into_values().collect();
    v.sort_by(|a, b| a.kind.cmp(&b.kind).then(a.text.cmp(&b.text)));
    v
}

/// Reads a queries file: a JSON list of [`EvalQuery`] or `{"queries": [...]}`.
pub fn read_queries(path: &Path) -> Result<Vec<EvalQuery>, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|cause| EvalError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    #[derive(Deserialize)]
    struct Wrapped {
        queries: Vec<EvalQuery>,
    }
    let q: Vec<EvalQuery> = serde_json::from_str(&text)
        .or_else(|_| serde_json::from_str::<Wrapped>(&text).map(|w| w.queries))
        .map_err(|e| EvalError::Queries {
            path: path.to_path_buf(),
            message: format!("not a list of queries ({{text, minus?, kind, targets}}): {e}"),
        })?;
    if q.iter().any(|q| q.text.trim().is_empty()) {
        return Err(EvalError::Queries {
            path: path.to_path_buf(),
            message: "a query has an empty text".into(),
        });
    }
    Ok(q)
}

/// Result of one query under one mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QueryResult {
    pub text: String,
    pub minus: Option<String>,
    pub kind: QueryKind,
    pub hit_3d: bool,
    pub best_point: Option<[f32; 3]>,
    pub hits_2d: usize,
    pub views_2d: usize,
    pub iou: Option<f32>,
    pub ground_ms: f64,
    /// The `within` text of an object-conditioned query.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub within: Option<String>,
    /// The feature level scored (runs with several levels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<String>,
}

/// Accuracy per query kind (`None` when there was no query of the kind).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ByKind {
    pub class: Option<f32>,
    pub colour_class: Option<f32>,
    pub attribute: Option<f32>,
    pub part: Option<f32>,
    /// Object-conditioned part queries.
    #[serde(default)]
    pub part_within: Option<f32>,
    pub all: Option<f32>,
}

/// All metrics of one opacity mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModeReport {
    pub opacity: Opacity,
    pub loc_3d: ByKind,
    pub loc_2d: ByKind,
    pub miou: Option<f32>,
    pub boundary_iou: Option<f32>,
    pub attribute_precision: Option<f32>,
    pub attribute_recall: Option<f32>,
    pub ground_ms_mean: f64,
    pub ground_ms_max: f64,
    pub heatmap_ms_mean: f64,
    pub surface_points: usize,
    pub queries: Vec<QueryResult>,
}

/// The whole evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub run: PathBuf,
    pub scene: PathBuf,
    pub seed: u64,
    pub model: String,
    pub encoder_mode: String,
    pub params: EvalParams,
    pub queries: usize,
    pub test_views: usize,
    pub modes: Vec<ModeReport>,
}

fn mean(v: &[f32]) -> Option<f32> {
    (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
}

fn frac(hits: &[(QueryKind, bool)], kind: Option<QueryKind>) -> Option<f32> {
    let sel: Vec<f32> = hits
        .iter()
        .filter(|(k, _)| kind.is_none_or(|w| w == *k))
        .map(|&(_, h)| if h { 1.0 } else { 0.0 })
        .collect();
    mean(&sel)
}

fn by_kind(hits: &[(QueryKind, bool)]) -> ByKind {
    ByKind {
        class: frac(hits, Some(QueryKind::Class)),
        colour_class: frac(hits, Some(QueryKind::ColourClass)),
        attribute: frac(hits, Some(QueryKind::Attribute)),
        part: frac(hits, Some(QueryKind::Part)),
        part_within: frac(hits, Some(QueryKind::PartWithin)),
        all: frac(hits, None),
    }
}

fn target_box<'a>(gt: &'a SceneGt, t: &TargetRef) -> Option<&'a clipgrasp_synth::Obb> {
    let o = gt.object(t.instance)?;
    match t.part {
        None => Some(&o.obb),
        Some(pid) => o.parts.iter().find(|p| p.id == pid).map(|p| &p.obb),
    }
}

fn target_mask(view: &ViewGt, q: &EvalQuery) -> Vec<bool> {
    (0..view.instance.len())
        .map(|k| {
            q.targets
                .iter()
                .any(|t| view.instance[k] == t.instance && t.part.is_none_or(|p| view.part[k] == p))
        })
        .collect()
}

/// Pixels within `r` of a change of the mask.
fn boundary_band(mask: &[bool], w: usize, h: usize, r: i32) -> Vec<bool> {
    let mut band = vec![false; mask.len()];
    for y in 0..h as i32 {
        for x in 0..w as i32 {
            let m = mask[y as usize * w + x as usize];
            let mut edge = false;
            'n: for dy in -r..=r {
                for dx in -r..=r {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= 0
                        && ny >= 0
                        && nx < w as i32
                        && ny < h as i32
                        && mask[ny as usize * w + nx as usize] != m
                    {
                        edge = true;
                        break 'n;
                    }
                }
            }
            band[y as usize * w + x as usize] = edge;
        }
    }
    band
}

fn iou(pred: &[bool], mask: &[bool], within: Option<&[bool]>) -> Option<f32> {
    let (mut i, mut u) = (0usize, 0usize);
    for k in 0..mask.len() {
        if within.is_some_and(|b| !b[k]) {
            continue;
        }
        i += (pred[k] && mask[k]) as usize;
        u += (pred[k] || mask[k]) as usize;
    }
    (u > 0).then(|| i as f32 / u as f32)
}

/// Checks that the run's training images are views of the scene.
pub fn check_scene(engine: &QueryEngine, scene_dir: &Path, gt: &SceneGt) -> Result<(), EvalError> {
    let mut shas = HashSet::new();
    for v in &gt.views {
        let p = scene_dir.join(&v.rgb);
        let bytes = std::fs::read(&p).map_err(|cause| EvalError::Io { path: p, cause })?;
        shas.insert(clipgrasp_encoder::sha256_hex(&bytes));
    }
    let run = &engine.run.config.image_sha256;
    let missing = run.iter().filter(|s| !shas.contains(*s)).count();
    if missing > 0 {
        return Err(EvalError::OtherScene {
            run: engine.dir.clone(),
            scene: scene_dir.to_path_buf(),
            missing,
            total: run.len(),
        });
    }
    Ok(())
}

/// Runs the evaluation; `progress` gets a line per finished stage.
pub fn evaluate(
    engine: &QueryEngine,
    scene_dir: &Path,
    queries: Option<Vec<EvalQuery>>,
    params: &EvalParams,
    progress: &dyn Progress,
) -> Result<EvalReport, EvalError> {
    let gt = read_scene(scene_dir)?;
    check_scene(engine, scene_dir, &gt)?;
    let queries = queries.unwrap_or_else(|| derive_queries(&gt));
    let test: Vec<usize> = (0..gt.views.len())
        .filter(|&k| gt.views[k].split == "test")
        .collect();
    let views: Vec<ViewGt> = test
        .iter()
        .map(|&k| read_view(scene_dir, &gt, k))
        .collect::<Result<_, _>>()?;
    let embedded: Vec<_> = queries
        .iter()
        .map(|q| engine.embed(&q.text, q.minus.as_deref(), &[]))
        .collect::<Result<_, _>>()?;
    let mut modes = Vec::new();
    let score = engine.score_or_default(params.score);
    for &mode in &params.modes {
        let cloud = engine.surface_cloud(mode);
        progress.log(&format!(
            "{mode}: surface cloud of {} points",
            cloud.points.len()
        ));
        // 3D grounding per query.
        let mut results: Vec<QueryResult> = Vec::new();
        let mut tp_fp_fn = (0usize, 0usize, 0usize);
        // The scorer of each query at the level it chose under this mode (for the 2D maps).
        let mut scorers = Vec::new();
        for (q, e) in queries.iter().zip(&embedded) {
            let mut req = GroundRequest::new(&q.text);
            req.minus = q.minus.clone();
            req.within = q.within.clone();
            req.level = params.level;
            req.score = Some(score);
            req.opacity = mode;
            req.params = params.ground.clone();
            let t1 = Instant::now();
            let scored = match engine.score_cloud(&req, e, &cloud) {
                Ok(s) => s,
                // A `within` text that grounds nothing is a miss of that query.
                Err(crate::QueryError::WithinNothing { .. }) => crate::engine::Scored {
                    level: 0,
                    scores: vec![f32::NAN; cloud.points.len()],
                    level_max: vec![],
                    within: None,
                    support: None,
                },
                Err(e) => return Err(e.into()),
            };
            let sc = engine.scorer_at(e, score, scored.level)?;
            let level = (engine.run.level_count() > 1).then(|| engine.run.level_name(scored.level));
            let g = engine.ground_scored(&req, scored, &cloud, 0.0, t1);
            let best = g.best.as_ref().map(|b| b.point);
            let hit_3d = best.is_some_and(|p| {
                q.targets.iter().any(|t| {
                    target_box(&gt, t)
                        .is_some_and(|b| b.contains(Vec3::from_array(p), params.box_margin))
                })
            });
            if q.kind == QueryKind::Attribute {
                let scores = sc.score_all(&cloud.features, cloud.dim);
                let thr = threshold(g.relevancy_range, params.ground.keep);
                for o in &gt.objects {
                    if q.ignore.contains(&o.id) {
                        continue;
                    }
                    let (mut n, mut k) = (0usize, 0usize);
                    for (p, &s) in cloud.points.iter().zip(&scores) {
                        if o.obb.contains(Vec3::from_array(*p), params.box_margin) {
                            n += 1;
                            k += (s >= thr) as usize;
                        }
                    }
                    let retrieved = n > 0 && k as f32 >= params.attribute_fraction * n as f32;
                    let positive = q.targets.iter().any(|t| t.instance == o.id);
                    match (retrieved, positive) {
                        (true, true) => tp_fp_fn.0 += 1,
                        (true, false) => tp_fp_fn.1 += 1,
                        (false, true) => tp_fp_fn.2 += 1,
                        _ => {}
                    }
                }
            }
            results.push(QueryResult {
                text: q.text.clone(),
                minus: q.minus.clone(),
                kind: q.kind,
                hit_3d,
                best_point: best,
                hits_2d: 0,
                views_2d: 0,
                iou: None,
                ground_ms: g.timing_ms.ground,
                within: q.within.clone(),
                level,
            });
            scorers.push(sc);
        }
        // 2D metrics on the test views.
        let mut ious: Vec<Vec<f32>> = vec![vec![]; queries.len()];
        let mut bious = Vec::new();
        let mut heat_ms = Vec::new();
        for view in &views {
            let t = Instant::now();
            let fv = engine.run.render_features(&view.camera, mode);
            heat_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let (w, h) = (view.width() as usize, view.height() as usize);
            for (qi, (q, sc)) in queries.iter().zip(&scorers).enumerate() {
                let mask = target_mask(view, q);
                if mask.iter().filter(|&&m| m).count() < params.min_mask_pixels {
                    continue;
                }
                let scores = sc.score_all(&fv.features, fv.dim);
                let (mut lo, mut hi, mut arg) = (f32::INFINITY, f32::NEG_INFINITY, 0usize);
                for (k, &s) in scores.iter().enumerate() {
                    lo = lo.min(s);
                    if s > hi {
                        hi = s;
                        arg = k;
                    }
                }
                let r = &mut results[qi];
                r.views_2d += 1;
                r.hits_2d += mask[arg] as usize;
                let thr = threshold([lo, hi], 0.5);
                let pred: Vec<bool> = scores.iter().map(|&s| s >= thr).collect();
                if let Some(v) = iou(&pred, &mask, None) {
                    ious[qi].push(v);
                }
                let band = boundary_band(&mask, w, h, params.boundary_px);
                if let Some(v) = iou(&pred, &mask, Some(&band)) {
                    bious.push(v);
                }
            }
        }
        for (r, v) in results.iter_mut().zip(&ious) {
            r.iou = mean(v);
        }
        let hits3: Vec<(QueryKind, bool)> = results.iter().map(|r| (r.kind, r.hit_3d)).collect();
        // 2D: each (query, view) pair counts once.
        let mut hits2 = Vec::new();
        for r in &results {
            for k in 0..r.views_2d {
                hits2.push((r.kind, k < r.hits_2d));
            }
        }
        let all_ious: Vec<f32> = ious.iter().flatten().copied().collect();
        let gms: Vec<f64> = results.iter().map(|r| r.ground_ms).collect();
        let (tp, fp, fneg) = tp_fp_fn;
        let report = ModeReport {
            opacity: mode,
            loc_3d: by_kind(&hits3),
            loc_2d: by_kind(&hits2),
            miou: mean(&all_ious),
            boundary_iou: mean(&bious),
            attribute_precision: (tp + fp > 0).then(|| tp as f32 / (tp + fp) as f32),
            attribute_recall: (tp + fneg > 0).then(|| tp as f32 / (tp + fneg) as f32),
            ground_ms_mean: gms.iter().sum::<f64>() / gms.len().max(1) as f64,
            ground_ms_max: gms.iter().copied().fold(0.0, f64::max),
            heatmap_ms_mean: heat_ms.iter().sum::<f64>() / heat_ms.len().max(1) as f64,
            surface_points: cloud.points.len(),
            queries: results,
        };
        progress.log(&format!(
            "{mode}: 3D localisation {:.0}% (class {}, colour+class {}, part {}, part within {}), 2D {:.0}%",
            100.0 * report.loc_3d.all.unwrap_or(0.0),
            pct(report.loc_3d.class),
            pct(report.loc_3d.colour_class),
            pct(report.loc_3d.part),
            pct(report.loc_3d.part_within),
            100.0 * report.loc_2d.all.unwrap_or(0.0)
        ));
        modes.push(report);
    }
    Ok(EvalReport {
        run: engine.dir.clone(),
        scene: scene_dir.to_path_buf(),
        seed: gt.seed,
        model: engine.run.config.model.clone(),
        encoder_mode: engine.run.config.encoder_mode.clone(),
        params: EvalParams {
            score: Some(score),
            ..params.clone()
        },
        queries: queries.len(),
        test_views: views.len(),
        modes,
    })
}

fn pct(v: Option<f32>) -> String {
    v.map_or("-".into(), |v| format!("{:.0}%", 100.0 * v))
}

/// The report as a markdown table (one row per opacity mode).
pub fn markdown(r: &EvalReport) -> String {
    let mut s =
        format!(
        "Grounding on scene seed {} ({} queries, {} test views), features: {} ({}), score: {}\n\n",
        r.seed,
        r.queries,
        r.test_views,
        r.model,
        r.encoder_mode,
        r.params.score.map_or("the model's".into(), |s| s.to_string())
    );
    s += "| opacity | 3D class | 3D colour+class | 3D attribute | 3D part | 3D part (within) | 2D loc | mIoU | boundary IoU | attr. P | attr. R | ground ms (mean/max) | heatmap ms |\n";
    s += "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    let f = |v: Option<f32>| v.map_or("-".into(), |v| format!("{v:.2}"));
    for m in &r.modes {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1}/{:.1} | {:.0} |\n",
            m.opacity,
            pct(m.loc_3d.class),
            pct(m.loc_3d.colour_class),
            pct(m.loc_3d.attribute),
            pct(m.loc_3d.part),
            pct(m.loc_3d.part_within),
            pct(m.loc_2d.all),
            f(m.miou),
            f(m.boundary_iou),
            f(m.attribute_precision),
            f(m.attribute_recall),
            m.ground_ms_mean,
            m.ground_ms_max,
            m.heatmap_ms_mean
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_and_boundary_band_by_hand() {
        // 4x1 strip: mask [1 1 0 0], prediction [0 1 1 0]: IoU = 1/3.
        let mask = [true, true, false, false];
        let pred = [false, true, true, false];
        assert!((iou(&pred, &mask, None).unwrap_or(0.0) - 1.0 / 3.0).abs() < 1e-6);
        let band = boundary_band(&mask, 4, 1, 1);
        assert_eq!(band, vec![false, true, true, false]);
        // Within the band: intersection {1}, union {1, 2}: 0.5.
        assert!((iou(&pred, &mask, Some(&band)).unwrap_or(0.0) - 0.5).abs() < 1e-6);
        assert_eq!(iou(&[false; 2], &[false; 2], None), None);
    }

    /// A scene with two mugs of different colours and a bottle: one class query per class
    /// (both mugs as targets), one colour + class query per object, attribute queries per
    /// colour, and part queries for the handle (both mugs), the bottle's neck and cap.
    #[test]
    fn prompts_derived_from_scene_json() {
        let dir = tempfile::tempdir().expect("tmp");
        let cfg = clipgrasp_synth::SynthConfig {
            seed: 3,
            objects: 3,
            views: 2,
            size: 16,
            classes: Some(vec!["mug".into(), "mug".into(), "bottle".into()]),
            ..Default::default()
        };
        let sum = clipgrasp_synth::write_dataset(&cfg, dir.path(), false, &clipgrasp_core::Silent)
            .expect("synth");
        let gt = sum.gt;
        let qs = derive_queries(&gt);
        let kinds = |k| qs.iter().filter(|q| q.kind == k).count();
        let nouns: HashSet<&str> = gt.objects.iter().map(|o| o.noun.as_str()).collect();
        assert_eq!(kinds(QueryKind::Class), nouns.len());
        let cc: HashSet<(String, String)> = gt
            .objects
            .iter()
            .map(|o| (o.colour.clone(), o.noun.clone()))
            .collect();
        assert_eq!(kinds(QueryKind::ColourClass), cc.len());
        let colours: HashSet<&str> = gt.objects.iter().map(|o| o.colour.as_str()).collect();
        assert_eq!(kinds(QueryKind::Attribute), colours.len());
        let parts: HashSet<(String, String)> = gt
            .objects
            .iter()
            .flat_map(|o| {
                o.parts
                    .iter()
                    .filter(|p| !p.main)
                    .map(|p| (o.noun.clone(), p.name.clone()))
            })
            .collect();
        assert_eq!(kinds(QueryKind::Part), parts.len());
        let mug = qs
            .iter()
            .find(|q| q.text == "a mug")
            .expect("class query a mug");
        let mugs = gt.objects.iter().filter(|o| o.class == "mug").count();
        assert_eq!(mug.targets.len(), mugs);
        let handle = qs
            .iter()
            .find(|q| q.text == "the handle of a mug")
            .expect("part query");
        assert_eq!(handle.minus.as_deref(), Some("a mug"));
        assert!(handle.targets.iter().all(|t| t.part.is_some()));
    }

    #[test]
    fn kinds_are_averaged_separately() {
        let hits = [
            (QueryKind::Class, true),
            (QueryKind::Class, false),
            (QueryKind::Part, true),
        ];
        let b = by_kind(&hits);
        assert_eq!(b.class, Some(0.5));
        assert_eq!(b.part, Some(1.0));
        assert_eq!(b.attribute, None);
        assert!((b.all.unwrap_or(0.0) - 2.0 / 3.0).abs() < 1e-6);
    }
}
