//! `clipgrasp serve`: the web viewer of a run (`clipgrasp_viewer`); with `--ros`, its "send to
//! robot" button publishes queries to the ROS node (`clipgrasp_ros::QueryClient`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use clipgrasp_ros::{QueryClient, RosOptions};
use clipgrasp_viewer::state::RenderQuality;
use clipgrasp_viewer::{RobotLink, ServeOptions, Server, Viewer, ViewerError};

/// `clipgrasp serve ...`
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Run folder (a radiance field; with a feature field, queries and grasps too).
    #[arg(long)]
    run: PathBuf,
    /// Port to listen on (0: any free port, printed).
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// Address to bind. The default serves this machine only; `0.0.0.0` exposes the viewer
    /// (no authentication) to the network.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Renders run at once (and as many queries, grasps and sends besides); 0: one per core.
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Render with the run's own march (as `clipgrasp render`) instead of the faster display
    /// march (3x the step, samples under 1e-3 weight skipped; see docs/viewer.md).
    #[arg(long)]
    exact: bool,
    /// Enable "send to robot": publish queries to the ROS node (`clipgrasp ros`) over the
    /// master of ROS_MASTER_URI (needs a build with `--features ros`).
    #[arg(long)]
    ros: bool,
}

struct RosLink(QueryClient);

impl RobotLink for RosLink {
    fn send(&self, message: &str) -> Result<String, ViewerError> {
        self.0
            .ask(message, Duration::from_secs(30))
            .map_err(|e| ViewerError::Robot(e.to_string()))
    }
}

/// Run `clipgrasp serve`.
pub fn run(a: ServeArgs) -> Result<()> {
    let robot: Option<Box<dyn RobotLink>> = if a.ros {
        let client = QueryClient::connect(&RosOptions {
            name: "clipgrasp_viewer".into(),
            max_wait_s: 10.0,
            ..RosOptions::default()
        })
        .context("--ros")?;
        Some(Box::new(RosLink(client)))
    } else {
        None
    };
    eprintln!("loading {} ...", a.run.display());
    let quality = if a.exact {
        RenderQuality::Exact
    } else {
        RenderQuality::Display
    };
    let viewer = Viewer::open(&a.run, quality, robot)?;
    let server = Server::start(
        viewer,
        &ServeOptions {
            host: a.host,
            port: a.port,
            jobs: a.jobs,
        },
    )?;
    // One line on stdout, for people and scripts (a port of 0 is resolved here).
    println!("viewer: http://{}/", server.addr());
    eprintln!("serving until Ctrl-C");
    server.wait_for_signal()?;
    Ok(())
}
