//! Franka Emika Panda kinematics: forward kinematics to the flange and to the Franka Hand's
//! tool centre point (TCP), the geometric Jacobian, and numeric inverse kinematics with joint
//! limits.
//!
//! Source of every constant: Franka Control Interface (FCI) documentation, "Robot and interface
//! specifications" (frankaemika.github.io/docs/control_parameters.html): the modified
//! (Craig) Denavit-Hartenberg table of the Panda arm, the flange offset `d = 0.107 m`, the
//! default end-effector frame of the Franka Hand (`F_T_EE`: 0.1034 m along the flange z axis,
//! rotated by -pi/4 about it), and the joint position and velocity limits.
//!
//! Modified DH (Craig): `prev_from_i = RotX(alpha) * TransX(a) * RotZ(theta_i) * TransZ(d)`,
//! with `a` and `alpha` from row `i` of the FCI table, joint `i` rotating about the z axis of
//! frame `i`. Frames: `base` is `panda_link0`; `flange` is `panda_link8`; `tcp` is the hand's
//! `panda_hand_tcp` (between the fingertips' pads, z = approach, y = closing direction of the
//! fingers as in the FCI hand frame, x completing the frame).
//!
//! Inverse kinematics: damped least squares (Levenberg-Marquardt with adaptive damping) on the
//! 6x7 geometric Jacobian, joints clamped to their limits after every step, a null-space bias
//! toward the middle of the limits, and several deterministic seeds; a pose is reported
//! unreachable when no seed converges within tolerance.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use nalgebra::{Isometry3, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Number of arm joints.
pub const DOF: usize = 7;

/// A joint configuration in radians, joint 1 first.
pub type Joints = [f64; DOF];

/// 6x7 geometric Jacobian: rows 0..3 linear velocity, rows 3..6 angular velocity, both in the
/// base frame.
pub type Jacobian = SMatrix<f64, 6, DOF>;

/// One row of the modified DH table (FCI documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhRow {
    /// Link length `a` (m), applied along the previous x axis.
    pub a: f64,
    /// Link offset `d` (m), applied along the new z axis.
    pub d: f64,
    /// Link twist `alpha` (rad), about the previous x axis.
    pub alpha: f64,
}

/// The Panda's modified DH table, joints 1..7 (FCI "Robot and interface specifications").
pub const DH: [DhRow; DOF] = [
    DhRow {
        a: 0.0,
        d: 0.333,
        alpha: 0.0,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.316,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.0825,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: -0.0825,
        d: 0.384,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.088,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
];

/// Flange offset along the z axis of frame 7 (m), FCI table row "Flange".
pub const FLANGE_D: f64 = 0.107;

/// Franka Hand TCP: distance from the flange along its z axis (m), FCI default `F_T_EE`.
pub const TCP_OFFSET: f64 = 0.1034;

/// Franka Hand mounting rotation about the flange z axis (rad), FCI default `F_T_EE`.
pub const HAND_YAW: f64 = -FRAC_PI_4;

/// Lower joint position limits (rad), FCI "Limits for Panda".
pub const Q_MIN: Joints = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];

/// Upper joint position limits (rad), FCI "Limits for Panda".
pub const Q_MAX: Joints = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];

/// Joint velocity limits (rad/s), FCI "Limits for Panda".
pub const DQ_MAX: Joints = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100];

/// The "ready" configuration used by Franka's examples (also our default IK seed).
pub const Q_READY: Joints = [
    0.0,
    -FRAC_PI_4,
    0.0,
    -3.0 * FRAC_PI_4,
    0.0,
    FRAC_PI_2,
    FRAC_PI_4,
];

/// Which frame of the arm a pose refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum EndFrame {
    /// `panda_link8`, the flange.
    Flange,
    /// `panda_hand_tcp`, the Franka Hand's tool centre point.
    #[default]
    Tcp,
}

/// `prev_from_i` of one modified DH row at joint angle `theta`.
pub fn dh_transform(row: &DhRow, theta: f64) -> Isometry3<f64> {
    Isometry3::rotation(Vector3::x() * row.alpha)
        * Isometry3::translation(row.a, 0.0, 0.0)
        * Isometry3::rotation(Vector3::z() * theta)
        * Isometry3::translation(0.0, 0.0, row.d)
}

/// `flange_from_tcp` of the Franka Hand.
pub fn flange_from_tcp() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, TCP_OFFSET),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), HAND_YAW),
    )
}

/// `base_from_link_i` for i = 1..7 (index 0..6), then `base_from_flange` (index 7).
pub fn link_frames(q: &Joints) -> [Isometry3<f64>; DOF + 1] {
    let mut out = [Isometry3::identity(); DOF + 1];
    let mut acc = Isometry3::identity();
    for i in 0..DOF {
        acc *= dh_transform(&DH[i], q[i]);
        out[i] = acc;
    }
    out[DOF] = acc * Isometry3::translation(0.0, 0.0, FLANGE_D);
    out
}

/// Forward kinematics: `base_from_flange` or `base_from_tcp`.
pub fn fk(q: &Joints, frame: EndFrame) -> Isometry3<f64> {
    let flange = link_frames(q)[DOF];
    match frame {
        EndFrame::Flange => flange,
        EndFrame::Tcp => flange * flange_from_tcp(),
    }
}

/// Geometric Jacobian of `frame`'s origin and orientation, in the base frame, and the pose.
pub fn jacobian(q: &Joints, frame: EndFrame) -> (Jacobian, Isometry3<f64>) {
    let frames = link_frames(q);
    let end = match frame {
        EndFrame::Flange => frames[DOF],
        EndFrame::Tcp => frames[DOF] * flange_from_tcp(),
    };
    let p_end = end.translation.vector;
    let mut j = Jacobian::zeros();
    for i in 0..DOF {
        let z = frames[i].rotation * Vector3::z();
        let o = frames[i].translation.vector;
        let v = z.cross(&(p_end - o));
        for r in 0..3 {
            j[(r, i)] = v[r];
            j[(r + 3, i)] = z[r];
        }
    }
    (j, end)
}

/// Whether every joint lies within its position limits (with `tol` rad slack).
pub fn within_limits(q: &Joints, tol: f64) -> bool {
    (0..DOF).all(|i| q[i] >= Q_MIN[i] - tol && q[i] <= Q_MAX[i] + tol)
}

/// Clamp a configuration to the joint limits.
pub fn clamp_to_limits(q: &mut Joints) {
    for i in 0..DOF {
        q[i] = q[i].clamp(Q_MIN[i], Q_MAX[i]);
    }
}

/// Settings of the numeric inverse kinematics.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct IkOptions {
    /// Iterations per seed before giving up on it.
    pub max_iterations: usize,
    /// Seeds tried at most: the given seed (or `Q_READY`), the middle of the limits, then
    /// deterministic pseudo-random configurations within the limits.
    pub seeds: usize,
    /// Converged when the position error is at most this (m).
    pub tol_position: f64,
    /// Converged when the orientation error is at most this (rad).
    pub tol_orientation: f64,
    /// Initial Levenberg-Marquardt damping (squared, added to `J J^T`).
    pub damping: f64,
    /// Gain of the null-space pull toward the middle of the joint limits.
    pub nullspace_gain: f64,
    /// Largest change of any joint in one step (rad).
    pub max_step: f64,
    /// Seed of the pseudo-random restarts (the same seed gives the same answers).
    pub random_seed: u64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 150,
            seeds: 48,
            tol_position: 1e-5,
            tol_orientation: 1e-4,
            damping: 1e-3,
            nullspace_gain: 0.05,
            max_step: 0.4,
            random_seed: 0x5eed_f4a7_c0de,
        }
    }
}

/// Result of [`ik`]: the best configuration found and how far its pose is from the target.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct IkSolution {
    /// Whether a configuration within the limits reached the target within tolerance.
    pub reachable: bool,
    /// Best configuration found (within the joint limits, even when unreachable).
    pub q: Joints,
    /// Distance between the reached and target positions (m).
    pub position_error_m: f64,
    /// Rotation angle between the reached and target orientations (degrees).
    pub orientation_error_deg: f64,
    /// Iterations summed over all seeds tried.
    pub iterations: usize,
    /// Number of seeds tried.
    pub seeds_tried: usize,
}

/// Pose error `[target.p - p; log(target.R * R^T)]` in the base frame.
fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> SVector<f64, 6> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    SVector::<f64, 6>::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Small deterministic generator (SplitMix64) for the IK restarts.
#[derive(Clone, Debug)]
pub(crate) struct SplitMix(pub u64);

impl SplitMix {
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub(crate) fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A uniformly random configuration within the limits.
pub(crate) fn random_joints(rng: &mut SplitMix) -> Joints {
    let mut q = [0.0; DOF];
    for i in 0..DOF {
        q[i] = Q_MIN[i] + rng.next_f64() * (Q_MAX[i] - Q_MIN[i]);
    }
    q
}

struct SeedResult {
    q: Joints,
    err_p: f64,
    err_r: f64,
    iterations: usize,
}

fn solve_from(
    target: &Isometry3<f64>,
    frame: EndFrame,
    seed: &Joints,
    o: &IkOptions,
) -> SeedResult {
    let mut q = *seed;
    clamp_to_limits(&mut q);
    let mut q_mid = [0.0; DOF];
    for i in 0..DOF {
        q_mid[i] = 0.5 * (Q_MIN[i] + Q_MAX[i]);
    }
    let (mut jac, mut pose) = jacobian(&q, frame);
    let mut e = pose_error(target, &pose);
    let mut lambda = o.damping;
    let mut iterations = 0;
    let converged = |e: &SVector<f64, 6>| {
        e.fixed_rows::<3>(0).norm() <= o.tol_position
            && e.fixed_rows::<3>(3).norm() <= o.tol_orientation
    };
    while iterations < o.max_iterations && !converged(&e) {
        iterations += 1;
        // dq = J^T (J J^T + lambda I)^-1 e, plus (I - J^+ J) k (q_mid - q).
        let a: Matrix6<f64> = jac * jac.transpose() + Matrix6::identity() * lambda;
        let Some(chol) = a.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let pinv = jac.transpose() * chol.inverse();
        let mut dq = pinv * e;
        let mut bias = SVector::<f64, DOF>::zeros();
        for i in 0..DOF {
            bias[i] = o.nullspace_gain * (q_mid[i] - q[i]) / (Q_MAX[i] - Q_MIN[i]);
        }
        dq += bias - pinv * (jac * bias);
        let largest = dq.amax();
        if largest > o.max_step {
            dq *= o.max_step / largest;
        }
        let mut q_new = q;
        for i in 0..DOF {
            q_new[i] += dq[i];
        }
        clamp_to_limits(&mut q_new);
        let (jac_new, pose_new) = jacobian(&q_new, frame);
        let e_new = pose_error(target, &pose_new);
        if e_new.norm() < e.norm() {
            q = q_new;
            jac = jac_new;
            pose = pose_new;
            e = e_new;
            lambda = (lambda * 0.3).max(1e-9);
        } else {
            lambda = (lambda * 8.0).min(10.0);
            if lambda >= 10.0 {
                break; // stuck (typically against a joint limit): try another seed
            }
        }
    }
    let _ = pose;
    SeedResult {
        q,
        err_p: e.fixed_rows::<3>(0).norm(),
        err_r: e.fixed_rows::<3>(3).norm(),
        iterations,
    }
}

/// Upper bound on the distance from the shoulder (joint 2 axis point, `(0, 0, 0.333)`) to the
/// flange origin: the sum of every link length and offset after it (triangle inequality).
pub fn max_reach_flange() -> f64 {
    DH[2].d + DH[3].a.abs() + DH[4].a.abs() + DH[4].d + DH[6].a.abs() + FLANGE_D
}

/// Numeric inverse kinematics of `target` (`base_from_<frame>`), starting from `seed` (or
/// [`Q_READY`]) and then from further deterministic seeds until one converges.
pub fn ik(
    target: &Isometry3<f64>,
    frame: EndFrame,
    seed: Option<&Joints>,
    o: &IkOptions,
) -> IkSolution {
    // Sound early out: beyond the arm's longest possible stretch no seed can succeed.
    let shoulder = Vector3::new(0.0, 0.0, DH[0].d);
    let reach = max_reach_flange()
        + if frame == EndFrame::Tcp {
            TCP_OFFSET
        } else {
            0.0
        };
    let dist = (target.translation.vector - shoulder).norm();
    if !dist.is_finite() || dist > reach {
        let pose = fk(&Q_READY, frame);
        return IkSolution {
            reachable: false,
            q: Q_READY,
            position_error_m: (pose.translation.vector - target.translation.vector).norm(),
            orientation_error_deg: pose.rotation.angle_to(&target.rotation).to_degrees(),
            iterations: 0,
            seeds_tried: 0,
        };
    }
    let mut rng = SplitMix(o.random_seed);
    let mut best: Option<SeedResult> = None;
    let mut iterations = 0;
    let mut tried = 0;
    let mut q_mid = [0.0; DOF];
    for i in 0..DOF {
        q_mid[i] = 0.5 * (Q_MIN[i] + Q_MAX[i]);
    }
    for s in 0..o.seeds.max(1) {
        let start = match s {
            0 => *seed.unwrap_or(&Q_READY),
            1 => q_mid,
            _ => random_joints(&mut rng),
        };
        let r = solve_from(target, frame, &start, o);
        iterations += r.iterations;
        tried += 1;
        let ok = r.err_p <= o.tol_position && r.err_r <= o.tol_orientation;
        let better = best
            .as_ref()
            .is_none_or(|b| r.err_p + 0.1 * r.err_r < b.err_p + 0.1 * b.err_r);
        if better {
            best = Some(r);
        }
        if ok {
            break;
        }
    }
    let b = best.unwrap_or(SeedResult {
        q: Q_READY,
        err_p: f64::INFINITY,
        err_r: f64::INFINITY,
        iterations: 0,
    });
    IkSolution {
        reachable: b.err_p <= o.tol_position
            && b.err_r <= o.tol_orientation
            && within_limits(&b.q, 0.0),
        q: b.q,
        position_error_m: b.err_p,
        orientation_error_deg: b.err_r.to_degrees(),
        iterations,
        seeds_tried: tried,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobian_matches_finite_differences() {
        let q = [0.3, -0.5, 0.2, -2.0, 0.4, 1.5, -0.3];
        let (j, pose) = jacobian(&q, EndFrame::Tcp);
        let h = 1e-6;
        for i in 0..DOF {
            let mut qh = q;
            qh[i] += h;
            let ph = fk(&qh, EndFrame::Tcp);
            let dp = (ph.translation.vector - pose.translation.vector) / h;
            let dr = (ph.rotation * pose.rotation.inverse()).scaled_axis() / h;
            for r in 0..3 {
                assert!((j[(r, i)] - dp[r]).abs() < 1e-5, "linear {r},{i}");
                assert!((j[(r + 3, i)] - dr[r]).abs() < 1e-5, "angular {r},{i}");
            }
        }
    }

    #[test]
    fn reach_bound_holds_on_random_configurations() {
        let bound = max_reach_flange();
        assert!((bound - 1.06).abs() < 1e-12, "{bound}");
        let mut rng = SplitMix(11);
        for _ in 0..2000 {
            let p = fk(&random_joints(&mut rng), EndFrame::Flange)
                .translation
                .vector;
            assert!((p - Vector3::new(0.0, 0.0, 0.333)).norm() <= bound);
        }
    }

    #[test]
    fn far_pose_is_unreachable_and_within_limits() {
        let target = Isometry3::translation(2.0, 0.0, 0.5);
        let s = ik(
            &target,
            EndFrame::Tcp,
            None,
            &IkOptions {
                seeds: 4,
                ..Default::default()
            },
        );
        assert!(!s.reachable);
        assert!(within_limits(&s.q, 0.0));
        assert!(s.position_error_m > 0.5);
    }
}
