//! The query stage on a run with both fields: [`ground`] (a text, or a part query as the
//! difference of two texts, grounded in 3D with a warning for words the model never saw), and
//! [`query`], which also draws relevancy heatmaps over RGB renders of some views and writes
//! `grounding.json`, `points.ply`, the heatmaps and `query.json` ([`QuerySummary`]).

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use clipgrasp_core::{write_json_atomic, Progress};
use clipgrasp_data::Frame;
use clipgrasp_field::Opacity;
use clipgrasp_query::{
    overlay, write_ply, BestPoint, GroundParams, GroundRequest, Grounding, QueryEngine, Score,
};
use serde::{Deserialize, Serialize};

use crate::error::{create_dir, invalid, PipelineError, Result};

/// A text query as the front ends take it: the text, and optionally the paper's part
/// difference (`minus`), an object to score within (`within`, LERF-TOGO), a forced level.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TextQuery {
    pub text: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minus: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub within: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<usize>,
}

impl TextQuery {
    /// Just a text.
    pub fn new(text: &str) -> Self {
        Self {
            text: text.to_string(),
            ..Self::default()
        }
    }

    /// A text as a user instructs the robot: "grasp the red mug by the handle" (also "pick up
    /// ... by its ...", "grab", "take", "hold") becomes the object-conditioned part query "the
    /// handle of a mug" within "a red mug"; anything else is just a text (as [`Self::new`]).
    pub fn instruction(text: &str) -> Self {
        Self::part_instruction(text).unwrap_or_else(|| Self::new(text))
    }

    fn part_instruction(text: &str) -> Option<Self> {
        let lower = text.trim().trim_end_matches(['.', '!']).to_lowercase();
        let mut words: Vec<&str> = lower.split_whitespace().collect();
        for verb in [
            &["pick", "up"][..],
            &["grasp"],
            &["grab"],
            &["take"],
            &["hold"],
            &["pick"],
        ] {
            if words.starts_with(verb) {
                words.drain(..verb.len());
                break;
            }
        }
        let by = words.iter().position(|w| *w == "by")?;
        let (object, rest) = (&words[..by], &words[by + 1..]);
        let object = match object.first() {
            Some(&("the" | "a" | "an")) => &object[1..],
            _ => object,
        };
        let part = match rest.first() {
            Some(&("the" | "its" | "a" | "an")) => &rest[1..],
            _ => rest,
        };
        let last = object.last()?;
        if part.is_empty() {
            return None;
        }
        // The noun: the longest class noun of the generated world the object ends with ("toy
        // airplane" in "the red toy airplane"), else its last word ("teapot").
        let phrase = object.join(" ");
        let noun = clipgrasp_synth::ClassKind::ALL
            .iter()
            .map(|k| k.noun())
            .filter(|n| {
                phrase
                    .strip_suffix(*n)
                    .is_some_and(|r| r.is_empty() || r.ends_with(' '))
            })
            .max_by_key(|n| n.len())
            .map_or_else(|| last.to_string(), str::to_string);
        Some(Self {
            text: format!(
                "the {} of {}",
                part.join(" "),
                clipgrasp_synth::with_article(&noun)
            ),
            within: Some(clipgrasp_synth::with_article(&phrase)),
            ..Self::default()
        })
    }

    /// The texts to embed (for the unknown-word warning).
    pub fn texts(&self) -> impl Iterator<Item = &str> {
        std::iter::once(self.text.as_str())
            .chain(self.minus.as_deref())
            .chain(self.within.as_deref())
    }
}

/// Grounds `q` in the opened run with the defaults (the model's score, product opacity) and logs the
/// words the text model never saw in training.
pub fn ground(engine: &QueryEngine, q: &TextQuery, progress: &dyn Progress) -> Result<Grounding> {
    warn_unknown_words(engine, q.texts(), progress);
    let mut req = GroundRequest::new(&q.text);
    req.minus = q.minus.clone();
    req.within = q.within.clone();
    req.level = q.level;
    Ok(engine.ground(&req)?)
}

/// Logs, for each text, the words the engine's text model never saw in training.
pub fn warn_unknown_words<'a>(
    engine: &QueryEngine,
    texts: impl IntoIterator<Item = &'a str>,
    progress: &dyn Progress,
) {
    for t in texts {
        let unknown = engine.clip.unknown_words(t);
        if !unknown.is_empty() {
            progress.log(&format!(
                "warning: {t:?}: words the model never saw in training: {}",
                unknown.join(", ")
            ));
        }
    }
}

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
    pub text: String,
    /// Subtract the relevancy of this text (part queries).
    pub minus: Option<String>,
    /// Object-conditioned: score only inside the grounding of this text.
    pub within: Option<String>,
    /// Force a feature level (default: the level of highest relevancy).
    pub level: Option<usize>,
    /// Negatives of the LERF score (empty: LERF's canonical ones).
    pub negatives: Vec<String>,
    pub opacity: Opacity,
    /// `None`: the model's score ([`clipgrasp_query::QueryDefaults`]).
    pub score: Option<Score>,
    pub views: Views,
    /// Transforms file the views come from (default: the test views for `Test`, the training
    /// data otherwise).
    pub transforms: Option<PathBuf>,
    /// Downscale of the heatmap views.
    pub downscale: u32,
    /// Relative relevancy threshold of the kept 3D points, in `[0, 1]`.
    pub keep: Option<f32>,
    /// Score the support plane's points too (default: the table is left out of the 3D
    /// grounding, `clipgrasp_query::fit_support_plane`).
    pub keep_support: bool,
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
    if o.text.trim().is_empty() {
        return Err(invalid!("empty query text"));
    }
    if o.minus.as_deref().is_some_and(|m| m.trim().is_empty()) {
        return Err(invalid!("empty --minus text"));
    }
    if o.within.as_deref().is_some_and(|m| m.trim().is_empty()) {
        return Err(invalid!("empty --within text"));
    }
    if o.downscale == 0 {
        return Err(invalid!("--downscale must be >= 1"));
    }
    let mut params = GroundParams::default();
    if let Some(k) = o.keep {
        if !(0.0..=1.0).contains(&k) {
            return Err(invalid!("--keep {k}: expected a value in [0, 1]"));
        }
        params.keep = k;
    }
    params.keep_support = o.keep_support;
    let t_load = Instant::now();
    let engine = QueryEngine::open(&o.run, o.model.as_deref())?;
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    // Checked before anything is written: a level the run does not have.
    if let Some(level) = o.level {
        engine.check_level(level)?;
    }
    let views = select_views(&engine, &o.views, o.transforms.as_deref())?;
    create_dir(&o.out)?;
    warn_unknown_words(
        &engine,
        std::iter::once(o.text.as_str())
            .chain(o.minus.as_deref())
            .chain(o.within.as_deref()),
        progress,
    );
    let req = GroundRequest {
        text: o.text.clone(),
        minus: o.minus.clone(),
        negatives: o.negatives.clone(),
        score: o.score,
        opacity: o.opacity,
        params,
        level: o.level,
        within: o.within.clone(),
    };
    // The first grounding of a mode computes the surface cloud (cached in the run folder).
    let t_cloud = Instant::now();
    engine.surface_cloud(o.opacity);
    let cloud_ms = t_cloud.elapsed().as_secs_f64() * 1e3;
    let g = engine.ground(&req)?;
    let grounding_file = o.out.join("grounding.json");
    write_json_atomic(&grounding_file, &g)?;
    write_ply(&o.out.join("points.ply"), &g.points)?;

    let q = engine.embed(&o.text, o.minus.as_deref(), &o.negatives)?;
    let score = engine.score_or_default(o.score);
    let scorer = engine.scorer_at(&q, score, g.level.as_ref().map_or(0, |l| l.index))?;
    let neutral = score.neutral(o.minus.is_some());
    let mut heatmaps = Vec::new();
    progress.begin("heatmaps", views.len() as u64, "views");
    for f in &views {
        let cam = f.camera.downscaled(o.downscale);
        let t = Instant::now();
        let scores = engine.heatmap(&cam, &scorer, o.opacity);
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
        query: o.text.clone(),
        minus: o.minus.clone(),
        within: o.within.clone(),
        level: g.level.clone(),
        opacity: o.opacity,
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

#[cfg(test)]
mod instruction_tests {
    use super::TextQuery;

    #[test]
    fn part_instructions_become_object_conditioned_queries() {
        let q = TextQuery::instruction("grasp the red mug by the handle");
        assert_eq!(q.text, "the handle of a mug");
        assert_eq!(q.within.as_deref(), Some("a red mug"));
        let q = TextQuery::instruction("Pick up the yellow banana by its stem.");
        assert_eq!(q.text, "the stem of a banana");
        assert_eq!(q.within.as_deref(), Some("a yellow banana"));
        let q = TextQuery::instruction("the orange bottle by the cap");
        assert_eq!(q.text, "the cap of a bottle");
        assert_eq!(q.within.as_deref(), Some("an orange bottle"));
        // A noun of two words is kept whole; an unknown noun is the last word.
        let q = TextQuery::instruction("grasp the purple toy airplane by the tail");
        assert_eq!(q.text, "the tail of a toy airplane");
        assert_eq!(q.within.as_deref(), Some("a purple toy airplane"));
        let q = TextQuery::instruction("hold the blue china teapot by its spout");
        assert_eq!(q.text, "the spout of a teapot");
        // Not instructions: kept as typed.
        for t in ["the red mug", "grasp it by", "by the handle", "a mug"] {
            assert_eq!(TextQuery::instruction(t), TextQuery::new(t), "{t}");
        }
    }
}
