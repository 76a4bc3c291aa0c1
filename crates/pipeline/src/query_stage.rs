//! The query stage as files (`clipgrasp query`): one [`Query`] grounded in 3D through the
//! run's [`Service`], relevancy heatmaps over RGB renders of some views, and
//! `grounding.json`, `points.ply`, the heatmaps and `query.json` ([`QuerySummary`]).

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use clipgrasp_core::{write_json_atomic, Progress};
use clipgrasp_data::Frame;
use clipgrasp_field::Opacity;
use clipgrasp_query::{overlay, write_ply, BestPoint, Grounding, QueryEngine, Score};
use serde::{Deserialize, Serialize};

use crate::error::{create_dir, invalid, PipelineError, Result};
use crate::query::{heatmap_scorer, Query};
use crate::service::{Queries, Service};

/// Which views get heatmaps.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Views {
    /// The `transforms_test.json` beside the training data.
    Test,
    /// Every frame of the transforms file.
    All,
    None,
    /// Indices into the transforms file.
    Indices(Vec<usize>),
}

impl FromStr for Views {
    type Err = PipelineError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "test" => Ok(Views::Test),
            "all" => Ok(Views::All),
            "none" => Ok(Views::None),
            list => list
                .split(',')
                .map(|v| {
                    v.trim().parse().map_err(|_| {
                        invalid!("--views {list}: expected test, all, none or indices like 0,3")
                    })
                })
                .collect::<Result<_>>()
                .map(Views::Indices),
        }
    }
}

/// One query with its outputs.
#[derive(Clone, Debug)]
pub struct QueryOptions {
    /// Run folder with both fields.
    pub run: PathBuf,
    /// The query (read with the model's nouns, [`Query::read`]).
    pub query: Query,
    pub views: Views,
    /// Transforms file the views come from (default: the test views for `Test`, the training
    /// data otherwise).
    pub transforms: Option<PathBuf>,
    /// Downscale of the heatmap views.
    pub downscale: u32,
    /// Text encoder (default: the model the feature maps were made with).
    pub model: Option<String>,
    pub out: PathBuf,
}

/// One heatmap of `query.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeatmapRecord {
    pub view: String,
    pub file: String,
    pub heatmap_ms: f64,
    pub size: [u32; 2],
}

/// Timings of `query.json`, in milliseconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QueryTiming {
    pub load: f64,
    pub surface_cloud: f64,
    pub text: f64,
    pub ground: f64,
}

/// `query.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuerySummary {
    pub query: String,
    pub minus: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub within: Option<String>,
    /// The feature level scored (runs with several).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<clipgrasp_query::LevelChoice>,
    pub opacity: Opacity,
    pub score: Score,
    pub timing_ms: QueryTiming,
    pub heatmaps: Vec<HeatmapRecord>,
    pub clusters: usize,
    pub best: Option<BestPoint>,
}

/// What [`query`] produced.
#[derive(Clone, Debug)]
pub struct QueryOutcome {
    pub grounding: Grounding,
    pub summary: QuerySummary,
    /// `<out>/grounding.json`.
    pub grounding_file: PathBuf,
}

/// The frames `views` selects.
fn select_views(
    engine: &QueryEngine,
    views: &Views,
    transforms: Option<&Path>,
) -> Result<Vec<Frame>> {
    if *views == Views::None {
        return Ok(vec![]);
    }
    let data = &engine.run.config.data;
    let path = match (transforms, views) {
        (Some(t), _) => t.to_path_buf(),
        (None, Views::Test) => {
            let p = data.with_file_name("transforms_test.json");
            if !p.is_file() {
                return Err(invalid!(
                    "--views test: no {} beside the training data; pass --transforms or --views all",
                    p.display()
                ));
            }
            p
        }
        (None, _) => data.clone(),
    };
    let frames = clipgrasp_data::load_transforms(&path)?.frames;
    match views {
        Views::Indices(list) => list
            .iter()
            .map(|&i| {
                frames.get(i).cloned().ok_or_else(|| {
                    invalid!(
                        "--views: index {i} but {} has {} frames",
                        path.display(),
                        frames.len()
                    )
                })
            })
            .collect(),
        _ => Ok(frames),
    }
}

/// Runs one query (see the module header).
pub fn query(o: &QueryOptions, progress: &dyn Progress) -> Result<QueryOutcome> {
    if o.downscale == 0 {
        return Err(invalid!("--downscale must be >= 1"));
    }
    // The texts are checked before the run is loaded; the model's nouns read them after.
    o.query.clone().read(&[])?;
    let t_load = Instant::now();
    let service = Service::open_run_with(&o.run, o.model.as_deref(), Queries::Required)?;
    let engine = service.require_engine()?;
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    let q = service.read(o.query.clone())?;
    // Checked before anything is written: a level the run does not have.
    if let Some(level) = q.level {
        engine.check_level(level)?;
    }
    let views = select_views(engine, &o.views, o.transforms.as_deref())?;
    create_dir(&o.out)?;
    // The first grounding of a mode computes the surface cloud (cached in the run folder).
    let t_cloud = Instant::now();
    engine.surface_cloud(q.opacity());
    let cloud_ms = t_cloud.elapsed().as_secs_f64() * 1e3;
    let g = service.ground(&q, progress)?;
    let grounding_file = o.out.join("grounding.json");
    write_json_atomic(&grounding_file, &g)?;
    write_ply(&o.out.join("points.ply"), &g.points)?;

    let (scorer, score, neutral) = heatmap_scorer(engine, &q, &g)?;
    let mut heatmaps = Vec::new();
    progress.begin("heatmaps", views.len() as u64, "views");
    for f in &views {
        let cam = f.camera.downscaled(o.downscale);
        let t = Instant::now();
        let scores = engine.heatmap(&cam, &scorer, q.opacity());
        let heatmap_ms = t.elapsed().as_secs_f64() * 1e3;
        let rgb = engine.render_rgb(&cam);
        let img = overlay(&rgb.rgb, &scores, cam.width, cam.height, neutral);
        let file = format!("heatmap_{}.png", f.stem);
        crate::render::save_png(&img, &o.out.join(&file))?;
        heatmaps.push(HeatmapRecord {
            view: f.stem.clone(),
            file,
            heatmap_ms,
            size: [cam.width, cam.height],
        });
        progress.advance(1);
    }
    progress.end();
    let summary = QuerySummary {
        query: q.text.clone(),
        minus: q.minus.clone(),
        within: q.within.clone(),
        level: g.level.clone(),
        opacity: q.opacity(),
        score,
        timing_ms: QueryTiming {
            load: load_ms,
            surface_cloud: cloud_ms,
            text: g.timing_ms.text,
            ground: g.timing_ms.ground,
        },
        heatmaps,
        clusters: g.clusters.len(),
        best: g.best.clone(),
    };
    write_json_atomic(&o.out.join("query.json"), &summary)?;
    Ok(QueryOutcome {
        grounding: g,
        summary,
        grounding_file,
    })
}
