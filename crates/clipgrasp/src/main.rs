//! `clipgrasp`: the command line of the whole pipeline, a thin binary over
//! `clipgrasp_pipeline`. Each subcommand lives in its own module under `cmd/` (its arguments
//! and what it prints), except the ROS front end's (`ros`, `capture`, `sim-camera`), which
//! `clipgrasp_ros::cli` owns; `progress` draws the pipeline's progress as bars; this file
//! parses arguments and maps errors to exit codes.
//!
//! Exit codes: 0 success, 2 bad input or any other error (one line on stderr, never a panic).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cmd;
mod progress;

#[derive(Parser, Debug)]
#[command(
    name = "clipgrasp",
    version,
    about = "Find and grasp objects from a text instruction: CLIP feature fields on the CPU"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The whole mission offline on a generated scene: encode, train both fields, query,
    /// ground, grasp, report (report.html).
    Demo(cmd::demo::DemoArgs),
    /// Train a field of a run folder.
    #[command(subcommand)]
    Train(cmd::train::TrainCommand),
    /// Render views of a trained radiance field (colour, depth, opacity PNGs).
    Render(cmd::render::RenderArgs),
    /// Evaluate a run against ground truth.
    #[command(subcommand)]
    Eval(cmd::eval::EvalCommand),
    /// Record a wrist camera posed by the arm's joint states (ROS1) into a dataset in the
    /// robot base frame.
    Capture(clipgrasp_ros::cli::CaptureArgs),
    /// Simulated wrist camera: a generated scene rendered along a `panda scan` trajectory,
    /// published as Image + CameraInfo + JointState (ROS1).
    SimCamera(clipgrasp_ros::cli::SimCameraArgs),
    /// Import posed images made elsewhere: `import colmap --model sparse/0 --out DIR`.
    #[command(subcommand)]
    Import(cmd::import::ImportCommand),
    /// Generate a ground-truth tabletop scene (images, depth, masks, boxes, transforms).
    Synth(cmd::synth::SynthArgs),
    /// Franka Panda kinematics and the wrist camera: `panda fk`, `panda ik`, `panda hand-eye`, `panda scan`.
    Panda(cmd::panda::PandaArgs),
    /// Franka Hand grasps + Panda pick trajectory for a grounded region.
    Grasp(cmd::grasp::GraspArgs),
    /// Benchmarks: `bench grasp --seeds 21,22` (text-to-grasp success on generated scenes).
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
    /// Replay a plan in MuJoCo on its generated scene: held, or why not (needs MuJoCo 4.2).
    Simulate(cmd::simulate::SimulateArgs),
    /// Ground truth of generated scenes for the grasp stage: grounding, geometry, scoring.
    #[command(subcommand, name = "grasp-gt")]
    GraspGt(cmd::grasp_gt::GraspGtCommand),
    /// Web viewer of a run: type a phrase, see it in 3D, orbit, plan and send the grasp.
    Serve(cmd::serve::ServeArgs),
    /// ROS1 node: text queries in, grasp pose / trajectory / markers out (`--features ros`).
    Ros(clipgrasp_ros::cli::RosArgs),
    /// CLIP embeddings of texts or images (JSON lines).
    Clip(cmd::clip::ClipArgs),
    /// Per-pixel CLIP feature maps of a dataset (sliding window or dense MaskCLIP), cached.
    Encode(cmd::encode::EncodeArgs),
    /// Window-size comparison heatmaps of one image for one text (the paper's Fig. 3).
    Heatmap2d(cmd::encode::Heatmap2dArgs),
    /// Text query on a run: heatmaps, 3D grounding (grounding.json), points.ply.
    Query(cmd::query::QueryArgs),
    /// Train the compact CLIP on generated scenes (or `--eval MODEL`: zero-shot window accuracy).
    TrainClip(Box<cmd::train_clip::TrainClipArgs>),
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(a) => cmd::demo::run(a),
        Command::Train(c) => cmd::train::run(c),
        Command::Render(a) => cmd::render::run(a),
        Command::Eval(c) => cmd::eval::run(c),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Import(c) => cmd::import::run(c),
        Command::Capture(a) => Ok(clipgrasp_ros::cli::run_capture(a)?),
        Command::SimCamera(a) => Ok(clipgrasp_ros::cli::run_sim_camera(a)?),
        Command::Panda(a) => cmd::panda::run(a),
        Command::Grasp(a) => cmd::grasp::run(a),
        Command::Bench(c) => cmd::bench::run(c),
        Command::GraspGt(c) => cmd::grasp_gt::run(c),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Ros(a) => Ok(clipgrasp_ros::cli::run_ros(a)?),
        Command::Serve(a) => cmd::serve::run(a),
        Command::Clip(a) => cmd::clip::run(a),
        Command::Encode(a) => cmd::encode::run_encode(a),
        Command::Heatmap2d(a) => cmd::encode::run_heatmap2d(a),
        Command::Query(a) => cmd::query::run(a),
        Command::TrainClip(a) => cmd::train_clip::run(*a),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
