//! `clipgrasp demo`: the whole mission offline on a generated scene
//! (`clipgrasp_pipeline::demo`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use clipgrasp_encoder::WindowParams;
use clipgrasp_pipeline::demo::{demo_scene, run_demo, DemoOptions};

use super::encode::ModeArg;
use crate::progress::Bars;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (reused stage by stage when it exists).
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// CLIP model folder or hub id (default: the bundled compact model).
    #[arg(long)]
    pub model: Option<String>,
    /// Extra queries; "X minus Y" is a part (difference) query, "X within Y" an
    /// object-conditioned part query ("the handle of a mug within a mug").
    #[arg(long = "query")]
    pub queries: Vec<String>,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Train the radiance field for this many seconds instead of a step budget (the result
    /// then depends on the machine's speed).
    #[arg(long)]
    pub rgb_seconds: Option<f64>,
    /// Radiance-field steps (default 800; reproducible on any machine).
    #[arg(long, conflicts_with = "rgb_seconds")]
    pub rgb_steps: Option<u64>,
    /// Training steps of the feature field.
    #[arg(long, default_value_t = 500)]
    pub feature_steps: u64,
    /// Encoder: window (the paper's sliding window), dense (MaskCLIP, faster) or regions.
    #[arg(long, value_enum, default_value = "window")]
    pub mode: ModeArg,
    /// Window mode: window sides, one feature level each, comma separated.
    #[arg(long, value_delimiter = ',')]
    pub scales: Vec<usize>,
}

pub fn run(a: DemoArgs) -> Result<()> {
    let o = DemoOptions {
        out: a.out,
        model: a.model,
        queries: a.queries,
        scene: demo_scene(a.seed),
        rgb_seconds: a.rgb_seconds.unwrap_or(120.0),
        rgb_steps: match (a.rgb_steps, a.rgb_seconds) {
            (Some(n), _) => Some(n),
            (None, Some(_)) => None,
            (None, None) => Some(clipgrasp_pipeline::demo::DEFAULT_RGB_STEPS),
        },
        feature_steps: a.feature_steps,
        rgb_config: None,
        mode: a.mode.into(),
        ..DemoOptions::default()
    };
    let o = DemoOptions {
        window: WindowParams {
            scales: if a.scales.is_empty() {
                o.window.scales.clone()
            } else {
                a.scales
            },
            ..o.window.clone()
        },
        ..o
    };
    let done = run_demo(&o, &Bars::new())?;
    println!("{}", clipgrasp_eval::markdown(&done.report));
    println!(
        "demo done in {:.0}s: {}",
        done.summary.total_s,
        done.html.display()
    );
    let run = o.out.join("run");
    println!(
        "explore it in the viewer: clipgrasp serve --run {} (then open http://127.0.0.1:8080/)",
        run.display()
    );
    Ok(())
}
