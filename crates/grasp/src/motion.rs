//! Grasp motion for the Panda: start → pre-grasp (0.10 m back along the approach) → grasp
//! (straight-line approach) → close → lift 0.10 m (straight up), as a joint-space trajectory
//! within the FCI joint velocity limits.
//!
//! Each segment is a path of joint configurations (IK of Cartesian samples, each seeded by
//! the previous one, so the arm does not switch branches), timed with one cubic profile
//! `s(t) = 3 tau^2 - 2 tau^3` (rest to rest, peak speed 1.5 / T) whose duration makes the
//! fastest joint reach `velocity_scale * DQ_MAX`. Every path sample is checked for collisions
//! of the hand model and of the arm's capsules ([`crate::ArmModel`], from the grasp settings)
//! with the scene and the table; on lift, the grasped object's box is ignored for both.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::arm::ArmSamples;
use crate::error::GraspError;
use crate::hand::{hand_collides, HandModel, HandSamples};
use crate::panda::{self, EndFrame, IkOptions, Joints, DOF, DQ_MAX};
use crate::scene::SceneGeometry;
use crate::types::{Grasp, GraspConfig};

/// The ROS joint names of the Panda arm.
pub const JOINT_NAMES: [&str; DOF] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
];

/// Motion settings.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct MotionConfig {
    /// Pre-grasp distance back along the approach (m).
    pub pregrasp_distance: f64,
    /// Lift height along world +z (m).
    pub lift_height: f64,
    /// Fraction of the joint velocity limits used (safety factor).
    pub velocity_scale: f64,
    /// Cartesian samples per straight-line segment.
    pub cartesian_steps: usize,
    /// Largest joint change between two collision-checked samples (rad).
    pub check_step: f64,
    /// Time given to closing the hand (s).
    pub close_duration: f64,
    /// Spacing of the output trajectory points (s).
    pub sample_dt: f64,
    /// Largest joint jump allowed between consecutive Cartesian IK samples (rad); a larger one
    /// means the IK changed branch.
    pub max_joint_jump: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            pregrasp_distance: 0.10,
            lift_height: 0.10,
            velocity_scale: 0.5,
            cartesian_steps: 10,
            check_step: 0.02,
            close_duration: 1.0,
            sample_dt: 0.05,
            max_joint_jump: 0.5,
        }
    }
}

/// A named pose of the motion.
#[derive(Clone, Debug, Serialize)]
pub struct Waypoint {
    /// `start`, `pregrasp`, `grasp`, `close`, `lift`.
    pub name: String,
    /// TCP pose in the robot base.
    pub base_from_tcp: Isometry3<f64>,
    /// Arm configuration.
    pub q: Joints,
    /// Finger gap (m).
    pub gripper: f64,
    /// Time from the start of the trajectory (s).
    pub time: f64,
}

/// One point of the timed trajectory.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TrajectoryPoint {
    /// Time from start (s).
    pub time_from_start: f64,
    /// Joint positions (rad).
    pub positions: Joints,
    /// Joint velocities (rad/s).
    pub velocities: Joints,
    /// Finger gap (m).
    pub gripper: f64,
}

/// The full grasp motion.
#[derive(Clone, Debug, Serialize)]
pub struct Motion {
    /// Joint names of `positions`.
    pub joint_names: [&'static str; DOF],
    /// The named waypoints.
    pub waypoints: Vec<Waypoint>,
    /// Timed joint trajectory.
    pub points: Vec<TrajectoryPoint>,
    /// Largest |joint velocity| / limit over the trajectory.
    pub peak_velocity_fraction: f64,
}

struct Segment {
    name: &'static str,
    path: Vec<Joints>,
    gripper: (f64, f64),
    /// Duration when the path does not move the arm (closing the hand).
    min_duration: f64,
}

fn cartesian_path(
    name: &'static str,
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    q_from: &Joints,
    cfg: &MotionConfig,
    ik: &IkOptions,
) -> Result<Vec<Joints>, GraspError> {
    let steps = cfg.cartesian_steps.max(1);
    let mut path = vec![*q_from];
    let mut q = *q_from;
    for k in 1..=steps {
        let t = k as f64 / steps as f64;
        let p = from.translation.vector.lerp(&to.translation.vector, t);
        let r = from.rotation.slerp(&to.rotation, t);
        let pose = Isometry3::from_parts(Translation3::from(p), r);
        // Seed with the previous sample only: a restart elsewhere would switch branches.
        let s = panda::ik(
            &pose,
            EndFrame::Tcp,
            Some(&q),
            &IkOptions {
                seeds: 1,
                ..ik.clone()
            },
        );
        if !s.reachable {
            return Err(GraspError::Unreachable {
                segment: name,
                step: k,
                steps,
                position_error_m: s.position_error_m,
            });
        }
        let jump = crate::grasp::joint_distance(&s.q, &q);
        if jump > cfg.max_joint_jump {
            return Err(GraspError::Discontinuous {
                segment: name,
                jump,
            });
        }
        q = s.q;
        path.push(q);
    }
    Ok(path)
}

/// Largest over segments and joints of |dq| / (scale * vmax).
pub(crate) fn path_duration(path: &[Joints], cfg: &MotionConfig) -> f64 {
    let n = path.len().saturating_sub(1);
    if n == 0 {
        return 0.0;
    }
    let mut worst: f64 = 0.0;
    for w in path.windows(2) {
        for i in 0..DOF {
            worst = worst.max((w[1][i] - w[0][i]).abs() / (cfg.velocity_scale * DQ_MAX[i]));
        }
    }
    // u in [0, 1] runs through n pieces: dq/du = n * dq_piece; peak du/dt = 1.5 / T.
    1.5 * n as f64 * worst
}

/// Append `path` to `points`, timed with the cubic rest-to-rest profile (duration from
/// [`path_duration`], at least `min_duration`), starting at time `t0`; the path's first point
/// is left out when `points` already ends the previous segment. Raises `peak` to the largest
/// |velocity| / limit; returns the segment's duration (s).
pub(crate) fn append_timed(
    points: &mut Vec<TrajectoryPoint>,
    path: &[Joints],
    gripper: (f64, f64),
    min_duration: f64,
    t0: f64,
    cfg: &MotionConfig,
    peak: &mut f64,
) -> f64 {
    let dur = path_duration(path, cfg).max(min_duration).max(1e-3);
    let n = ((dur / cfg.sample_dt).ceil() as usize).max(1);
    let first = if points.is_empty() { 0 } else { 1 };
    for k in first..=n {
        let tau = k as f64 / n as f64;
        let s = 3.0 * tau * tau - 2.0 * tau * tau * tau;
        let ds = (6.0 * tau - 6.0 * tau * tau) / dur;
        let (q, dqdu) = path_at(path, s);
        let v: Joints = std::array::from_fn(|i| dqdu[i] * ds);
        for i in 0..DOF {
            *peak = peak.max(v[i].abs() / DQ_MAX[i]);
        }
        points.push(TrajectoryPoint {
            time_from_start: t0 + tau * dur,
            positions: q,
            velocities: v,
            gripper: gripper.0 + s * (gripper.1 - gripper.0),
        });
    }
    dur
}

fn path_at(path: &[Joints], u: f64) -> (Joints, Joints) {
    // Position and d/du at u in [0, 1], piecewise linear.
    let n = path.len() - 1;
    if n == 0 {
        return (path[0], [0.0; DOF]);
    }
    let x = (u.clamp(0.0, 1.0) * n as f64).min(n as f64 - 1e-12);
    let k = x.floor() as usize;
    let f = x - k as f64;
    let mut q = [0.0; DOF];
    let mut d = [0.0; DOF];
    for i in 0..DOF {
        q[i] = path[k][i] + f * (path[k + 1][i] - path[k][i]);
        d[i] = n as f64 * (path[k + 1][i] - path[k][i]);
    }
    (q, d)
}

/// Check every sample of `path` (at most `cfg.check_step` rad apart) for hand and arm
/// collisions with the scene and its table.
pub(crate) fn check_path(
    name: &'static str,
    scene: &dyn SceneGeometry,
    hand: &HandSamples,
    arm: &ArmSamples,
    gripper: f64,
    path: &[Joints],
    world_from_base: &Isometry3<f64>,
    cfg: &MotionConfig,
    table_clearance: f64,
    ignore: Option<&(Point3<f64>, Point3<f64>)>,
) -> Result<(), GraspError> {
    for w in path.windows(2) {
        let jump = crate::grasp::joint_distance(&w[0], &w[1]);
        let sub = ((jump / cfg.check_step).ceil() as usize).max(1);
        for s in 0..=sub {
            let t = s as f64 / sub as f64;
            let mut q = [0.0; DOF];
            for i in 0..DOF {
                q[i] = w[0][i] + t * (w[1][i] - w[0][i]);
            }
            let pose = world_from_base * panda::fk(&q, EndFrame::Tcp);
            if hand_collides(scene, hand, gripper, &pose, table_clearance, ignore) {
                let p = pose.translation.vector;
                return Err(GraspError::Collision {
                    segment: name,
                    position: [p.x, p.y, p.z],
                });
            }
            if let Some(c) = arm.contact(scene, &q, world_from_base, table_clearance, ignore) {
                return Err(GraspError::ArmCollision {
                    segment: name,
                    link: c.link,
                    what: if c.table { "the table" } else { "the scene" },
                    position: c.position,
                });
            }
        }
    }
    Ok(())
}

/// Plan the pick of `grasp` from `q_start`. `target_box` (world, min/max) bounds the grasped
/// object: it travels with the hand on lift, so occupancy inside its swept box is ignored there.
pub fn plan_motion(
    scene: &dyn SceneGeometry,
    grasp: &Grasp,
    world_from_base: &Isometry3<f64>,
    q_start: &Joints,
    target_box: &(Point3<f64>, Point3<f64>),
    hand_model: &HandModel,
    grasp_cfg: &GraspConfig,
    cfg: &MotionConfig,
) -> Result<Motion, GraspError> {
    let hand = HandSamples::new(hand_model, 0.0);
    let arm = ArmSamples::new(&grasp_cfg.arm);
    let base_from_world = world_from_base.inverse();
    let grasp_pose = grasp.base_from_tcp;
    // Back off along the approach (the TCP z axis).
    let pre_pose = grasp_pose * Isometry3::translation(0.0, 0.0, -cfg.pregrasp_distance);
    let up_base = base_from_world.rotation * Vector3::z();
    let lift_pose = Isometry3::from_parts(
        Translation3::from(grasp_pose.translation.vector + up_base * cfg.lift_height),
        grasp_pose.rotation,
    );
    let ik = &grasp_cfg.ik;
    // Pre-grasp: solved near the grasp solution so the approach stays on one branch.
    let pre = panda::ik(&pre_pose, EndFrame::Tcp, Some(&grasp.ik.q), ik);
    if !pre.reachable {
        return Err(GraspError::Unreachable {
            segment: "pregrasp",
            step: 1,
            steps: 1,
            position_error_m: pre.position_error_m,
        });
    }
    let mut to_pre = Vec::new();
    let sub = ((crate::grasp::joint_distance(q_start, &pre.q) / 0.05).ceil() as usize).max(1);
    for s in 0..=sub {
        let t = s as f64 / sub as f64;
        to_pre.push(std::array::from_fn(|i| {
            q_start[i] + t * (pre.q[i] - q_start[i])
        }));
    }
    let approach = cartesian_path("approach", &pre_pose, &grasp_pose, &pre.q, cfg, ik)?;
    let q_grasp = *approach.last().unwrap_or(&pre.q);
    let lift = cartesian_path("lift", &grasp_pose, &lift_pose, &q_grasp, cfg, ik)?;

    let opening = grasp.opening;
    check_path(
        "to_pregrasp",
        scene,
        &hand,
        &arm,
        opening,
        &to_pre,
        world_from_base,
        cfg,
        grasp_cfg.table_clearance,
        None,
    )?;
    check_path(
        "approach",
        scene,
        &hand,
        &arm,
        opening,
        &approach,
        world_from_base,
        cfg,
        grasp_cfg.table_clearance,
        None,
    )?;
    let lo = target_box.0 - Vector3::repeat(0.01);
    let hi = target_box.1 + Vector3::repeat(0.01) + Vector3::z() * cfg.lift_height;
    // Closed on the object: check the fingers just outside its width.
    check_path(
        "lift",
        scene,
        &hand,
        &arm,
        grasp.width + 0.004,
        &lift,
        world_from_base,
        cfg,
        grasp_cfg.table_clearance,
        Some(&(lo, hi)),
    )?;

    let segments = [
        Segment {
            name: "pregrasp",
            path: to_pre,
            gripper: (opening, opening),
            min_duration: 0.0,
        },
        Segment {
            name: "grasp",
            path: approach,
            gripper: (opening, opening),
            min_duration: 0.0,
        },
        Segment {
            name: "close",
            path: vec![q_grasp],
            gripper: (opening, grasp.width),
            min_duration: cfg.close_duration,
        },
        Segment {
            name: "lift",
            path: lift,
            gripper: (grasp.width, grasp.width),
            min_duration: 0.0,
        },
    ];
    let mut waypoints = vec![Waypoint {
        name: "start".into(),
        base_from_tcp: panda::fk(q_start, EndFrame::Tcp),
        q: *q_start,
        gripper: opening,
        time: 0.0,
    }];
    let mut points = Vec::new();
    let mut t0 = 0.0;
    let mut peak: f64 = 0.0;
    for seg in &segments {
        let dur = append_timed(
            &mut points,
            &seg.path,
            seg.gripper,
            seg.min_duration,
            t0,
            cfg,
            &mut peak,
        );
        t0 += dur;
        let q_end = *seg.path.last().unwrap_or(q_start);
        waypoints.push(Waypoint {
            name: seg.name.into(),
            base_from_tcp: panda::fk(&q_end, EndFrame::Tcp),
            q: q_end,
            gripper: seg.gripper.1,
            time: t0,
        });
    }
    Ok(Motion {
        joint_names: JOINT_NAMES,
        waypoints,
        points,
        peak_velocity_fraction: peak,
    })
}
