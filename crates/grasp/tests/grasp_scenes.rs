//! Grasp planning and motion on analytic table-top scenes with known geometry.
//!
//! Success of a query, as in the issue: the best grasp's centre lies inside the target's box,
//! its width is at most 0.08 m, the hand model is free of the other objects and the table,
//! and the Panda reaches it (checked here by forward kinematics of the returned joints).

use clipgrasp_grasp::nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use clipgrasp_grasp::panda::{self, EndFrame, DQ_MAX, Q_READY};
use clipgrasp_grasp::{
    plan_grasps, Grasp, GraspConfig, GraspError, HandModel, TargetPoint, MAX_OPENING,
};
use clipgrasp_grasp::{plan_motion, MotionConfig};
use clipgrasp_grasp::{AnalyticScene, Shape};

/// Robot base 0.45 m behind the table centre, facing +x, on the table top (z = 0).
fn world_from_base() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(-0.45, 0.0, 0.0),
        UnitQuaternion::identity(),
    )
}

fn targets_of(shape: &Shape, others: &[Shape]) -> Vec<TargetPoint> {
    // The grounded region: the target's visible surface at high relevancy, with a little
    // leakage onto the neighbours at low relevancy (as a thresholded relevancy map gives).
    let mut t: Vec<TargetPoint> = shape
        .surface_points(0.008)
        .into_iter()
        .enumerate()
        .map(|(i, p)| TargetPoint {
            position: p,
            relevancy: 0.8 + 0.2 * ((i * 37 % 11) as f64 / 10.0),
        })
        .collect();
    for o in others {
        t.extend(o.surface_points(0.03).into_iter().map(|p| TargetPoint {
            position: p,
            relevancy: 0.1,
        }));
    }
    t
}

fn inside(shape: &Shape, p: &Point3<f64>) -> bool {
    let (lo, hi) = shape.aabb();
    (0..3).all(|k| p[k] >= lo[k] - 1e-9 && p[k] <= hi[k] + 1e-9)
}

/// Independent check of a grasp against the scene: hand samples vs every shape and the table,
/// and FK of the joints against the pose.
fn verify(g: &Grasp, scene: &AnalyticScene, target: &Shape) -> Result<(), String> {
    if !inside(target, &Point3::from(g.world_from_tcp.translation.vector)) {
        return Err(format!(
            "centre {} outside the target box",
            g.world_from_tcp.translation.vector
        ));
    }
    if g.width > MAX_OPENING || g.opening > MAX_OPENING {
        return Err(format!("width {} opening {}", g.width, g.opening));
    }
    for p in HandModel::default().sample_points(g.opening, 0.0) {
        let w = g.world_from_tcp * p;
        if w.z < 0.0 {
            return Err(format!("hand below the table at {w}"));
        }
        if let Some(s) = scene.shapes.iter().find(|s| s.contains(&w)) {
            return Err(format!("hand inside {s:?} at {w}"));
        }
    }
    if !panda::within_limits(&g.ik.q, 0.0) {
        return Err("joint limits".into());
    }
    let reached = world_from_base() * panda::fk(&g.ik.q, EndFrame::Tcp);
    let dp = (reached.translation.vector - g.world_from_tcp.translation.vector).norm();
    let dr = reached
        .rotation
        .angle_to(&g.world_from_tcp.rotation)
        .to_degrees();
    if dp > 1e-3 || dr > 0.5 {
        return Err(format!("IK pose off by {dp} m {dr} deg"));
    }
    Ok(())
}

#[test]
fn box_next_to_a_cylinder() {
    let target = Shape::Box {
        center: Point3::new(0.0, 0.0, 0.06),
        half: Vector3::new(0.025, 0.03, 0.06),
        yaw: 0.3,
    };
    let neighbour = Shape::Cylinder {
        base: Point3::new(0.0, 0.1, 0.0),
        radius: 0.04,
        height: 0.15,
    };
    let scene = AnalyticScene {
        shapes: vec![target, neighbour],
        table_z: Some(0.0),
        names: Vec::new(),
    };
    let grasps = plan_grasps(
        &scene,
        &targets_of(&target, &[neighbour]),
        &world_from_base(),
        &HandModel::default(),
        &GraspConfig::default(),
    )
    .expect("a grasp exists");
    assert!(!grasps.is_empty() && grasps.len() <= 5);
    for w in grasps.windows(2) {
        assert!(w[0].score >= w[1].score, "sorted best first");
    }
    verify(&grasps[0], &scene, &target).expect("best grasp valid");
    // The box is 0.05 x 0.06 in plan and 0.12 tall: the jaw closes across the plan.
    let g = &grasps[0];
    assert!(g.width >= 0.045 && g.width <= 0.065, "width {}", g.width);
    let closing = g.world_from_tcp.rotation * Vector3::y();
    assert!(
        closing.z.abs() < 0.2,
        "closing axis {closing} should be horizontal"
    );
}

#[test]
fn too_wide_object_has_no_grasp() {
    let target = Shape::Box {
        center: Point3::new(0.0, 0.0, 0.075),
        half: Vector3::new(0.075, 0.075, 0.075),
        yaw: 0.0,
    };
    let scene = AnalyticScene {
        shapes: vec![target],
        table_z: Some(0.0),
        names: Vec::new(),
    };
    let r = plan_grasps(
        &scene,
        &targets_of(&target, &[]),
        &world_from_base(),
        &HandModel::default(),
        &GraspConfig::default(),
    );
    assert!(matches!(r, Err(GraspError::NoContactPairs { .. })), "{r:?}");
    let r = plan_grasps(
        &scene,
        &[],
        &world_from_base(),
        &HandModel::default(),
        &GraspConfig::default(),
    );
    assert!(matches!(r, Err(GraspError::NoTargetPoints)), "{r:?}");
}

#[test]
fn out_of_reach_object_is_reported() {
    // 1.6 m from the base: beyond the Panda's 0.855 m reach.
    let target = Shape::Cylinder {
        base: Point3::new(1.2, 0.0, 0.0),
        radius: 0.025,
        height: 0.1,
    };
    let scene = AnalyticScene {
        shapes: vec![target],
        table_z: Some(0.0),
        names: Vec::new(),
    };
    let r = plan_grasps(
        &scene,
        &targets_of(&target, &[]),
        &world_from_base(),
        &HandModel::default(),
        &GraspConfig::default(),
    );
    match r {
        Err(GraspError::NoneFeasible { unreachable, .. }) => assert!(unreachable > 0),
        other => panic!("expected unreachable, got {other:?}"),
    }
}

struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f()
    }
}

/// 2 to 4 graspable-size boxes and cylinders, at least `gap` apart (bounding boxes in plan).
fn random_scene(rng: &mut Rng, gap: f64) -> AnalyticScene {
    let n = 2 + (rng.f() * 3.0) as usize;
    let mut shapes: Vec<Shape> = Vec::new();
    let mut tries = 0;
    while shapes.len() < n && tries < 200 {
        tries += 1;
        let c = Point3::new(rng.range(-0.15, 0.2), rng.range(-0.25, 0.25), 0.0);
        let s = if rng.f() < 0.5 {
            let half = Vector3::new(
                rng.range(0.015, 0.035),
                rng.range(0.015, 0.06),
                rng.range(0.03, 0.08),
            );
            Shape::Box {
                center: Point3::new(c.x, c.y, half.z),
                half,
                yaw: rng.range(-1.5, 1.5),
            }
        } else {
            Shape::Cylinder {
                base: c,
                radius: rng.range(0.015, 0.035),
                height: rng.range(0.05, 0.18),
            }
        };
        let (lo, hi) = s.aabb();
        let clash = shapes.iter().any(|o| {
            let (olo, ohi) = o.aabb();
            (0..2).all(|k| lo[k] < ohi[k] + gap && olo[k] < hi[k] + gap)
        });
        if !clash {
            shapes.push(s);
        }
    }
    AnalyticScene {
        shapes,
        table_z: Some(0.0),
        names: Vec::new(),
    }
}

#[test]
fn random_table_top_scenes_success_rate() {
    // 4 cm apart (12 scenes), then cluttered: 2 cm apart (25 scenes), other seeds.
    for (seed, gap, scenes) in [(31337, 0.04, 12), (4242, 0.02, 25)] {
        success_rate(seed, gap, scenes);
    }
}

fn success_rate(seed: u64, gap: f64, scenes: usize) {
    let mut rng = Rng(seed);
    let (mut queries, mut ok) = (0, 0);
    let mut failures = Vec::new();
    for _ in 0..scenes {
        let scene = random_scene(&mut rng, gap);
        for (i, target) in scene.shapes.iter().enumerate() {
            let others: Vec<Shape> = scene
                .shapes
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, s)| *s)
                .collect();
            queries += 1;
            let r = plan_grasps(
                &scene,
                &targets_of(target, &others),
                &world_from_base(),
                &HandModel::default(),
                &GraspConfig::default(),
            );
            match r
                .map_err(|e| e.to_string())
                .and_then(|g| verify(&g[0], &scene, target))
            {
                Ok(()) => ok += 1,
                Err(e) => failures.push(format!("{target:?}: {e}")),
            }
        }
    }
    let rate = ok as f64 / queries as f64;
    eprintln!(
        "grasp success, gap {gap} m: {ok}/{queries} ({:.1} %)",
        100.0 * rate
    );
    for f in &failures {
        eprintln!("  failed: {f}");
    }
    assert!(rate >= 0.8, "{ok}/{queries}");
}

#[test]
fn motion_respects_limits_and_geometry() {
    let target = Shape::Cylinder {
        base: Point3::new(0.05, -0.05, 0.0),
        radius: 0.03,
        height: 0.12,
    };
    let neighbour = Shape::Box {
        center: Point3::new(0.05, 0.08, 0.05),
        half: Vector3::new(0.03, 0.03, 0.05),
        yaw: 0.0,
    };
    let scene = AnalyticScene {
        shapes: vec![target, neighbour],
        table_z: Some(0.0),
        names: Vec::new(),
    };
    let cfg = GraspConfig::default();
    let grasps = plan_grasps(
        &scene,
        &targets_of(&target, &[neighbour]),
        &world_from_base(),
        &HandModel::default(),
        &cfg,
    )
    .expect("grasp");
    let g = &grasps[0];
    let mcfg = MotionConfig::default();
    let m = plan_motion(
        &scene,
        g,
        &world_from_base(),
        &Q_READY,
        &target.aabb(),
        &HandModel::default(),
        &cfg,
        &mcfg,
    )
    .expect("motion");
    let names: Vec<&str> = m.waypoints.iter().map(|w| w.name.as_str()).collect();
    assert_eq!(names, ["start", "pregrasp", "grasp", "close", "lift"]);
    let wp = |n: &str| m.waypoints.iter().find(|w| w.name == n).expect("waypoint");
    // Pre-grasp 0.10 m back along the approach; lift 0.10 m up (base z = world z here).
    let grasp_pose = wp("grasp").base_from_tcp;
    assert!((grasp_pose.translation.vector - g.base_from_tcp.translation.vector).norm() < 1e-3);
    let approach = grasp_pose.rotation * Vector3::z();
    let back = wp("pregrasp").base_from_tcp.translation.vector - grasp_pose.translation.vector;
    assert!(
        (back + approach * 0.10).norm() < 1e-3,
        "pregrasp offset {back}"
    );
    let up = wp("lift").base_from_tcp.translation.vector - grasp_pose.translation.vector;
    assert!(
        (up - Vector3::new(0.0, 0.0, 0.10)).norm() < 1e-3,
        "lift offset {up}"
    );
    assert!((wp("close").gripper - g.width).abs() < 1e-12);
    // Timing: monotone, starts and ends at rest, velocities within limits, also by finite
    // differences of the positions.
    let pts = &m.points;
    assert!(pts.len() > 10);
    assert!(pts[0].velocities.iter().all(|v| v.abs() < 1e-9));
    assert!(pts[pts.len() - 1].velocities.iter().all(|v| v.abs() < 1e-9));
    for w in pts.windows(2) {
        let dt = w[1].time_from_start - w[0].time_from_start;
        assert!(dt > 0.0);
        for i in 0..7 {
            assert!(w[1].velocities[i].abs() <= DQ_MAX[i] * mcfg.velocity_scale * 1.0001);
            assert!(((w[1].positions[i] - w[0].positions[i]) / dt).abs() <= DQ_MAX[i] * 1.0001);
        }
    }
    assert!(m.peak_velocity_fraction <= mcfg.velocity_scale + 1e-6);
    // A small obstacle where the hand waits before the approach: the planner says so.
    let pre = world_from_base() * wp("pregrasp").base_from_tcp;
    let p = pre.translation.vector;
    let blocker = Shape::Box {
        center: Point3::new(p.x, p.y, p.z),
        half: Vector3::new(0.005, 0.005, 0.005),
        yaw: 0.0,
    };
    assert!(!target.contains(&Point3::from(p)));
    let blocked = AnalyticScene {
        shapes: vec![target, neighbour, blocker],
        table_z: Some(0.0),
        names: Vec::new(),
    };
    let r = plan_motion(
        &blocked,
        g,
        &world_from_base(),
        &Q_READY,
        &target.aabb(),
        &HandModel::default(),
        &cfg,
        &mcfg,
    );
    assert!(matches!(r, Err(GraspError::Collision { .. })), "{r:?}");
    eprintln!(
        "blocked motion: {}",
        r.err().map(|e| e.to_string()).unwrap_or_default()
    );
    eprintln!(
        "motion: {} points, {:.2} s, peak velocity {:.2} of the limits, approach {approach}",
        pts.len(),
        pts[pts.len() - 1].time_from_start,
        m.peak_velocity_fraction
    );
}
