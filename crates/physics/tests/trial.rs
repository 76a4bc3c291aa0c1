//! The physics judge on hand-built scenes whose outcome is worked out by hand.
//!
//! With pad friction mu = 0.5 the friction cone's half angle is atan(0.5) = 26.6 degrees, and
//! two contacts hold an object (force closure, Nguyen 1988) when the line between them lies
//! inside both cones. 70 N per finger then carries up to 2 * 0.5 * 70 = 70 N of load: 7.1 kg
//! at rest, less under the shake.
//!
//! MuJoCo is opened from `$MUJOCO_LIB` (`.ci/mujoco-setup.sh`); without it these tests say so
//! in one line and pass, unless `CLIPGRASP_REQUIRE_MUJOCO` is set (CI), where they fail.

use std::f64::consts::FRAC_PI_4;
use std::path::Path;

use clipgrasp_physics::{
    force_closure, library, rest_drift, run_trial, Failure, HandParams, PhysicsError, SceneLayout,
    TrialConfig, TrialPlan,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn mujoco() -> bool {
    match library() {
        Ok(_) => true,
        Err(e) if std::env::var_os("CLIPGRASP_REQUIRE_MUJOCO").is_none() => {
            eprintln!("SKIPPED (MuJoCo missing; CI sets CLIPGRASP_REQUIRE_MUJOCO): {e}");
            false
        }
        Err(e) => panic!("CLIPGRASP_REQUIRE_MUJOCO is set and MuJoCo cannot be opened: {e}"),
    }
}

/// A scene file in the generator's layout: table top at z = 0, then the given object bodies.
fn scene(bodies: &[String]) -> SceneLayout {
    let text = format!(
        "<mujoco model=\"test\">\n<compiler angle=\"radian\" autolimits=\"true\"/>\n\
         <option timestep=\"0.002\" cone=\"elliptic\" impratio=\"10\" integrator=\"implicitfast\"/>\n\
         <default><geom friction=\"0.5 0.005 0.0001\" condim=\"4\" solref=\"0.004 1\" solimp=\"0.95 0.99 0.001\"/></default>\n\
         <worldbody>\n<geom name=\"table\" type=\"box\" size=\"0.4 0.4 0.02\" pos=\"0 0 -0.02\"/>\n{}</worldbody>\n</mujoco>\n",
        bodies.join("")
    );
    SceneLayout::parse(Path::new("test.xml"), text).expect("a valid layout")
}

/// A box of half extents `h` resting on the table at (x, y).
fn boxed(id: u16, x: f64, y: f64, h: [f64; 3], density: f64) -> String {
    format!(
        "<body name=\"object_{id}\" pos=\"{x} {y} {}\"><freejoint name=\"object_{id}\"/>\
         <geom name=\"object_{id}_body_0\" type=\"box\" size=\"{} {} {}\" density=\"{density}\"/></body>\n",
        h[2], h[0], h[1], h[2]
    )
}

fn ball(id: u16, x: f64, y: f64, r: f64) -> String {
    format!(
        "<body name=\"object_{id}\" pos=\"{x} {y} {r}\"><freejoint name=\"object_{id}\"/>\
         <geom name=\"object_{id}_body_0\" type=\"sphere\" size=\"{r}\" density=\"300\"/></body>\n"
    )
}

/// Top-down grasp: approach -z (TCP z down), closing along world `y` (TCP y).
fn top_down(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

/// `pose` backed off 10 cm against its approach direction.
fn pre(pose: &Isometry3<f64>) -> Isometry3<f64> {
    let back = pose.rotation * Vector3::new(0.0, 0.0, -0.10);
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + back),
        pose.rotation,
    )
}

fn plan(target: u16, grasp: Isometry3<f64>, opening: f64) -> TrialPlan {
    TrialPlan {
        target,
        world_from_pregrasp: pre(&grasp),
        world_from_grasp: grasp,
        opening,
    }
}

const BOX: [f64; 3] = [0.05, 0.03, 0.03];

#[test]
fn a_box_gripped_across_two_parallel_faces_holds() {
    if !mujoco() {
        return;
    }
    // Closing along y across the 6 cm faces: both normals on the closing line, inside the cone.
    let s = scene(&[boxed(2, 0.0, 0.0, BOX, 250.0)]);
    let t = run_trial(
        &s,
        &plan(2, top_down(0.0, 0.0, 0.045), 0.078),
        &TrialConfig::default(),
    )
    .expect("the trial runs");
    assert!(t.held, "{t:?}");
    assert_eq!(t.pads_at_end, 2);
    assert!((t.closed_opening_m - 0.06).abs() < 0.003, "{t:?}");
    assert!(t.lifted_after_shake_m > 0.09, "{t:?}");
}

#[test]
fn the_same_box_pinched_across_one_top_edge_slips() {
    if !mujoco() {
        return;
    }
    // The hand tilted 45 degrees about x, TCP 3 mm inside the top edge (y = 0.03, z = 0.06)
    // on its diagonal: a 6 mm pinch whose pads meet the top face and the side face, their
    // normals 45 degrees off the closing line, outside the 26.6 degree cone: no force closure,
    // the box is squeezed out.
    let s = scene(&[boxed(2, 0.0, 0.0, BOX, 250.0)]);
    let tilt =
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI - FRAC_PI_4);
    let grasp = Isometry3::from_parts(Translation3::new(0.0, 0.027, 0.057), tilt);
    let t = run_trial(&s, &plan(2, grasp, 0.04), &TrialConfig::default()).expect("the trial runs");
    assert!(!t.held, "{t:?}");
    assert!(
        matches!(
            t.failure,
            Some(Failure::SlippedOnLift | Failure::PushedWhileClosing | Failure::OnePadOnly)
        ),
        "{t:?}"
    );
}

#[test]
fn a_grasp_that_closes_on_air_fails() {
    if !mujoco() {
        return;
    }
    let s = scene(&[boxed(2, 0.0, 0.0, BOX, 250.0)]);
    let t = run_trial(
        &s,
        &plan(2, top_down(0.0, 0.15, 0.04), 0.07),
        &TrialConfig::default(),
    )
    .expect("the trial runs");
    assert_eq!(t.failure, Some(Failure::ClosedOnAir), "{t:?}");
    assert!(t.closed_opening_m < 0.002, "{t:?}");
}

#[test]
fn a_ball_gripped_through_its_centre_holds() {
    if !mujoco() {
        return;
    }
    let s = scene(&[ball(2, 0.05, -0.02, 0.035)]);
    let t = run_trial(
        &s,
        &plan(2, top_down(0.05, -0.02, 0.035), 0.078),
        &TrialConfig::default(),
    )
    .expect("the trial runs");
    assert!(t.held, "{t:?}");
    assert!((t.closed_opening_m - 0.07).abs() < 0.003, "{t:?}");
}

#[test]
fn the_scene_at_rest_stays_at_rest() {
    if !mujoco() {
        return;
    }
    let s = scene(&[
        boxed(2, 0.0, 0.0, BOX, 250.0),
        ball(3, 0.15, 0.1, 0.04),
        boxed(4, -0.15, 0.1, [0.02, 0.02, 0.06], 900.0),
    ]);
    let (drift, _) = rest_drift(&s, 2.0).expect("the trial runs");
    assert!(drift < 0.001, "moved {drift} m");
}

#[test]
fn the_hand_opens_at_most_80_mm_and_squeezes_with_at_most_70_n_per_finger() {
    if !mujoco() {
        return;
    }
    let s = scene(&[boxed(2, 0.0, 0.0, BOX, 250.0)]);
    // Opening: 81 mm is refused; a box 9 cm across cannot be entered from above.
    let e = run_trial(
        &s,
        &plan(2, top_down(0.0, 0.0, 0.045), 0.081),
        &TrialConfig::default(),
    )
    .expect_err("refused");
    assert!(matches!(e, PhysicsError::Plan(_)), "{e}");
    let wide = scene(&[boxed(2, 0.0, 0.0, [0.03, 0.045, 0.03], 250.0)]);
    let t = run_trial(
        &wide,
        &plan(2, top_down(0.0, 0.0, 0.045), 0.08),
        &TrialConfig::default(),
    )
    .expect("the trial runs");
    assert!(!t.held, "{t:?}");
    // Force: the same box 3 kg holds (30 N against 70 N of friction), 12 kg slips (118 N).
    let volume = 8.0 * BOX[0] * BOX[1] * BOX[2];
    for (kg, holds) in [(3.0, true), (12.0, false)] {
        let s = scene(&[boxed(2, 0.0, 0.0, BOX, kg / volume)]);
        let t = run_trial(
            &s,
            &plan(2, top_down(0.0, 0.0, 0.045), 0.078),
            &TrialConfig::default(),
        )
        .expect("the trial runs");
        assert_eq!(t.held, holds, "{kg} kg: {t:?}");
    }
}

#[test]
fn a_neighbour_in_the_way_is_touched_on_the_way_in() {
    if !mujoco() {
        return;
    }
    // A tall block 15 mm beside the box, where a finger comes down.
    let s = scene(&[
        boxed(2, 0.0, 0.0, BOX, 250.0),
        boxed(3, 0.0, 0.055, [0.02, 0.01, 0.05], 250.0),
    ]);
    let t = run_trial(
        &s,
        &plan(2, top_down(0.0, 0.0, 0.045), 0.078),
        &TrialConfig::default(),
    )
    .expect("the trial runs");
    assert_eq!(t.failure, Some(Failure::TouchedOtherOnApproach), "{t:?}");
    assert_eq!(t.neighbour, Some(3));
}

#[test]
fn the_trial_is_deterministic() {
    if !mujoco() {
        return;
    }
    let s = scene(&[boxed(2, 0.0, 0.0, BOX, 250.0), ball(3, 0.15, 0.1, 0.04)]);
    let p = plan(2, top_down(0.0, 0.004, 0.05), 0.075);
    let mut a = run_trial(&s, &p, &TrialConfig::default()).expect("the trial runs");
    let mut b = run_trial(&s, &p, &TrialConfig::default()).expect("the trial runs");
    a.wall_ms = 0.0;
    b.wall_ms = 0.0;
    assert_eq!(a, b);
}

#[test]
fn a_scene_file_that_is_not_one_is_refused() {
    let e =
        SceneLayout::parse(Path::new("x.xml"), "{\"not\": \"xml\"}".into()).expect_err("refused");
    assert!(e.to_string().contains("not a clipgrasp scene file"), "{e}");
    let e = SceneLayout::parse(
        Path::new("x.xml"),
        "<mujoco><worldbody><geom name=\"table\"/></worldbody></mujoco>".into(),
    )
    .expect_err("refused");
    assert!(e.to_string().contains("no object bodies"), "{e}");
}

#[test]
fn force_closure_on_the_true_surfaces_is_worked_out_by_hand() {
    if !mujoco() {
        return;
    }
    let s = scene(&[boxed(2, 0.0, 0.0, BOX, 250.0)]);
    let hand = HandParams::default();
    // Across the parallel faces: both normals on the closing line, 0 degrees.
    let c = force_closure(&s, &plan(2, top_down(0.0, 0.0, 0.045), 0.078), &hand)
        .expect("the trial runs");
    assert!(c.holds, "{c:?}");
    for a in c.normals_deg {
        assert!(a.expect("a contact") < 0.5, "{c:?}");
    }
    assert!((c.cone_deg - 26.565).abs() < 0.01);
    // Across the top edge (the pinch of the test above): one pad meets the top face, the other
    // the side face, both normals 45 degrees off the closing line, outside the cone.
    let tilt =
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI - FRAC_PI_4);
    let edge = Isometry3::from_parts(Translation3::new(0.0, 0.027, 0.057), tilt);
    let c = force_closure(&s, &plan(2, edge, 0.04), &hand).expect("the trial runs");
    assert!(!c.holds, "{c:?}");
    for a in c.normals_deg {
        assert!((a.expect("a contact") - 45.0).abs() < 1.0, "{c:?}");
    }
    // Beside the box: the pads meet nothing.
    let c = force_closure(&s, &plan(2, top_down(0.0, 0.15, 0.04), 0.07), &hand)
        .expect("the trial runs");
    assert_eq!(c.normals_deg, [None, None]);
    assert!(!c.holds);
}
