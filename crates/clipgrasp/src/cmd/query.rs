//! `clipgrasp query --run <RUN> "<text>" [--minus "<text>"] ... --out <DIR>`: relevancy
//! heatmaps over the RGB renders of some views, 3D grounding (`grounding.json`), the kept
//! points as `points.ply`, and the timings (`query.json`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use clipgrasp_data::{load_transforms, Frame};
use clipgrasp_field::feature::Opacity;
use clipgrasp_field::run::write_json_atomic;
use clipgrasp_query::heatmap::overlay;
use clipgrasp_query::ply::write_ply;
use clipgrasp_query::{GroundParams, GroundRequest, QueryEngine, Score};
use serde_json::json;

#[derive(Args, Debug)]
pub struct QueryArgs {
    /// Run folder with both fields (`train rgb` + `train feature`).
    #[arg(long)]
    pub run: PathBuf,
    /// The text query ("the white mug").
    pub text: String,
    /// Subtract the relevancy of this text (part queries: "the handle of a mug" --minus "a mug").
    #[arg(long)]
    pub minus: Option<String>,
    /// Negatives of the LERF score, comma separated (default: object,things,stuff,texture).
    #[arg(long, value_delimiter = ',')]
    pub negatives: Vec<String>,
    /// Opacity that renders features: product (sigma1*sigma2, the paper), feature, rgb.
    #[arg(long, default_value = "product")]
    pub opacity: Opacity,
    /// Relevancy: lerf (against negatives) or raw (cosine).
    #[arg(long, default_value = "lerf")]
    pub score: Score,
    /// Views to draw heatmaps of: test (the transforms_test.json beside the training data),
    /// all, none, or indices like 0,3 into --transforms.
    #[arg(long, default_value = "test")]
    pub views: String,
    /// Transforms file the views come from (default: test views for `test`, the training
    /// data otherwise).
    #[arg(long)]
    pub transforms: Option<PathBuf>,
    /// Downscale the heatmap views by this factor.
    #[arg(long, default_value_t = 1)]
    pub downscale: u32,
    /// Relative relevancy threshold of the kept 3D points (0..1).
    #[arg(long)]
    pub keep: Option<f32>,
    /// Text encoder (default: the model the feature maps were made with).
    #[arg(long)]
    pub model: Option<String>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// The frames `spec` selects.
fn select_views(engine: &QueryEngine, spec: &str, transforms: Option<&Path>) -> Result<Vec<Frame>> {
    if spec == "none" {
        return Ok(vec![]);
    }
    let data = &engine.run.config.data;
    let path = match (transforms, spec) {
        (Some(t), _) => t.to_path_buf(),
        (None, "test") => {
            let p = data.with_file_name("transforms_test.json");
            if !p.is_file() {
                bail!(
                    "--views test: no {} beside the training data; pass --transforms or --views all",
                    p.display()
                );
            }
            p
        }
        (None, _) => data.clone(),
    };
    let frames = load_transforms(&path)?.frames;
    match spec {
        "test" | "all" => Ok(frames),
        list => {
            let mut out = Vec::new();
            for s in list.split(',') {
                let i: usize = s.trim().parse().with_context(|| {
                    format!("--views {list}: expected test, all, none or indices like 0,3")
                })?;
                let f = frames.get(i).with_context(|| {
                    format!(
                        "--views: index {i} but {} has {} frames",
                        path.display(),
                        frames.len()
                    )
                })?;
                out.push(f.clone());
            }
            Ok(out)
        }
    }
}

pub fn run(a: QueryArgs) -> Result<()> {
    if a.text.trim().is_empty() {
        bail!("empty query text");
    }
    if a.minus.as_deref().is_some_and(|m| m.trim().is_empty()) {
        bail!("empty --minus text");
    }
    if a.downscale == 0 {
        bail!("--downscale must be >= 1");
    }
    let t_load = Instant::now();
    let engine = QueryEngine::open(&a.run, a.model.as_deref())
        .with_context(|| format!("opening {}", a.run.display()))?;
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    let views = select_views(&engine, &a.views, a.transforms.as_deref())?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    let mut params = GroundParams::default();
    if let Some(k) = a.keep {
        if !(0.0..=1.0).contains(&k) {
            bail!("--keep {k}: expected a value in [0, 1]");
        }
        params.keep = k;
    }
    let req = GroundRequest {
        text: a.text.clone(),
        minus: a.minus.clone(),
        negatives: a.negatives.clone(),
        score: a.score,
        opacity: a.opacity,
        params,
    };
    // The first grounding of a mode computes the surface cloud (cached in the run folder).
    let t_cloud = Instant::now();
    engine.surface_cloud(a.opacity);
    let cloud_ms = t_cloud.elapsed().as_secs_f64() * 1e3;
    let g = engine.ground(&req)?;
    write_json_atomic(&a.out.join("grounding.json"), &g)?;
    write_ply(&a.out.join("points.ply"), &g.points)
        .with_context(|| format!("writing {}", a.out.join("points.ply").display()))?;

    let q = engine.embed(&a.text, a.minus.as_deref(), &a.negatives)?;
    let scorer = engine.scorer(&q, a.score)?;
    let mut heat = Vec::new();
    let bar = indicatif::ProgressBar::new(views.len() as u64);
    for f in &views {
        let cam = f.camera.downscaled(a.downscale);
        let t = Instant::now();
        let scores = engine.heatmap(&cam, &scorer, a.opacity);
        let heat_ms = t.elapsed().as_secs_f64() * 1e3;
        let rgb = engine.render_rgb(&cam);
        let neutral = match (&a.minus, a.score) {
            (_, Score::Lerf) => Some(0.5),
            (Some(_), Score::Raw) => Some(0.0),
            (None, Score::Raw) => None,
        };
        let img = overlay(&rgb.rgb, &scores, cam.width, cam.height, neutral);
        let path = a.out.join(format!("heatmap_{}.png", f.stem));
        super::render::save_atomic(&path, |p| img.save(p))?;
        heat.push(json!({"view": f.stem, "file": path.file_name().map(|n| n.to_string_lossy().to_string()), "heatmap_ms": heat_ms, "size": [cam.width, cam.height]}));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let summary = json!({
        "query": a.text, "minus": a.minus, "opacity": a.opacity, "score": a.score,
        "timing_ms": {"load": load_ms, "surface_cloud": cloud_ms, "text": g.timing_ms.text, "ground": g.timing_ms.ground},
        "heatmaps": heat,
        "clusters": g.clusters.len(),
        "best": g.best,
    });
    write_json_atomic(&a.out.join("query.json"), &summary)?;
    match g.clusters.first() {
        Some(c) => println!(
            "{}: best cluster at ({:.3}, {:.3}, {:.3}), {} points, score {:.3}; {} clusters; ground {:.1} ms; {}",
            a.text,
            c.centroid[0],
            c.centroid[1],
            c.centroid[2],
            c.points,
            c.score,
            g.clusters.len(),
            g.timing_ms.ground,
            a.out.join("grounding.json").display()
        ),
        None => println!("{}: nothing found; {}", a.text, a.out.join("grounding.json").display()),
    }
    Ok(())
}
