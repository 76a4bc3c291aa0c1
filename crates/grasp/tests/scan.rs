//! Scan planning: every view looks at the target from `radius`, the views go around it, the
//! trajectory keeps to the velocity limits and above the table, unreachable targets fail.

use std::time::Instant;

use clipgrasp_grasp::nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use clipgrasp_grasp::panda::{Joints, DOF, DQ_MAX};
use clipgrasp_grasp::{
    plan_scan, AnalyticScene, ArmModel, ArmSamples, GraspError, HandEye, ScanConfig, ScanPlanFile,
};

/// A wrist camera 5 cm off the flange axis, looking along the flange's +z (camera -Z).
fn hand_eye() -> HandEye {
    HandEye::new(Isometry3::from_parts(
        Translation3::new(0.05, 0.0, 0.03),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    ))
}

fn check_views(plan: &ScanPlanFile, he: &HandEye, target_base: &Point3<f64>, radius: f64) {
    for v in &plan.views {
        let cam = he.base_from_camera(&v.joints);
        let p = Point3::from(cam.translation.vector);
        let look = cam.rotation * -Vector3::z();
        let err = look.angle(&(target_base - p)).to_degrees();
        let dist = (target_base - p).norm();
        assert!(err < 1.0, "view {}: looks {err} deg off", v.index);
        assert!(
            (dist - radius).abs() < 1e-3,
            "view {}: at {dist} m",
            v.index
        );
        let m = cam.to_homogeneous();
        for r in 0..4 {
            for c in 0..4 {
                assert!((m[(r, c)] - v.base_from_camera[r][c]).abs() < 1e-9);
            }
        }
    }
}

/// 360 deg minus the largest gap between the views' azimuths around the target.
fn azimuth_spread(plan: &ScanPlanFile, he: &HandEye, target_base: &Point3<f64>) -> f64 {
    let mut az: Vec<f64> = plan
        .views
        .iter()
        .map(|v| {
            let p = he.base_from_camera(&v.joints).translation.vector - target_base.coords;
            p.y.atan2(p.x).to_degrees().rem_euclid(360.0)
        })
        .collect();
    az.sort_by(f64::total_cmp);
    let mut gap = 360.0 - az[az.len() - 1] + az[0];
    for w in az.windows(2) {
        gap = f64::max(gap, w[1] - w[0]);
    }
    360.0 - gap
}

fn check_trajectory(plan: &ScanPlanFile, table_z: f64, world_from_base: &Isometry3<f64>) {
    let pts = &plan.trajectory.points;
    assert!(pts.len() > 2);
    assert_eq!(plan.trajectory.joint_names[0], "panda_joint1");
    for w in pts.windows(2) {
        let dt = w[1].time_from_start - w[0].time_from_start;
        assert!(dt > 0.0);
        for i in 0..DOF {
            let v = (w[1].positions[i] - w[0].positions[i]).abs() / dt;
            assert!(v <= DQ_MAX[i] * (1.0 + 1e-9), "joint {i}: {v} rad/s");
            assert!(w[0].velocities[i].abs() <= DQ_MAX[i]);
        }
    }
    // Every view is on the trajectory at its time.
    for v in &plan.views {
        let p = pts
            .iter()
            .find(|p| (p.time_from_start - v.time_from_start).abs() < 1e-9)
            .expect("a point at the view's time");
        let d = (0..DOF)
            .map(|i| (p.positions[i] - v.joints[i]).abs())
            .fold(0.0, f64::max);
        assert!(d < 1e-9, "view {}: {d}", v.index);
    }
    // The arm (no margin) stays above the table at every point and between points.
    let arm = ArmSamples::new(&ArmModel {
        margin: 0.0,
        ..ArmModel::default()
    });
    let table = AnalyticScene {
        names: vec![],
        shapes: vec![],
        table_z: Some(table_z),
    };
    for w in pts.windows(2) {
        for s in 0..4 {
            let t = s as f64 / 4.0;
            let q: Joints = std::array::from_fn(|i| {
                w[0].positions[i] + t * (w[1].positions[i] - w[0].positions[i])
            });
            let c = arm.contact(&table, &q, world_from_base, 0.0, None);
            assert!(c.is_none(), "at {} s: {c:?}", w[0].time_from_start);
        }
    }
}

#[test]
fn scan_of_a_reachable_target_goes_around_it() {
    let he = hand_eye();
    let target = Point3::new(0.5, 0.0, 0.1);
    let cfg = ScanConfig {
        views: 12,
        radius: 0.3,
        ..ScanConfig::default()
    };
    let t0 = Instant::now();
    let plan = plan_scan(&target, &he, None, &cfg).expect("plan");
    let spread = azimuth_spread(&plan, &he, &target);
    eprintln!(
        "planned {} views in {:.1} s: {:?}, azimuth spread {spread:.0} deg, trajectory {:.1} s, note {:?}",
        plan.views_planned,
        t0.elapsed().as_secs_f64(),
        plan.counts,
        plan.trajectory.duration_s,
        plan.note
    );
    assert_eq!(plan.frame, "base");
    assert!(plan.views_planned >= 6, "{:?}", plan.counts);
    assert_eq!(plan.complete, plan.views_planned == 12);
    assert_eq!(plan.note.is_some(), !plan.complete);
    let c = plan.counts;
    assert_eq!(c.candidates, c.unreachable + c.colliding + c.reachable);
    assert_eq!(c.planned, c.selected - c.unconnected);
    check_views(&plan, &he, &target, 0.3);
    assert!(spread > 180.0, "azimuth spread {spread} deg");
    for v in &plan.views {
        assert!((20.0 - 1e-9..=75.0 + 1e-9).contains(&v.elevation_deg));
    }
    check_trajectory(&plan, 0.0, &Isometry3::identity());
    // The file round trip.
    let text = serde_json::to_string(&plan).expect("json");
    let back: ScanPlanFile = serde_json::from_str(&text).expect("parse");
    assert_eq!(back.views, plan.views);
    assert_eq!(back.trajectory, plan.trajectory);
}

#[test]
fn scan_in_the_world_frame_with_a_calibration() {
    let he = hand_eye();
    // The base at world (-0.1, -0.5, 0), turned 90 deg about z: base (0.5, 0, 0.1) is world
    // (-0.1, 0, 0.1).
    let world_from_base = Isometry3::from_parts(
        Translation3::new(-0.1, -0.5, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    );
    let target_world = Point3::new(-0.1, 0.0, 0.1);
    let target_base = world_from_base.inverse() * target_world;
    assert!((target_base - Point3::new(0.5, 0.0, 0.1)).norm() < 1e-12);
    let cfg = ScanConfig {
        views: 6,
        radius: 0.3,
        table_z: Some(0.0),
        ..ScanConfig::default()
    };
    let plan = plan_scan(&target_world, &he, Some(&world_from_base), &cfg).expect("plan");
    assert_eq!(plan.frame, "world");
    assert!(plan.views_planned >= 3, "{:?}", plan.counts);
    check_views(&plan, &he, &target_base, 0.3);
    for v in &plan.views {
        let w = v.world_from_camera.expect("world pose");
        let cam = world_from_base * he.base_from_camera(&v.joints);
        assert!((w[0][3] - cam.translation.x).abs() < 1e-9);
        // Roll 0: the camera's +Y has the largest world-up component possible.
        if v.roll_offset_deg == 0.0 {
            let y = cam.rotation * Vector3::y();
            let look = cam.rotation * -Vector3::z();
            assert!((y.z - (1.0 - look.z * look.z).sqrt()).abs() < 1e-3, "{y}");
        }
    }
    check_trajectory(&plan, 0.0, &world_from_base);
}

#[test]
fn out_of_reach_and_bad_settings_are_typed_errors() {
    let he = hand_eye();
    let cfg = ScanConfig {
        views: 8,
        radius: 0.3,
        ..ScanConfig::default()
    };
    let e = plan_scan(&Point3::new(2.0, 0.0, 0.0), &he, None, &cfg).expect_err("far");
    assert!(matches!(e, GraspError::ScanOutOfReach { .. }), "{e:?}");
    assert!(e.to_string().contains("out of reach"), "{e}");
    // Within the bound but not reachable at these elevations: no view at all.
    let e = plan_scan(&Point3::new(0.0, 0.0, 1.5), &he, None, &cfg).expect_err("above");
    assert!(
        matches!(
            e,
            GraspError::NoScanView { .. } | GraspError::ScanOutOfReach { .. }
        ),
        "{e:?}"
    );
    for bad in [
        ScanConfig {
            radius: -0.1,
            ..cfg.clone()
        },
        ScanConfig {
            views: 0,
            ..cfg.clone()
        },
        ScanConfig {
            min_elevation_deg: 80.0,
            max_elevation_deg: 20.0,
            ..cfg.clone()
        },
        ScanConfig {
            max_elevation_deg: 90.0,
            ..cfg.clone()
        },
    ] {
        let e = plan_scan(&Point3::new(0.5, 0.0, 0.1), &he, None, &bad).expect_err("bad");
        assert!(matches!(e, GraspError::BadScanConfig { .. }), "{e:?}");
    }
}

#[test]
fn fewer_views_than_asked_is_reported_not_an_error() {
    let he = hand_eye();
    // A target near the edge of the workspace: only the views from the robot's side reach,
    // fewer than 30 of the 36 candidates.
    let cfg = ScanConfig {
        views: 30,
        candidates: 36,
        radius: 0.3,
        ..ScanConfig::default()
    };
    let target = Point3::new(0.75, 0.0, 0.1);
    let plan = plan_scan(&target, &he, None, &cfg).expect("some views");
    eprintln!("edge target: {:?}, note {:?}", plan.counts, plan.note);
    assert!(!plan.complete && plan.views_planned < 30 && plan.views_planned > 0);
    let note = plan.note.as_deref().expect("note");
    assert!(
        note.starts_with(&format!("only {} of 30 views", plan.views_planned)),
        "{note}"
    );
    check_views(&plan, &he, &target, 0.3);
    check_trajectory(&plan, 0.0, &Isometry3::identity());
}

#[test]
fn views_that_put_the_hand_on_the_table_count_as_colliding() {
    let he = hand_eye();
    // A target on the table seen from close and low: the fingers, 0.13 m ahead of the camera,
    // reach below z = 0 at most candidates.
    let cfg = ScanConfig {
        views: 8,
        radius: 0.12,
        min_elevation_deg: 5.0,
        max_elevation_deg: 20.0,
        ..ScanConfig::default()
    };
    let target = Point3::new(0.5, 0.0, 0.0);
    let counts = match plan_scan(&target, &he, None, &cfg) {
        Ok(plan) => {
            check_views(&plan, &he, &target, 0.12);
            check_trajectory(&plan, 0.0, &Isometry3::identity());
            plan.counts
        }
        Err(GraspError::NoScanView { colliding, .. }) => {
            assert!(colliding > 0);
            return;
        }
        Err(e) => panic!("{e}"),
    };
    eprintln!("low views: {counts:?}");
    assert!(counts.colliding > 0, "{counts:?}");
}
