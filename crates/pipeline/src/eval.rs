//! Evaluation stages as files: [`eval_rgb`] (PSNR and SSIM of a radiance field on held-out
//! views, `eval_rgb_<stem>.json`) and [`eval_grounding`] (text grounding against a generated
//! scene's ground truth for every opacity mode, `eval_grounding.json` + `.md`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use clipgrasp_core::{write_atomic, write_json_atomic, Progress};
use clipgrasp_eval::{markdown, read_queries, EvalParams, EvalQuery, EvalReport};
use clipgrasp_field::metrics::{psnr, ssim};
use clipgrasp_field::{open_rgb, Opacity};
use clipgrasp_query::{QueryEngine, Score};
use serde::{Deserialize, Serialize};

use crate::error::{create_dir, invalid, Result};
use crate::query::Query;
use crate::service::{Queries, Service};

/// One view of [`RgbEval`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewScore {
    pub stem: String,
    pub psnr: f64,
    pub ssim: f64,
    pub render_seconds: f64,
}

/// `eval_rgb_<stem>.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RgbEval {
    pub run: PathBuf,
    pub transforms: PathBuf,
    pub downscale: u32,
    pub step: u64,
    pub train_seconds: f64,
    pub views: Vec<ViewScore>,
    pub mean_psnr: f64,
    pub mean_ssim: f64,
}

/// PSNR and SSIM of the run's radiance field against the images of `transforms` (downscale:
/// the run's unless given). Writes the report to `out` (default
/// `<run>/eval_rgb_<transforms stem>.json`) and, with `renders`, the renders. Returns the
/// report and where it went.
pub fn eval_rgb(
    run: &Path,
    transforms: &Path,
    downscale: Option<u32>,
    out: Option<&Path>,
    renders: Option<&Path>,
    progress: &dyn Progress,
) -> Result<(RgbEval, PathBuf)> {
    let rgb = open_rgb(run)?;
    let ds = clipgrasp_data::load_transforms(transforms)?;
    let k = downscale.unwrap_or(rgb.config.downscale).max(1);
    let gt = ds.load_images(rgb.config.rgb.background, k)?;
    if let Some(d) = renders {
        create_dir(d)?;
    }
    let mut views = Vec::new();
    progress.begin("evaluating", ds.frames.len() as u64, "views");
    for (f, (_, img)) in ds.frames.iter().zip(&gt) {
        let t = Instant::now();
        let v = rgb.render(&f.camera.downscaled(k));
        let render_seconds = t.elapsed().as_secs_f64();
        let p = psnr(&v.rgb, &img.pixels);
        let s = ssim(&v.rgb, &img.pixels, img.width as usize, img.height as usize);
        progress.advance(1);
        if let Some(d) = renders {
            crate::render::save_view(&v, d, &f.stem)?;
        }
        views.push(ViewScore {
            stem: f.stem.clone(),
            psnr: p,
            ssim: s,
            render_seconds,
        });
    }
    progress.end();
    let n = views.len().max(1) as f64;
    let report = RgbEval {
        run: run.to_path_buf(),
        transforms: transforms.to_path_buf(),
        downscale: k,
        step: rgb.state.step,
        train_seconds: rgb.state.train_seconds,
        mean_psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        mean_ssim: views.iter().map(|v| v.ssim).sum::<f64>() / n,
        views,
    };
    let path = match out {
        Some(p) => p.to_path_buf(),
        None => {
            let stem = transforms
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "views".into());
            run.join(format!("eval_rgb_{stem}.json"))
        }
    };
    write_json_atomic(&path, &report)?;
    Ok((report, path))
}

/// `clipgrasp eval grounding`.
#[derive(Clone, Debug)]
pub struct GroundingEvalOptions {
    /// Run folder with both fields.
    pub run: PathBuf,
    /// The generated scene the run was trained on.
    pub scene: PathBuf,
    /// Queries file (JSON list); default: derived from `scene.json`.
    pub queries: Option<PathBuf>,
    /// `None`: the model's score ([`clipgrasp_query::QueryDefaults`]).
    pub score: Option<Score>,
    /// Opacity modes to evaluate.
    pub opacity: Vec<Opacity>,
    /// Text encoder (default: the run's).
    pub model: Option<String>,
    /// Score every query at this feature level (default: each query chooses).
    pub level: Option<usize>,
    /// Output JSON (default `<run>/eval_grounding.json`; the markdown goes beside it).
    pub out: Option<PathBuf>,
}

/// Evaluates the grounding (see the module header); returns the report, the JSON path and the
/// markdown.
pub fn eval_grounding(
    o: &GroundingEvalOptions,
    progress: &dyn Progress,
) -> Result<(EvalReport, PathBuf, String)> {
    if o.opacity.is_empty() {
        return Err(invalid!("--opacity: give at least one mode"));
    }
    let service = Service::open_run_with(&o.run, o.model.as_deref(), Queries::Required)?;
    let engine = service.require_engine()?;
    if let Some(level) = o.level {
        engine.check_level(level)?;
    }
    let queries = o.queries.as_deref().map(read_queries).transpose()?;
    let params = EvalParams {
        score: o.score,
        modes: o.opacity.clone(),
        level: o.level,
        ..EvalParams::default()
    };
    let report = evaluate_grounding(engine, &o.scene, queries, &params, progress)?;
    let out = o
        .out
        .clone()
        .unwrap_or_else(|| o.run.join("eval_grounding.json"));
    write_json_atomic(&out, &report)?;
    let md = markdown(&report);
    write_atomic(&out.with_extension("md"), md.as_bytes())?;
    Ok((report, out, md))
}

/// The grounding evaluation of `clipgrasp_eval::evaluate` with each prompt asked as a
/// [`Query`] (the one builder of grounding requests): its text, minus and within, the level
/// and grounding settings of `params`, the score in use.
pub fn evaluate_grounding(
    engine: &QueryEngine,
    scene: &Path,
    queries: Option<Vec<EvalQuery>>,
    params: &EvalParams,
    progress: &dyn Progress,
) -> Result<EvalReport> {
    let request = |q: &EvalQuery, opacity: Opacity, score: Score| {
        Query {
            text: q.text.clone(),
            minus: q.minus.clone(),
            within: q.within.clone(),
            level: params.level,
            opacity: Some(opacity),
            score: Some(score),
            ..Query::default()
        }
        .request_with(params.ground.clone())
    };
    Ok(clipgrasp_eval::evaluate(
        engine, scene, queries, params, &request, progress,
    )?)
}
