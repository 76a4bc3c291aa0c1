//! `clipgrasp grasp-gt`: ground-truth helpers for measuring the grasp stage on generated
//! scenes (`clipgrasp synth`), used by `bench/grasp_rgb.sh` and the CLI tests
//! (`clipgrasp_pipeline::gt`):
//!
//! - `grounding`: a `grounding.json` whose points are an object's (or part's) true surface:
//!   the depth pixels of that instance (and part) in a few views, back-projected to the world.
//! - `geometry`: the analytic scene geometry of the ground truth, for `--scene-geometry`.
//! - `score`: the chosen grasp of a `grasp.json` checked against the ground truth (one JSON
//!   line on stdout).
//! - `occupancy`: a run's σ1 occupancy against the true surfaces, per threshold (JSON lines).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use clipgrasp_eval::GtGroundingParams;
use clipgrasp_grasp::OccupancyMode;
use clipgrasp_pipeline::gt;

/// `clipgrasp grasp-gt ...`
#[derive(Subcommand, Debug)]
pub enum GraspGtCommand {
    /// Ground-truth grounding of one object (or part): back-projected depth pixels.
    Grounding(GtGroundingArgs),
    /// Analytic geometry (boxes / cylinders per part) of a generated scene.
    Geometry(GtGeometryArgs),
    /// Score the chosen grasp of a grasp.json against the ground truth (one JSON line).
    Score(GtScoreArgs),
    /// Compare a run's σ1 occupancy with the ground truth for several thresholds (JSON lines).
    Occupancy(GtOccupancyArgs),
}

/// `clipgrasp grasp-gt occupancy`
#[derive(Args, Debug)]
pub struct GtOccupancyArgs {
    /// Generated scene folder.
    #[arg(long)]
    scene: PathBuf,
    /// Radiance-field run trained on it.
    #[arg(long)]
    run: PathBuf,
    /// Occupancy mode: `visibility` (thresholds on the transmittance from the outside) or
    /// `density` (thresholds on σ1's opacity per voxel).
    #[arg(long, default_value = "visibility")]
    mode: String,
    /// Thresholds to compare.
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.3,0.5,0.7,0.9")]
    thresholds: Vec<f32>,
    /// Use every n-th pixel of the test views.
    #[arg(long, default_value_t = 4)]
    pixel_stride: u32,
    /// PickConfig whose `field` settings are used (the threshold is replaced).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `clipgrasp grasp-gt grounding`
#[derive(Args, Debug)]
pub struct GtGroundingArgs {
    /// Generated scene folder (with scene.json and the depth / instance / part maps).
    #[arg(long)]
    scene: PathBuf,
    /// Object id (`objects[].id` of scene.json: 2, 3, ...).
    #[arg(long)]
    object: u16,
    /// Restrict to this part of the object ("handle").
    #[arg(long)]
    part: Option<String>,
    /// Number of views used, spread evenly over all views.
    #[arg(long, default_value_t = 8)]
    views: usize,
    /// Use every n-th pixel in x and y.
    #[arg(long, default_value_t = 2)]
    pixel_stride: u32,
    /// At most this many points (evenly subsampled).
    #[arg(long, default_value_t = 4000)]
    max_points: usize,
    /// Output grounding.json (atomic).
    #[arg(long)]
    out: PathBuf,
}

/// `clipgrasp grasp-gt geometry`
#[derive(Args, Debug)]
pub struct GtGeometryArgs {
    /// Generated scene folder.
    #[arg(long)]
    scene: PathBuf,
    /// Output geometry JSON (atomic).
    #[arg(long)]
    out: PathBuf,
}

/// `clipgrasp grasp-gt score`
#[derive(Args, Debug)]
pub struct GtScoreArgs {
    /// Generated scene folder.
    #[arg(long)]
    scene: PathBuf,
    /// Target object id.
    #[arg(long)]
    object: u16,
    /// Target part name (its box replaces the object's for the inside check).
    #[arg(long)]
    part: Option<String>,
    /// The grasp.json of `clipgrasp grasp`.
    #[arg(long)]
    grasp: PathBuf,
    /// The PickConfig the grasp was planned with (its hand model is checked).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// Run `clipgrasp grasp-gt`.
pub fn run(cmd: GraspGtCommand) -> Result<()> {
    match cmd {
        GraspGtCommand::Grounding(a) => {
            let p = GtGroundingParams {
                views: a.views,
                pixel_stride: a.pixel_stride,
                max_points: a.max_points,
            };
            let g = gt::grounding(&a.scene, a.object, a.part.as_deref(), &p, &a.out)
                .with_context(|| format!("{}", a.scene.display()))?;
            let seen = g.ground_truth.as_ref().map_or(0, |s| s.pixels_seen);
            let views = g.ground_truth.as_ref().map_or(0, |s| s.views);
            eprintln!(
                "{}: {} points ({seen} pixels in {views} views) -> {}",
                g.query,
                g.points.len(),
                a.out.display()
            );
        }
        GraspGtCommand::Geometry(a) => {
            let (scene, objects) =
                gt::geometry(&a.scene, &a.out).with_context(|| format!("{}", a.scene.display()))?;
            eprintln!(
                "{} shapes of {objects} objects -> {}",
                scene.shapes.len(),
                a.out.display()
            );
        }
        GraspGtCommand::Score(a) => {
            let s = gt::score(
                &a.scene,
                a.object,
                a.part.as_deref(),
                &a.grasp,
                a.config.as_deref(),
            )
            .with_context(|| format!("{}", a.scene.display()))?;
            println!("{}", serde_json::to_string(&s)?);
        }
        GraspGtCommand::Occupancy(a) => {
            let mode = match a.mode.as_str() {
                "visibility" => OccupancyMode::Visibility,
                "density" => OccupancyMode::Density,
                m => bail!("--mode {m:?}: expected visibility or density"),
            };
            let rows = gt::occupancy(
                &a.scene,
                &a.run,
                mode,
                &a.thresholds,
                a.pixel_stride,
                a.config.as_deref(),
            )?;
            for r in rows {
                println!("{}", serde_json::to_string(&r)?);
            }
        }
    }
    Ok(())
}
