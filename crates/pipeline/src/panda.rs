//! The robot's own stages: Franka Panda forward and inverse kinematics as JSON reports
//! (`clipgrasp_grasp::panda`, FCI documentation, "Robot and interface specifications"), the
//! wrist camera's hand-eye calibration from recorded pose pairs (`AX = XB`, Park & Martin
//! 1994: [`hand_eye`], writes `hand_eye.json`) and the scan plan of views around a target
//! ([`scan`], `scan.json`; see `docs/handeye.md`).

use std::path::{Path, PathBuf};

use clipgrasp_grasp::nalgebra::{
    Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3,
};
use clipgrasp_grasp::panda::{self, EndFrame, IkOptions, Joints, DOF};
use clipgrasp_grasp::{
    load_pairs, plan_scan, solve_hand_eye, Calibration, HandEye, PoseRecord, ScanConfig,
    ScanPlanFile,
};
use serde_json::{json, Value};

use crate::error::{invalid, Result};

/// Seven finite joint angles (`what` names them in errors).
pub fn joints(values: &[f64], what: &str) -> Result<Joints> {
    if values.len() != DOF {
        return Err(invalid!(
            "{what}: expected {DOF} joint angles, got {}",
            values.len()
        ));
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(invalid!("{what}: joint angle {v} is not finite"));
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

/// Forward kinematics of `q`: the flange and the hand TCP in `panda_link0`.
pub fn fk(q: &[f64]) -> Result<Value> {
    let q = joints(q, "fk")?;
    Ok(json!({
        "frame": "panda_link0",
        "q": q,
        "within_limits": panda::within_limits(&q, 0.0),
        "flange": pose_json(&panda::fk(&q, EndFrame::Flange)),
        "tcp": pose_json(&panda::fk(&q, EndFrame::Tcp)),
    }))
}

/// Inverse kinematics of `pose` = `x y z qx qy qz qw` in `panda_link0` for `frame`, from an
/// optional first seed; `"reachable": false` when no solution within the joint limits exists.
pub fn ik(pose: &[f64], seed_q: Option<&[f64]>, frame: EndFrame) -> Result<Value> {
    if pose.len() != 7 {
        return Err(invalid!(
            "ik: expected 7 numbers `x y z qx qy qz qw`, got {}",
            pose.len()
        ));
    }
    if let Some(v) = pose.iter().find(|v| !v.is_finite()) {
        return Err(invalid!("ik: pose value {v} is not finite"));
    }
    let quat = Quaternion::new(pose[6], pose[3], pose[4], pose[5]);
    if quat.norm() < 1e-6 {
        return Err(invalid!(
            "ik: quaternion ({}, {}, {}, {}) has zero length",
            pose[3],
            pose[4],
            pose[5],
            pose[6]
        ));
    }
    let target = Isometry3::from_parts(
        Translation3::from(Vector3::new(pose[0], pose[1], pose[2])),
        UnitQuaternion::from_quaternion(quat),
    );
    let seed = seed_q.map(|s| joints(s, "--seed-q")).transpose()?;
    let s = panda::ik(&target, frame, seed.as_ref(), &IkOptions::default());
    let mut v = serde_json::to_value(&s).map_err(|e| invalid!("ik result: {e}"))?;
    v["frame"] = json!(match frame {
        EndFrame::Tcp => "tcp",
        EndFrame::Flange => "flange",
    });
    v["reached"] = pose_json(&panda::fk(&s.q, frame));
    Ok(v)
}

/// Solves `flange_from_camera` from the pose pairs in `pairs`, writes it to `out` (with its
/// residuals) and returns the report.
pub fn hand_eye(pairs: &Path, out: &Path) -> Result<Value> {
    let list = load_pairs(pairs)?;
    let s = solve_hand_eye(&list).map_err(|e| invalid!("{}: {e}", pairs.display()))?;
    let he = HandEye {
        flange_from_camera: s.flange_from_camera,
        residuals: Some(s.residuals),
    };
    he.save(out)?;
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
        out.display()
    );
    Ok(json!({
        "out": out,
        "flange_from_camera": pose_json(&s.flange_from_camera),
        "base_from_target": pose_json(&s.base_from_target),
        "residuals": r,
    }))
}

/// `clipgrasp panda scan`.
#[derive(Clone, Debug)]
pub struct ScanOptions {
    /// The point to look at (m): base frame, or the world frame with `calibration`.
    pub target: Vec<f64>,
    /// The hand-eye file.
    pub hand_eye: PathBuf,
    /// Calibration with `world_from_base` (its `table_height` is the default table).
    pub calibration: Option<PathBuf>,
    /// Table height in the target's frame (default: the calibration's, else z = 0).
    pub table_z: Option<f64>,
    /// The planner's settings (`table_z` is filled in from the above).
    pub config: ScanConfig,
}

/// Plans the scan; returns the plan and its one-line summary.
/// [`scan`], then `scan.json` written to `out` (atomically) with a summary of it returned, or
/// without `out` the plan itself returned (for stdout); the one-line summary is logged.
pub fn scan_to(o: &ScanOptions, out: Option<&Path>) -> Result<Value> {
    let (plan, summary) = scan(o)?;
    let Some(out) = out else {
        tracing::info!("{summary}");
        return serde_json::to_value(&plan).map_err(|e| invalid!("scan plan: {e}"));
    };
    clipgrasp_core::write_json_atomic(out, &plan)?;
    tracing::info!("{summary} -> {}", out.display());
    Ok(json!({
        "out": out,
        "views_requested": plan.views_requested,
        "views_planned": plan.views_planned,
        "complete": plan.complete,
        "note": plan.note,
        "counts": plan.counts,
        "duration_s": plan.trajectory.duration_s,
    }))
}

pub fn scan(o: &ScanOptions) -> Result<(ScanPlanFile, String)> {
    let [x, y, z] = o.target[..] else {
        return Err(invalid!(
            "--target: expected 3 numbers x y z, got {}",
            o.target.len()
        ));
    };
    let he = HandEye::load(&o.hand_eye)?;
    let (world_from_base, table_height) = match &o.calibration {
        Some(p) => {
            let (c, h) = Calibration::load_with_table(p)?;
            (Some(c.world_from_base), h)
        }
        None => (None, None),
    };
    let cfg = ScanConfig {
        table_z: o.table_z.or(table_height),
        ..o.config.clone()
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
    Ok((plan, summary))
}

/// The joint trajectory of a scan plan file (`clipgrasp panda scan --out`) as `(time, q)`.
pub fn scan_trajectory(path: &Path) -> Result<Vec<(f64, Joints)>> {
    let plan: ScanPlanFile = crate::read_config(path, "scan plan (clipgrasp panda scan --out)")?;
    let trajectory: Vec<(f64, Joints)> = plan
        .trajectory
        .points
        .iter()
        .map(|p| (p.time_from_start, p.positions))
        .collect();
    if trajectory.len() < 2 {
        return Err(invalid!(
            "{}: the trajectory has fewer than 2 points",
            path.display()
        ));
    }
    Ok(trajectory)
}
