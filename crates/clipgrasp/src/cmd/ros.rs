//! `clipgrasp ros`: the ROS1 node (`clipgrasp_ros` over `clipgrasp_pipeline::service`): text
//! queries in on `/clipgrasp/query`, grasp pose, trajectory, markers and status out. Built
//! with `--features ros` (needs `ROSRUST_MSG_PATH`, see `.ci/ros-setup.sh`); otherwise the
//! subcommand says how to get it.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use clipgrasp_pipeline::planner::pick_config;
use clipgrasp_pipeline::service::{Service, ServiceOptions};
use clipgrasp_ros::RosOptions;

/// `clipgrasp ros ...`
#[derive(Args, Debug)]
pub struct RosArgs {
    /// Radiance-field run folder: its σ1 is the scene geometry.
    #[arg(long)]
    run: Option<PathBuf>,
    /// Scene geometry with object `names` (world frame): the ground-truth grounding stand-in
    /// when the run has no feature field, and the geometry when no --run is given.
    #[arg(long)]
    scene_geometry: Option<PathBuf>,
    /// Calibration with `world_from_base` (and optional `world_from_nerf`, `table_height`);
    /// with --run it defaults to the `scene.json` beside the run's training data.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Planner settings (`PickConfig` JSON).
    #[arg(long)]
    config: Option<PathBuf>,
    /// ROS node name.
    #[arg(long, default_value = "clipgrasp")]
    name: String,
    /// Seconds between attempts to reach the ROS master.
    #[arg(long, default_value_t = 1.0)]
    retry_s: f64,
    /// Give up when no master answered for this many seconds (0: keep trying).
    #[arg(long, default_value_t = 0.0)]
    max_wait_s: f64,
    /// Exit after answering this many queries (0: serve until shut down).
    #[arg(long, default_value_t = 0)]
    max_queries: usize,
}

/// Run `clipgrasp ros`.
pub fn run(a: RosArgs) -> Result<()> {
    let ros = RosOptions {
        name: a.name,
        retry_s: a.retry_s,
        max_wait_s: a.max_wait_s,
        max_queries: a.max_queries,
    };
    let service = Service::open(&ServiceOptions {
        pick: pick_config(a.config.as_deref())?,
        run: a.run,
        scene_geometry: a.scene_geometry,
        calib: a.calib,
        ..ServiceOptions::default()
    })?;
    // Everything a query needs is loaded before the node comes up.
    service.require_queries()?;
    service.planner()?;
    clipgrasp_ros::serve(&ros, &service)?;
    Ok(())
}
