//! `clipgrasp panda fk|ik|hand-eye|scan`: Franka Panda kinematics on the command line, JSON on
//! stdout. Kinematics: `clipgrasp_grasp::panda` (FCI documentation, "Robot and interface
//! specifications"); the hand-eye solver (Park & Martin 1994) and the scan planner:
//! `clipgrasp_grasp::{solve_hand_eye, plan_scan}` (see `docs/handeye.md`).
//!
//! ```text
//! clipgrasp panda hand-eye --pairs <pairs.json> --out <hand_eye.json>
//! clipgrasp panda scan --target <x y z> --radius <m> --views <N> --hand-eye <hand_eye.json> [--out <scan.json>] [--calibration <calib.json>]
//! ```

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::{Args, Subcommand, ValueEnum};
use clipgrasp_grasp::nalgebra::{
    Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3,
};
use clipgrasp_grasp::panda::{self, EndFrame, IkOptions, Joints, DOF};
use clipgrasp_grasp::{
    load_pairs, plan_scan, solve_hand_eye, Calibration, HandEye, PoseRecord, ScanConfig,
};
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

fn hand_eye(a: HandEyeArgs) -> Result<Value> {
    let pairs = load_pairs(&a.pairs)?;
    let s = solve_hand_eye(&pairs).map_err(|e| anyhow::anyhow!("{}: {e}", a.pairs.display()))?;
    let he = HandEye {
        flange_from_camera: s.flange_from_camera,
        residuals: Some(s.residuals),
    };
    he.save(&a.out)?;
    let r = &s.residuals;
    tracing::info!(
        "hand-eye from {} poses ({} motions): rotation residual {:.3} deg rms / {:.3} max, \
         translation {:.2} mm rms / {:.2} max; board pose spread {:.3} deg / {:.2} mm -> {}",
        r.poses,
        r.motions,
        r.rotation_rms_deg,
        r.rotation_max_deg,
        r.translation_rms_m * 1e3,
        r.translation_max_m * 1e3,
        r.target_rotation_max_deg,
        r.target_translation_max_m * 1e3,
        a.out.display()
    );
    Ok(json!({
        "out": a.out,
        "flange_from_camera": pose_json(&s.flange_from_camera),
        "base_from_target": pose_json(&s.base_from_target),
        "residuals": r,
    }))
}

fn scan(a: ScanArgs) -> Result<Option<Value>> {
    let [x, y, z] = a.target[..] else {
        bail!("--target: expected 3 numbers x y z, got {}", a.target.len());
    };
    let he = HandEye::load(&a.hand_eye)?;
    let (world_from_base, table_height) = match &a.calibration {
        Some(p) => {
            let (c, h) = Calibration::load_with_table(p)?;
            (Some(c.world_from_base), h)
        }
        None => (None, None),
    };
    let cfg = ScanConfig {
        views: a.views,
        radius: a.radius,
        min_elevation_deg: a.min_elevation,
        max_elevation_deg: a.max_elevation,
        candidates: a.candidates,
        table_z: a.table_z.or(table_height),
        velocity_scale: a.velocity_scale,
        dwell_s: a.dwell,
        ..ScanConfig::default()
    };
    let plan = plan_scan(&Point3::new(x, y, z), &he, world_from_base.as_ref(), &cfg)?;
    let c = &plan.counts;
    let summary = format!(
        "scan: {} of {} views planned ({} candidates: {} unreachable, {} hitting the table, {} \
         reachable, {} not connectable); trajectory {:.1} s, {} points",
        plan.views_planned,
        plan.views_requested,
        c.candidates,
        c.unreachable,
        c.colliding,
        c.reachable,
        c.unconnected,
        plan.trajectory.duration_s,
        plan.trajectory.points.len()
    );
    if let Some(note) = &plan.note {
        tracing::warn!("{note}");
    }
    match a.out {
        Some(out) => {
            clipgrasp_core::write_json_atomic(&out, &plan)?;
            tracing::info!("{summary} -> {}", out.display());
            Ok(Some(json!({
                "out": out,
                "views_requested": plan.views_requested,
                "views_planned": plan.views_planned,
                "complete": plan.complete,
                "note": plan.note,
                "counts": plan.counts,
                "duration_s": plan.trajectory.duration_s,
            })))
        }
        None => {
            tracing::info!("{summary}");
            println!("{}", serde_json::to_string_pretty(&plan)?);
            Ok(None)
        }
    }
}

/// Run `clipgrasp panda`.
pub fn run(args: PandaArgs) -> Result<()> {
    let out = match args.command {
        PandaCommand::HandEye(a) => hand_eye(a)?,
        PandaCommand::Scan(a) => match scan(a)? {
            Some(v) => v,
            None => return Ok(()),
        },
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
