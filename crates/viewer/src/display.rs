//! What the page draws in 3D, computed on the server in the run's `world` frame: the corners of
//! a grounded box, the Franka Hand at a grasp as line segments, the tool centre point's path
//! along the pick motion.

use clipgrasp_grasp::nalgebra::{Isometry3, Point3};
use clipgrasp_grasp::panda::{fk, EndFrame};
use clipgrasp_grasp::{Calibration, PickPlan};
use clipgrasp_query::ObbOut;

/// The 8 corners of `obb`: corner `i` is `center + sum_k (bit k of i ? +1 : -1) h_k a_k`, so two
/// corners share an edge exactly when their indices differ in one bit.
pub fn box_corners(obb: &ObbOut) -> [[f32; 3]; 8] {
    std::array::from_fn(|i| {
        let mut p = obb.center;
        for k in 0..3 {
            let s = if i >> k & 1 == 1 { 1.0 } else { -1.0 };
            for (c, a) in p.iter_mut().zip(obb.axes[k]) {
                *c += s * obb.half_extents[k] * a;
            }
        }
        p
    })
}

/// Franka Hand finger length and palm-to-flange distance drawn (m), from the TCP.
const FINGER: f64 = 0.045;
const PALM_TO_FLANGE: f64 = 0.058;

/// The hand at `tcp_pose` (the TCP in `world`, fingers along its y axis, approach along +z)
/// opened to `opening`: fingers, palm and wrist as segments in the run's frame.
pub fn gripper_segments(
    nerf_from_world: &clipgrasp_grasp::Similarity,
    world_from_tcp: &Isometry3<f64>,
    opening: f64,
) -> Vec<[[f32; 3]; 2]> {
    let h = 0.5 * opening;
    let local = [
        ([0.0, h, 0.0], [0.0, h, -FINGER]),
        ([0.0, -h, 0.0], [0.0, -h, -FINGER]),
        ([0.0, h, -FINGER], [0.0, -h, -FINGER]),
        ([0.0, 0.0, -FINGER], [0.0, 0.0, -FINGER - PALM_TO_FLANGE]),
    ];
    let to = |p: [f64; 3]| {
        let w = world_from_tcp * Point3::new(p[0], p[1], p[2]);
        let n = nerf_from_world.point(&w);
        [n.x as f32, n.y as f32, n.z as f32]
    };
    local.iter().map(|&(a, b)| [to(a), to(b)]).collect()
}

/// The tool centre point at every trajectory point of the plan, in the run's frame.
pub fn tcp_path(plan: &PickPlan, calib: &Calibration) -> Vec<[f32; 3]> {
    let nerf_from_world = calib.world_from_nerf.inverse();
    plan.motion
        .points
        .iter()
        .map(|pt| {
            let base_from_tcp = fk(&pt.positions, EndFrame::Tcp);
            let w = calib.world_from_base * Point3::from(base_from_tcp.translation.vector);
            let n = nerf_from_world.point(&w);
            [n.x as f32, n.y as f32, n.z as f32]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use clipgrasp_grasp::nalgebra::{Translation3, UnitQuaternion, Vector3};
    use clipgrasp_grasp::Similarity;

    #[test]
    fn box_corners_differ_in_one_bit_along_one_edge() {
        // A box rotated 90 degrees about z: axis 0 is world y.
        let obb = ObbOut {
            center: [1.0, 2.0, 3.0],
            axes: [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            half_extents: [0.1, 0.2, 0.3],
        };
        let c = box_corners(&obb);
        assert_eq!(c[0], [1.2, 1.9, 2.7]);
        assert_eq!(c[7], [0.8, 2.1, 3.3]);
        // Corners 0 and 1 differ along axis 0 (world y) by 2 * 0.1.
        let d: Vec<f32> = (0..3).map(|k| c[1][k] - c[0][k]).collect();
        assert!((d[0]).abs() < 1e-6 && (d[1] - 0.2).abs() < 1e-6 && d[2].abs() < 1e-6);
    }

    #[test]
    fn gripper_fingers_straddle_the_tcp_along_y() {
        // TCP at (0, 0, 0.1), approaching straight down: tcp z = world -z (rotation of pi about x).
        let world_from_tcp = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.1),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let s = gripper_segments(&Similarity::identity(), &world_from_tcp, 0.06);
        assert_eq!(s.len(), 4);
        let close = |a: [f32; 3], b: [f64; 3]| (0..3).all(|k| (a[k] as f64 - b[k]).abs() < 1e-6);
        // Finger tips at y = -+0.03 (y flips under the rotation), fingers rising to z = 0.145.
        assert!(close(s[0][0], [0.0, -0.03, 0.1]), "{:?}", s[0]);
        assert!(close(s[0][1], [0.0, -0.03, 0.1 + FINGER]), "{:?}", s[0]);
        assert!(close(s[1][0], [0.0, 0.03, 0.1]), "{:?}", s[1]);
        assert!(close(s[3][1], [0.0, 0.0, 0.1 + FINGER + PALM_TO_FLANGE]));
        // In a run frame at half scale, shifted by 1 in x: nerf = (world - t) / 2.
        let world_from_nerf = Similarity {
            scale: 2.0,
            rotation: UnitQuaternion::identity(),
            translation: Vector3::new(1.0, 0.0, 0.0),
        };
        let n = gripper_segments(&world_from_nerf.inverse(), &world_from_tcp, 0.06);
        assert!(close(n[1][0], [-0.5, 0.015, 0.05]), "{:?}", n[1]);
    }
}
