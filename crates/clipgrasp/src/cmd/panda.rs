//! `clipgrasp panda fk|ik|hand-eye|scan`: Franka Panda kinematics on the command line, JSON on
//! stdout, over the pipeline's robot stages (`clipgrasp_pipeline::panda`; see
//! `docs/handeye.md`).
//!
//! ```text
//! clipgrasp panda hand-eye --pairs <pairs.json> --out <hand_eye.json>
//! clipgrasp panda scan --target <x y z> --radius <m> --views <N> --hand-eye <hand_eye.json> [--out <scan.json>] [--calibration <calib.json>]
//! ```

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand, ValueEnum};
use clipgrasp_grasp::panda::EndFrame;
use clipgrasp_grasp::ScanConfig;
use clipgrasp_pipeline::panda::{self as pipeline_panda, ScanOptions};
use serde_json::Value;

/// `clipgrasp panda ...`
#[derive(Args, Debug)]
pub struct PandaArgs {
    #[command(subcommand)]
    command: PandaCommand,
}

#[derive(Subcommand, Debug)]
enum PandaCommand {
    /// Forward kinematics: pose of the flange and of the hand TCP in `panda_link0`.
    Fk {
        /// Seven joint angles q1..q7 in radians.
        #[arg(num_args = 1.., allow_negative_numbers = true, required = true)]
        q: Vec<f64>,
    },
    /// Inverse kinematics of a pose `x y z qx qy qz qw` in `panda_link0` (exit 0 with
    /// `"reachable": false` when no solution within the joint limits exists).
    Ik {
        /// Position (m) and unit quaternion (x y z w).
        #[arg(num_args = 1.., allow_negative_numbers = true, required = true)]
        pose: Vec<f64>,
        /// First seed configuration (seven angles); further seeds are deterministic.
        #[arg(long, num_args = 7, allow_negative_numbers = true)]
        seed_q: Option<Vec<f64>>,
        /// Which frame the pose is of.
        #[arg(long, value_enum, default_value_t = FrameArg::Tcp)]
        frame: FrameArg,
    },
    /// Hand-eye calibration of the wrist camera (eye in hand, AX = XB, Park & Martin 1994):
    /// solve `flange_from_camera` from recorded pose pairs and write it; prints the residuals.
    HandEye(HandEyeArgs),
    /// Plan N reachable poses whose wrist camera looks at a target from many directions, and
    /// one joint trajectory through them (above the table, within the velocity limits).
    Scan(ScanArgs),
}

/// `clipgrasp panda hand-eye`
#[derive(Args, Debug)]
struct HandEyeArgs {
    /// Pose pairs: a JSON list of `{"joints": [q1..q7]` or `"base_from_flange": pose,
    /// "target_from_camera": pose}` (poses as `{"matrix": 4x4}`, bare 4x4 rows or
    /// `{"rotation_xyzw", "translation"}`; camera in the OpenGL convention, -Z forward, +Y up).
    #[arg(long)]
    pairs: PathBuf,
    /// The hand-eye file to write (`flange_from_camera`, atomically).
    #[arg(long)]
    out: PathBuf,
}

/// `clipgrasp panda scan`
#[derive(Args, Debug)]
struct ScanArgs {
    /// The point to look at (m): base frame (`panda_link0`), or the world frame with
    /// --calibration.
    #[arg(long, num_args = 3, allow_negative_numbers = true, value_names = ["X", "Y", "Z"], required = true)]
    target: Vec<f64>,
    /// Camera-to-target distance (m).
    #[arg(long)]
    radius: f64,
    /// Views to plan.
    #[arg(long, default_value_t = 12)]
    views: usize,
    /// The hand-eye file (`clipgrasp panda hand-eye --out`).
    #[arg(long)]
    hand_eye: PathBuf,
    /// Write the plan here (atomically) and print a summary; without it the plan goes to stdout.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Calibration (or a generated scene's `scene.json`) with `world_from_base`: the target
    /// and the table are then in the world frame; its `table_height` is the default table.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Table height (m) in the target's frame; default: the calibration's `table_height`, else
    /// the base's mounting plane (z = 0 of `panda_link0`).
    #[arg(long, allow_negative_numbers = true)]
    table_z: Option<f64>,
    /// Lowest view elevation above the horizontal (degrees).
    #[arg(long, default_value_t = 20.0, allow_negative_numbers = true)]
    min_elevation: f64,
    /// Highest view elevation (degrees, at most 89).
    #[arg(long, default_value_t = 75.0, allow_negative_numbers = true)]
    max_elevation: f64,
    /// Candidate directions sampled (0: three per view, at least 24).
    #[arg(long, default_value_t = 0)]
    candidates: usize,
    /// Fraction of the joint velocity limits used.
    #[arg(long, default_value_t = 0.5)]
    velocity_scale: f64,
    /// Rest at each view (s).
    #[arg(long, default_value_t = 0.5)]
    dwell: f64,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FrameArg {
    Tcp,
    Flange,
}

impl From<FrameArg> for EndFrame {
    fn from(f: FrameArg) -> Self {
        match f {
            FrameArg::Tcp => EndFrame::Tcp,
            FrameArg::Flange => EndFrame::Flange,
        }
    }
}

fn scan(a: ScanArgs) -> Result<Value> {
    let o = ScanOptions {
        target: a.target,
        hand_eye: a.hand_eye,
        calibration: a.calibration,
        table_z: a.table_z,
        config: ScanConfig {
            views: a.views,
            radius: a.radius,
            min_elevation_deg: a.min_elevation,
            max_elevation_deg: a.max_elevation,
            candidates: a.candidates,
            velocity_scale: a.velocity_scale,
            dwell_s: a.dwell,
            ..ScanConfig::default()
        },
    };
    Ok(pipeline_panda::scan_to(&o, a.out.as_deref())?)
}

/// Run `clipgrasp panda`.
pub fn run(args: PandaArgs) -> Result<()> {
    let out = match args.command {
        PandaCommand::HandEye(a) => pipeline_panda::hand_eye(&a.pairs, &a.out)?,
        PandaCommand::Scan(a) => scan(a)?,
        PandaCommand::Fk { q } => pipeline_panda::fk(&q)?,
        PandaCommand::Ik {
            pose,
            seed_q,
            frame,
        } => pipeline_panda::ik(&pose, seed_q.as_deref(), frame.into())?,
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
