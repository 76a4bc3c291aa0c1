//! `clipgrasp query --run <RUN> "<text>" [--minus "<text>"] ... --out <DIR>`: relevancy
//! heatmaps, 3D grounding (`grounding.json`), `points.ply` and `query.json`
//! (`clipgrasp_pipeline::query`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use clipgrasp_field::Opacity;
use clipgrasp_pipeline::query::Query;
use clipgrasp_pipeline::query_stage::{query, QueryOptions};
use clipgrasp_query::Score;

use crate::progress::Bars;

#[derive(Args, Debug)]
pub struct QueryArgs {
    /// Run folder with both fields (`train rgb` + `train feature`).
    #[arg(long)]
    pub run: PathBuf,
    /// The text query ("the white mug"; also "X minus Y", "X within Y", or "grasp the red mug
    /// by the handle" when neither --minus nor --within is given).
    pub text: String,
    /// Subtract the relevancy of this text (part queries: "the handle of a mug" --minus "a mug"; in 3D scored only on that text's object).
    #[arg(long)]
    pub minus: Option<String>,
    /// Object-conditioned part query (LERF-TOGO): score the text only inside the grounding of
    /// this object ("the handle of a mug" --within "a mug").
    #[arg(long)]
    pub within: Option<String>,
    /// Feature level to score at (default: the level where the text is most relevant, as
    /// LangSplat; a run trained on one level has only level 0).
    #[arg(long)]
    pub level: Option<usize>,
    /// Negatives of the LERF score, comma separated (default: object,things,stuff,texture).
    #[arg(long, value_delimiter = ',')]
    pub negatives: Vec<String>,
    /// Opacity that renders features: product (sigma1*sigma2, the paper), feature, rgb.
    #[arg(long, default_value = "product")]
    pub opacity: Opacity,
    /// Relevancy: raw (cosine, the paper) or lerf (against negatives) [default: the model's,
    /// from query_defaults.json in its folder; lerf without one, raw for the bundled model].
    #[arg(long)]
    pub score: Option<Score>,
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
    /// Score the table too: by default the support plane (found in the surface cloud when it
    /// holds a large flat share of it, seen from above) is left out of the 3D grounding.
    #[arg(long)]
    pub keep_support: bool,
    /// Text encoder (default: the model the feature maps were made with).
    #[arg(long)]
    pub model: Option<String>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(a: QueryArgs) -> Result<()> {
    for (flag, v) in [("--minus", &a.minus), ("--within", &a.within)] {
        if v.as_deref().is_some_and(|t| t.trim().is_empty()) {
            anyhow::bail!("empty {flag} text");
        }
    }
    let o = QueryOptions {
        views: a.views.parse()?,
        run: a.run,
        query: Query {
            text: a.text,
            minus: a.minus,
            within: a.within,
            level: a.level,
            opacity: Some(a.opacity),
            score: a.score,
            negatives: a.negatives,
            keep: a.keep,
            keep_support: a.keep_support,
        },
        transforms: a.transforms,
        downscale: a.downscale,
        model: a.model,
        out: a.out,
    };
    let done = query(&o, &Bars::new())?;
    let g = &done.grounding;
    match g.clusters.first() {
        Some(c) => println!(
            "{}: best cluster at ({:.3}, {:.3}, {:.3}), {} points, score {:.3}; {} clusters; ground {:.1} ms; {}",
            done.summary.query,
            c.centroid[0],
            c.centroid[1],
            c.centroid[2],
            c.points,
            c.score,
            g.clusters.len(),
            g.timing_ms.ground,
            done.grounding_file.display()
        ),
        None => println!("{}: nothing found; {}", done.summary.query, done.grounding_file.display()),
    }
    Ok(())
}
