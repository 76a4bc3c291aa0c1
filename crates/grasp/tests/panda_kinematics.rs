//! Panda kinematics against an independent implementation and hand-derived poses.
//!
//! The reference below composes the FCI modified-DH transforms (Franka Control Interface
//! documentation, "Robot and interface specifications") with plain 4x4 arrays, written out
//! element by element, without nalgebra, so a slip in the library's composition shows here.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use clipgrasp_grasp::panda::{self, EndFrame, IkOptions, Joints, DOF, Q_MAX, Q_MIN};
use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};

type M4 = [[f64; 4]; 4];

/// Craig's modified DH transform written out: RotX(alpha) TransX(a) RotZ(theta) TransZ(d).
fn craig(a: f64, d: f64, alpha: f64, theta: f64) -> M4 {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    [
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -d * sa],
        [st * sa, ct * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn mul(x: &M4, y: &M4) -> M4 {
    let mut out = [[0.0; 4]; 4];
    for r in 0..4 {
        for c in 0..4 {
            out[r][c] = (0..4).map(|k| x[r][k] * y[k][c]).sum();
        }
    }
    out
}

/// Reference FK, with the FCI table typed in again (a, d, alpha per joint, then the flange).
fn reference_fk(q: &Joints, tcp: bool) -> M4 {
    let table = [
        (0.0, 0.333, 0.0),
        (0.0, 0.0, -FRAC_PI_2),
        (0.0, 0.316, FRAC_PI_2),
        (0.0825, 0.0, FRAC_PI_2),
        (-0.0825, 0.384, -FRAC_PI_2),
        (0.0, 0.0, FRAC_PI_2),
        (0.088, 0.0, FRAC_PI_2),
    ];
    let mut t = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for (i, &(a, d, alpha)) in table.iter().enumerate() {
        t = mul(&t, &craig(a, d, alpha, q[i]));
    }
    t = mul(&t, &craig(0.0, 0.107, 0.0, 0.0));
    if tcp {
        t = mul(&t, &craig(0.0, 0.1034, 0.0, -FRAC_PI_4));
    }
    t
}

fn assert_pose_close(pose: &Isometry3<f64>, m: &M4, tol: f64, what: &str) {
    let h = pose.to_homogeneous();
    for r in 0..3 {
        for c in 0..4 {
            assert!(
                (h[(r, c)] - m[r][c]).abs() < tol,
                "{what}: element ({r},{c}) library {} reference {}",
                h[(r, c)],
                m[r][c]
            );
        }
    }
}

/// SplitMix64, test-local so the library's generator is not the one checking itself.
struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn joints(&mut self) -> Joints {
        let mut q = [0.0; DOF];
        for i in 0..DOF {
            q[i] = Q_MIN[i] + self.f() * (Q_MAX[i] - Q_MIN[i]);
        }
        q
    }
}

#[test]
fn zero_configuration_by_hand() {
    // At q = 0 the arm stands straight up: z = 0.333 + 0.316 + 0.384 = 1.033, the two
    // 0.0825 offsets cancel, a7 = 0.088 moves x, frame 7's z points down so the flange sits
    // 0.107 lower, with axes x = +x0, y = -y0, z = -z0.
    let q = [0.0; DOF];
    let f = panda::fk(&q, EndFrame::Flange);
    let p = f.translation.vector;
    assert!((p - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-9, "{p}");
    let r = f.rotation.to_rotation_matrix();
    let expect = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
    assert!((r.matrix() - expect).norm() < 1e-9, "{r}");
    // TCP 0.1034 m further along the flange z (down), hand turned -45 degrees about it.
    let t = panda::fk(&q, EndFrame::Tcp);
    assert!((t.translation.vector - Vector3::new(0.088, 0.0, 0.926 - 0.1034)).norm() < 1e-9);
    let expect_tcp = expect * Rotation3::from_axis_angle(&Vector3::z_axis(), -FRAC_PI_4).matrix();
    assert!((t.rotation.to_rotation_matrix().matrix() - expect_tcp).norm() < 1e-9);
}

#[test]
fn single_joint_motions_by_hand() {
    // Joint 1 turns everything about the base z axis.
    let mut q = [0.0; DOF];
    q[0] = FRAC_PI_2;
    let p = panda::fk(&q, EndFrame::Flange).translation.vector;
    assert!((p - Vector3::new(0.0, 0.088, 0.926)).norm() < 1e-9, "{p}");
    // Joint 2 turns the arm above the shoulder (0, 0, 0.333) about +y of the base.
    let th: f64 = 0.5;
    let mut q = [0.0; DOF];
    q[1] = th;
    let (x, z) = (0.088, 0.926 - 0.333);
    let expect = Vector3::new(
        x * th.cos() + z * th.sin(),
        0.0,
        0.333 - x * th.sin() + z * th.cos(),
    );
    let p = panda::fk(&q, EndFrame::Flange).translation.vector;
    assert!((p - expect).norm() < 1e-9, "{p} vs {expect}");
    // Joint 7 spins the flange about its own axis: position unchanged.
    let mut q = [0.0; DOF];
    q[6] = 1.0;
    let f = panda::fk(&q, EndFrame::Flange);
    assert!((f.translation.vector - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-9);
    let x_axis = f.rotation * Vector3::x();
    assert!(
        (x_axis - Vector3::new(1.0_f64.cos(), -(1.0_f64.sin()), 0.0)).norm() < 1e-9,
        "{x_axis}"
    );
}

#[test]
fn ready_pose_matches_published_value() {
    // franka_ros / libfranka examples: at the "ready" pose the hand TCP is at about
    // (0.307, 0, 0.487) pointing straight down.
    let t = panda::fk(&panda::Q_READY, EndFrame::Tcp);
    let p = t.translation.vector;
    assert!((p - Vector3::new(0.307, 0.0, 0.487)).norm() < 1e-3, "{p}");
    let z = t.rotation * Vector3::z();
    assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9, "{z}");
}

#[test]
fn fk_matches_independent_reference() {
    let mut rng = Rng(7);
    for k in 0..200 {
        let q = rng.joints();
        assert_pose_close(
            &panda::fk(&q, EndFrame::Flange),
            &reference_fk(&q, false),
            1e-12,
            &format!("flange {k}"),
        );
        assert_pose_close(
            &panda::fk(&q, EndFrame::Tcp),
            &reference_fk(&q, true),
            1e-12,
            &format!("tcp {k}"),
        );
    }
}

#[test]
fn ik_round_trips_on_500_random_poses() {
    let mut rng = Rng(2026);
    let o = IkOptions::default();
    let n = 500;
    let mut solved = 0;
    let mut worst_p: f64 = 0.0;
    let mut worst_r: f64 = 0.0;
    let mut iters = 0;
    for _ in 0..n {
        let q_true = rng.joints();
        let target = panda::fk(&q_true, EndFrame::Tcp);
        let s = panda::ik(&target, EndFrame::Tcp, None, &o);
        iters += s.iterations;
        assert!(
            panda::within_limits(&s.q, 0.0),
            "limits violated: {:?}",
            s.q
        );
        // Check the answer independently of the solver's own error report.
        let reached = reference_fk(&s.q, true);
        let p_err = (Vector3::new(reached[0][3], reached[1][3], reached[2][3])
            - target.translation.vector)
            .norm();
        let r_reached = Rotation3::from_matrix_unchecked(Matrix3::new(
            reached[0][0],
            reached[0][1],
            reached[0][2],
            reached[1][0],
            reached[1][1],
            reached[1][2],
            reached[2][0],
            reached[2][1],
            reached[2][2],
        ));
        let r_err = UnitQuaternion::from_rotation_matrix(&r_reached)
            .angle_to(&target.rotation)
            .to_degrees();
        if s.reachable {
            assert!(
                p_err <= 1e-3 && r_err <= 0.5,
                "claimed reachable but error {p_err} m {r_err} deg"
            );
            solved += 1;
            worst_p = worst_p.max(p_err);
            worst_r = worst_r.max(r_err);
        }
    }
    let rate = solved as f64 / n as f64;
    eprintln!(
        "IK round trip: {solved}/{n} solved ({:.1} %), worst {worst_p:.2e} m {worst_r:.2e} deg, {:.1} iterations/pose",
        100.0 * rate,
        iters as f64 / n as f64
    );
    assert!(rate >= 0.99, "solved only {solved}/{n}");
}

#[test]
fn ik_flange_frame_and_seed() {
    let q_true = [0.4, 0.3, -0.2, -1.8, 0.1, 2.0, 0.5];
    let target = panda::fk(&q_true, EndFrame::Flange);
    let s = panda::ik(
        &target,
        EndFrame::Flange,
        Some(&q_true),
        &IkOptions::default(),
    );
    assert!(s.reachable);
    assert_eq!(s.seeds_tried, 1);
    assert_eq!(s.iterations, 0, "seeding with the answer needs no step");
}
