//! `clipgrasp panda fk|ik`: Franka Panda kinematics on the command line, JSON on stdout.
//! Kinematics: `clipgrasp_grasp::panda` (FCI documentation, "Robot and interface
//! specifications").

use anyhow::{bail, Result};
use clap::{Args, Subcommand, ValueEnum};
use clipgrasp_grasp::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use clipgrasp_grasp::panda::{self, EndFrame, IkOptions, Joints, DOF};
use clipgrasp_grasp::PoseRecord;
use serde_json::{json, Value};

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

fn joints(values: &[f64], what: &str) -> Result<Joints> {
    if values.len() != DOF {
        bail!("{what}: expected {DOF} joint angles, got {}", values.len());
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        bail!("{what}: joint angle {v} is not finite");
    }
    let mut q = [0.0; DOF];
    q.copy_from_slice(values);
    Ok(q)
}

/// JSON of a pose as `grasp.json` writes poses: position, quaternion (x y z w) and
/// row-major homogeneous matrix.
fn pose_json(p: &Isometry3<f64>) -> Value {
    json!(PoseRecord::new(p))
}

/// Run `clipgrasp panda`.
pub fn run(args: PandaArgs) -> Result<()> {
    let out = match args.command {
        PandaCommand::Fk { q } => {
            let q = joints(&q, "fk")?;
            json!({
                "frame": "panda_link0",
                "q": q,
                "within_limits": panda::within_limits(&q, 0.0),
                "flange": pose_json(&panda::fk(&q, EndFrame::Flange)),
                "tcp": pose_json(&panda::fk(&q, EndFrame::Tcp)),
            })
        }
        PandaCommand::Ik {
            pose,
            seed_q,
            frame,
        } => {
            if pose.len() != 7 {
                bail!(
                    "ik: expected 7 numbers `x y z qx qy qz qw`, got {}",
                    pose.len()
                );
            }
            if let Some(v) = pose.iter().find(|v| !v.is_finite()) {
                bail!("ik: pose value {v} is not finite");
            }
            let quat = Quaternion::new(pose[6], pose[3], pose[4], pose[5]);
            if quat.norm() < 1e-6 {
                bail!(
                    "ik: quaternion ({}, {}, {}, {}) has zero length",
                    pose[3],
                    pose[4],
                    pose[5],
                    pose[6]
                );
            }
            let target = Isometry3::from_parts(
                Translation3::from(Vector3::new(pose[0], pose[1], pose[2])),
                UnitQuaternion::from_quaternion(quat),
            );
            let seed = seed_q
                .as_deref()
                .map(|s| joints(s, "--seed-q"))
                .transpose()?;
            let s = panda::ik(&target, frame.into(), seed.as_ref(), &IkOptions::default());
            let mut v = serde_json::to_value(&s)?;
            v["frame"] = json!(match frame {
                FrameArg::Tcp => "tcp",
                FrameArg::Flange => "flange",
            });
            v["reached"] = pose_json(&panda::fk(&s.q, frame.into()));
            v
        }
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
