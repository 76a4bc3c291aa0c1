//! `clipgrasp grasp`: Franka Hand grasps on a grounded region, the Panda joint solution and the
//! pick trajectory (`clipgrasp_pipeline::grasp`).
//!
//! ```text
//! clipgrasp grasp --run <RUN> --grounding <grounding.json> [--calib <calib.json|scene.json>] --out <grasp.json>
//! clipgrasp grasp --scene-geometry <geom.json> --grounding <grounding.json> --calib <calib.json> --out <grasp.json>
//! clipgrasp grasp --run <RUN> "<text>" [--minus "<text>" | --within "<object>"] [--level K] --out <grasp.json>
//! ```
//!
//! Scene geometry: with `--run`, the σ1 of the run's radiance field (occupancy by opacity per
//! voxel, normals from ∇σ1, table from the calibration's `table_height` or the σ1 surface);
//! with `--scene-geometry`, an analytic file (boxes and cylinders in the world frame plus the
//! table height), e.g. a generated scene's ground truth from `clipgrasp grasp-gt geometry`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use clipgrasp_pipeline::grasp::{grasp, GraspOptions, GroundingSource};
use clipgrasp_pipeline::query::Query;

use crate::progress::Bars;

/// `clipgrasp grasp ...`
#[derive(Args, Debug)]
pub struct GraspArgs {
    /// Text query, grounded with the run's feature field (or pass --grounding); "grasp the red
    /// mug by the handle" grounds the handle within the red mug and grasps it there.
    #[arg(value_name = "TEXT", conflicts_with = "grounding")]
    text: Option<String>,
    /// Part query: the text whose relevancy is subtracted (with TEXT).
    #[arg(long, requires = "text")]
    minus: Option<String>,
    /// Object-conditioned part query: score TEXT only inside the grounding of this object
    /// ("the handle of a mug" --within "a mug").
    #[arg(long, requires = "text")]
    within: Option<String>,
    /// Feature level to score TEXT at (default: the level where it is most relevant).
    #[arg(long, requires = "text")]
    level: Option<usize>,
    /// The grounding result (`grounding.json` of `clipgrasp query`, or of `clipgrasp grasp-gt
    /// grounding`).
    #[arg(long)]
    grounding: Option<PathBuf>,
    /// Radiance-field run folder (`clipgrasp train rgb --out`): its σ1 is the scene geometry.
    #[arg(long, conflicts_with = "scene_geometry")]
    run: Option<PathBuf>,
    /// Analytic scene geometry in the world frame: `{"shapes": [{"box": {..}} | {"cylinder": {..}}], "table_z": z}`.
    #[arg(long)]
    scene_geometry: Option<PathBuf>,
    /// Calibration (or a generated scene's `scene.json`) with `world_from_base`, optional
    /// `world_from_nerf` (maps the run's and the grounding's coordinates into the world) and
    /// optional `table_height`. With --run it defaults to the `scene.json` beside the run's
    /// training data, when there is one.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Output JSON (written atomically).
    #[arg(long)]
    out: PathBuf,
    /// Number of grasps to report.
    #[arg(long, default_value_t = 5)]
    top_k: usize,
    /// Planner settings (`PickConfig` JSON: hand, grasp, motion, field); defaults otherwise.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// Run `clipgrasp grasp`.
pub fn run(a: GraspArgs) -> Result<()> {
    let grounding = match (a.grounding, a.text) {
        (Some(g), _) => GroundingSource::File(g),
        // "grasp the red mug by the handle" is a part query within the object, unless the
        // flags say otherwise (`Query::read`).
        (None, Some(text)) => GroundingSource::Text(Query {
            text,
            minus: a.minus,
            within: a.within,
            level: a.level,
            ..Query::default()
        }),
        (None, None) => anyhow::bail!("pass --grounding <grounding.json> (or a text query)"),
    };
    let o = GraspOptions {
        grounding,
        run: a.run,
        scene_geometry: a.scene_geometry,
        calib: a.calib,
        out: a.out,
        top_k: a.top_k,
        config: a.config,
    };
    let plan = grasp(&o, &Bars::new())?;
    let g = plan
        .chosen_grasp()
        .context("the plan has no chosen grasp")?;
    let p = g.base.position;
    tracing::info!(
        "grasp at ({:.3}, {:.3}, {:.3}) in panda_link0, width {:.3} m, score {:.2}; trajectory {:.2} s; planned in {:.0} ms -> {}",
        p[0],
        p[1],
        p[2],
        g.width_m,
        g.score,
        plan.duration(),
        plan.timing_ms.as_ref().map_or(0.0, |t| t.plan),
        o.out.display()
    );
    if plan.widened {
        tracing::warn!(
            "the grounded region itself gave no grasp: this one is on the surface around it \
             (grasp.widen_radius of the --config); check that it holds what you asked for"
        );
    }
    Ok(())
}
