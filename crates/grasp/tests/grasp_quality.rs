//! Whole-arm collisions and grasp quality on hand-made scenes: a wall between the robot and
//! the target that the arm (not the hand) runs into, the antipodal score of a wedge against
//! its hand-computed value, and a pinch on a thin edge scored as one.

use clipgrasp_grasp::nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use clipgrasp_grasp::{
    contact_patch, deepen, plan_grasps, plan_grasps_widened, plan_pick, ArmModel, ArmSamples,
    Calibration, GraspConfig, GraspError, HandModel, PickConfig, PickPlan, SceneGeometry,
    TargetPoint,
};
use clipgrasp_grasp::{AnalyticScene, Plane, Shape};

/// A scene of `shapes` standing on a table at z = 0.
fn on_table(shapes: Vec<Shape>) -> AnalyticScene {
    AnalyticScene {
        shapes,
        table_z: Some(0.0),
        names: vec![],
    }
}

/// Robot base 0.45 m behind the table centre, facing +x, on the table top (z = 0).
fn calib() -> Calibration {
    Calibration {
        world_from_nerf: Default::default(),
        world_from_base: Isometry3::from_parts(
            Translation3::new(-0.45, 0.0, 0.0),
            UnitQuaternion::identity(),
        ),
    }
}

fn on(shape: &Shape, relevancy: f64) -> Vec<TargetPoint> {
    shape
        .surface_points(0.006)
        .into_iter()
        .map(|p| TargetPoint {
            position: p,
            relevancy,
        })
        .collect()
}

/// The arm's first contact (nominal radii) over the plan's grasp and its whole trajectory.
fn arm_hits(scene: &AnalyticScene, plan: &PickPlan) -> Option<String> {
    let arm = ArmSamples::new(&ArmModel {
        margin: 0.0,
        ..ArmModel::default()
    });
    let base = calib().world_from_base;
    let g = &plan.grasps[plan.chosen];
    std::iter::once(&g.ik.q)
        .chain(plan.motion.points.iter().map(|p| &p.positions))
        .find_map(|q| arm.contact(scene, q, &base, 0.0, None))
        .map(|c| format!("{} at {:?}", c.link, c.position))
}

fn no_arm() -> PickConfig {
    let mut cfg = PickConfig::default();
    cfg.grasp.arm.capsules.clear();
    cfg
}

/// A can on the table and a wall of `height` between it and the robot's base.
fn walled(height: f64, half_y: f64) -> (AnalyticScene, Shape) {
    let can = Shape::Cylinder {
        base: Point3::new(0.12, 0.0, 0.0),
        radius: 0.03,
        height: 0.10,
    };
    let wall = Shape::Box {
        center: Point3::new(-0.08, 0.0, 0.5 * height),
        half: Vector3::new(0.015, half_y, 0.5 * height),
        yaw: 0.0,
    };
    (
        AnalyticScene {
            shapes: vec![can, wall],
            table_z: Some(0.0),
            names: vec!["can".into(), "wall".into()],
        },
        can,
    )
}

#[test]
fn a_wall_the_arm_would_cross_is_avoided_or_reported() {
    let arm = ArmSamples::new(&ArmModel {
        margin: 0.0,
        ..ArmModel::default()
    });
    let base = calib().world_from_base;
    let hand = HandModel::default();
    // (wall height, half width across y, what must happen with the arm model)
    for (height, half_y, expect) in [
        // Below the arm: nothing changes, the pick goes through.
        (0.3, 0.25, "free"),
        // A post 6 cm wide: the straight arm crosses it, another branch or approach does not.
        (0.45, 0.03, "repaired"),
        // A wall 0.5 m wide: no arm configuration gets over it; the error says so.
        (0.45, 0.25, "reported"),
    ] {
        let (scene, can) = walled(height, half_y);
        let target = on(&can, 1.0);
        let blind =
            plan_grasps(&scene, &target, &base, &hand, &no_arm().grasp).expect("hand-only grasps");
        let crossing = blind
            .iter()
            .filter(|g| arm.contact(&scene, &g.ik.q, &base, 0.0, None).is_some())
            .count();
        let seen = plan_grasps(&scene, &target, &base, &hand, &GraspConfig::default());
        if let Ok(gs) = &seen {
            for g in gs {
                assert_eq!(arm.contact(&scene, &g.ik.q, &base, 0.0, None), None);
            }
        }
        match expect {
            "free" => {
                assert_eq!(crossing, 0, "wall {height}");
                let plan = plan_pick(&scene, &target, &calib(), &PickConfig::default())
                    .expect("pick over a low wall");
                assert_eq!(arm_hits(&scene, &plan), None);
            }
            "repaired" => {
                // Without the arm model every grasp crosses the post.
                assert_eq!(crossing, blind.len(), "post {height}");
                assert!(seen.as_ref().is_ok_and(|g| !g.is_empty()), "{seen:?}");
            }
            _ => {
                assert_eq!(crossing, blind.len());
                match &seen {
                    Err(GraspError::NoneFeasible { arm_colliding, .. }) => {
                        assert!(*arm_colliding > 0);
                        let msg = seen
                            .as_ref()
                            .err()
                            .map(|e| e.to_string())
                            .unwrap_or_default();
                        assert!(msg.contains("with the arm in collision"), "{msg}");
                    }
                    other => panic!("wall {height}: {other:?}"),
                }
            }
        }
    }
}

/// A prism on the table between the plane y = -0.02 (normal -y) and a plane tilted by `tilt`
/// about z through (0, 0.02) (normal (sin t, cos t, 0)), |x| <= 0.04, 0 <= z <= 0.08; exact
/// normals of the nearest face.
struct Wedge {
    tilt: f64,
}

impl Wedge {
    fn n2(&self) -> Vector3<f64> {
        Vector3::new(self.tilt.sin(), self.tilt.cos(), 0.0)
    }
    /// Signed distances to the faces (negative inside).
    fn faces(&self, p: &Point3<f64>) -> [(f64, Vector3<f64>); 6] {
        let d2 = self.n2().dot(&(p - Point3::new(0.0, 0.02, 0.0)));
        [
            (-0.02 - p.y, -Vector3::y()),
            (d2, self.n2()),
            (p.x - 0.04, Vector3::x()),
            (-0.04 - p.x, -Vector3::x()),
            (p.z - 0.08, Vector3::z()),
            (-p.z, -Vector3::z()),
        ]
    }
}

impl SceneGeometry for Wedge {
    fn occupied(&self, p: &Point3<f64>) -> bool {
        self.faces(p).iter().all(|(d, _)| *d <= 0.0)
    }
    fn surface_normal(&self, p: &Point3<f64>) -> Option<Vector3<f64>> {
        // The face nearest to p (largest signed distance inside, smallest outside).
        self.faces(p)
            .iter()
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, n)| *n)
    }
    fn table(&self) -> Option<Plane> {
        Some(Plane::table(-0.001))
    }
}

#[test]
fn antipodal_score_of_a_wedge_is_hand_computed() {
    let tilt = 10f64.to_radians();
    let wedge = Wedge { tilt };
    // Target: the flat face y = -0.02, away from its edges.
    let target: Vec<TargetPoint> = (0..5)
        .flat_map(|i| {
            (0..5).map(move |k| TargetPoint {
                position: Point3::new(-0.02 + 0.01 * i as f64, -0.02, 0.02 + 0.01 * k as f64),
                relevancy: 1.0,
            })
        })
        .collect();
    // Closing along the contact normal only (no tilted closing directions) first, on the
    // target as given (not widened onto the wedge's other faces).
    let cfg = GraspConfig {
        arm: ArmModel {
            capsules: vec![],
            ..ArmModel::default()
        },
        closing_tilts: 0,
        widen_radius: 0.0,
        ..GraspConfig::default()
    };
    let grasps = plan_grasps(
        &wedge,
        &target,
        &calib().world_from_base,
        &HandModel::default(),
        &cfg,
    )
    .expect("grasps on the wedge");
    // Closing along +y from the flat face: the far normal is tilted by 10 deg from the
    // closing axis, the near one is exactly on it: quality 1 - 10 deg / atan(0.5).
    let want = 1.0 - tilt / 0.5f64.atan();
    assert!((want - 0.6235).abs() < 1e-3, "{want}");
    for g in &grasps {
        assert!(
            (g.antipodal - want).abs() < 1e-9,
            "{} vs {want}",
            g.antipodal
        );
    }
    // A tilt beyond the friction cone (atan 0.5 = 26.6 deg) leaves no contact pair.
    let steep = Wedge {
        tilt: 30f64.to_radians(),
    };
    let r = plan_grasps(
        &steep,
        &target,
        &calib().world_from_base,
        &HandModel::default(),
        &cfg,
    );
    assert!(
        matches!(r, Err(GraspError::NoContactPairs { .. })),
        "{:?}",
        r.map(|g| g.len())
    );
    // With the closing directions tilted by half the cone (13.28 deg), the one tilted toward
    // the far normal in the wedge's plane grips it: the near contact is 13.28 deg off the
    // axis, the far one 30 - 13.28 = 16.72 deg, quality 1 - 16.72 / 26.57 = 0.3707. The
    // tilts out of that plane are 32.6 deg off the far normal, beyond the cone.
    let tilted = GraspConfig {
        closing_tilts: 4,
        ..cfg.clone()
    };
    let grasps = plan_grasps(
        &steep,
        &target,
        &calib().world_from_base,
        &HandModel::default(),
        &tilted,
    )
    .expect("grasps on the steep wedge with tilted closing directions");
    let cone = 0.5f64.atan();
    let want = 1.0 - (30f64.to_radians() - 0.5 * cone) / cone;
    assert!((want - 0.3707).abs() < 1e-3, "{want}");
    for g in &grasps {
        assert!(
            (g.antipodal - want).abs() < 1e-9,
            "{} vs {want}",
            g.antipodal
        );
    }
}

#[test]
fn a_pinch_on_a_thin_edge_scores_low() {
    let cfg = GraspConfig::default();
    // Pad 18 mm x 20 mm sampled 6 x 6: columns at x = +-1.5, +-4.5, +-7.5 mm.
    assert_eq!(cfg.pad, [0.018, 0.02]);
    // Closing along world y, approaching from above (TCP: x = -x, y = y, z = -z): the pad
    // spans world x (across the finger) and z (along it).
    let pose = |c: Point3<f64>| {
        let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
        Isometry3::from_parts(Translation3::from(c.coords), rot)
    };
    let block = on_table(vec![Shape::Box {
        center: Point3::new(0.0, 0.0, 0.05),
        half: Vector3::new(0.03, 0.02, 0.05),
        yaw: 0.0,
    }]);
    let c = Point3::new(0.0, 0.0, 0.05);
    let contacts = [Point3::new(0.0, -0.02, 0.05), Point3::new(0.0, 0.02, 0.05)];
    let full = contact_patch(&block, &pose(c), [&contacts[0], &contacts[1]], &cfg);
    assert_eq!(full, 1.0, "a face under the whole pad");
    // A fin 4 mm across (x) and 2 cm thick (y): two of the six pad columns lie on it.
    let fin = on_table(vec![Shape::Box {
        center: Point3::new(0.0, 0.0, 0.05),
        half: Vector3::new(0.002, 0.01, 0.05),
        yaw: 0.0,
    }]);
    let contacts = [Point3::new(0.0, -0.01, 0.05), Point3::new(0.0, 0.01, 0.05)];
    let thin = contact_patch(&fin, &pose(c), [&contacts[0], &contacts[1]], &cfg);
    assert!((thin - 12.0 / 36.0).abs() < 1e-12, "{thin}");
    // The TCP at the fin's top edge: half the pad's rows are above it, off the solid.
    let top = Point3::new(0.0, 0.0, 0.1);
    let contacts = [Point3::new(0.0, -0.01, 0.1), Point3::new(0.0, 0.01, 0.1)];
    let edge = contact_patch(&fin, &pose(top), [&contacts[0], &contacts[1]], &cfg);
    assert!((edge - 6.0 / 36.0).abs() < 1e-12, "{edge}");
    // Slid deeper (6 mm in steps of 2): the pad's rows lie 8.33, 5 and 1.67 mm either side
    // of the TCP, so 2 mm down puts four rows on the fin, 4 mm still four, 6 mm five: the
    // 6 mm pose wins with 2 x 5 of 36 samples. A face under the whole pad stays where it is.
    assert_eq!(cfg.max_deepen, 0.006);
    let (deeper, patch) = deepen(&fin, &pose(top), [&contacts[0], &contacts[1]], &cfg);
    assert!((patch - 10.0 / 36.0).abs() < 1e-12, "{patch}");
    assert!((deeper.translation.vector - Vector3::new(0.0, 0.0, 0.094)).norm() < 1e-12);
    let contacts_block = [Point3::new(0.0, -0.02, 0.05), Point3::new(0.0, 0.02, 0.05)];
    let (same, patch) = deepen(
        &block,
        &pose(c),
        [&contacts_block[0], &contacts_block[1]],
        &cfg,
    );
    assert_eq!((same, patch), (pose(c), 1.0));
    let off = GraspConfig {
        max_deepen: 0.0,
        ..cfg.clone()
    };
    let (same, patch) = deepen(&fin, &pose(top), [&contacts[0], &contacts[1]], &off);
    assert_eq!((same, patch), (pose(top), edge));

    // Ranking: a target region over a 6 mm rod and a block of the same relevancy; the
    // planner grasps the block (a pinch on the rod has two of six pad columns on it).
    let fin_shape = Shape::Box {
        center: Point3::new(0.0, -0.08, 0.05),
        half: Vector3::new(0.003, 0.003, 0.05),
        yaw: 0.0,
    };
    let block_shape = Shape::Box {
        center: Point3::new(0.0, 0.08, 0.05),
        half: Vector3::new(0.02, 0.02, 0.05),
        yaw: 0.0,
    };
    let both = on_table(vec![fin_shape, block_shape]);
    let mut target = on(&fin_shape, 1.0);
    target.extend(on(&block_shape, 1.0));
    let grasps = plan_grasps(
        &both,
        &target,
        &calib().world_from_base,
        &HandModel::default(),
        &cfg,
    )
    .expect("grasps");
    let best = &grasps[0];
    assert!(
        best.world_from_tcp.translation.y > 0.05,
        "best grasp at {} (patch {:.2}), not on the block",
        best.world_from_tcp.translation.vector,
        best.patch
    );
    assert!(best.patch > 0.9, "{}", best.patch);
}

/// A low bar lying on a reconstructed table slab (what a radiance field's occupancy holds),
/// seeded only on its top face (what a grounding seen from above gives): the jaw cannot close
/// through bar and table, so it closes across the bar, above the table.
#[test]
fn an_object_lying_on_the_table_is_grasped_across() {
    let bar = Shape::Box {
        center: Point3::new(0.1, 0.0, 0.0175),
        half: Vector3::new(0.09, 0.02, 0.0175),
        yaw: 0.0,
    };
    let slab = Shape::Box {
        center: Point3::new(0.0, 0.0, -0.01),
        half: Vector3::new(0.5, 0.5, 0.01),
        yaw: 0.0,
    };
    let scene = on_table(vec![bar, slab]);
    let top: Vec<TargetPoint> = on(&bar, 1.0)
        .into_iter()
        .filter(|t| t.position.z > 0.034)
        .collect();
    assert!(top.len() > 20, "{} top points", top.len());
    let cfg = GraspConfig::default();
    let grasps = plan_grasps(
        &scene,
        &top,
        &calib().world_from_base,
        &HandModel::default(),
        &cfg,
    )
    .expect("a grasp across the bar");
    let best = &grasps[0];
    let closing = best.world_from_tcp.rotation * Vector3::y();
    assert!(closing.z.abs() < 0.1, "closing axis {closing}");
    assert!((best.width - 0.04).abs() < 0.004, "width {}", best.width);
    let z = best.world_from_tcp.translation.z;
    assert!((0.01..0.035).contains(&z), "TCP height {z}");
    for c in &best.contacts {
        assert!(c.z > cfg.table_clearance, "contact {c} at the table");
    }
}

/// A block taller than the hand opens, seeded only on a patch at the middle of its top face
/// (a grounding seen from above): no pair closes through it from the top, nor on the patch's
/// own surroundings; widened by 5 cm, the target reaches the sides and the jaw closes across.
#[test]
fn a_target_without_grasps_is_widened_to_its_surroundings() {
    let block = Shape::Box {
        center: Point3::new(0.1, 0.0, 0.06),
        half: Vector3::new(0.03, 0.03, 0.06),
        yaw: 0.0,
    };
    let scene = on_table(vec![block]);
    let patch: Vec<TargetPoint> = on(&block, 1.0)
        .into_iter()
        .filter(|t| {
            t.position.z > 0.119
                && (t.position.xy() - Point3::new(0.1, 0.0, 0.0).xy()).norm() < 0.008
        })
        .collect();
    assert!(!patch.is_empty());
    let base = calib().world_from_base;
    let hand = HandModel::default();
    let off = GraspConfig {
        widen_radius: 0.0,
        ..GraspConfig::default()
    };
    let err = plan_grasps_widened(&scene, &patch, &base, &hand, &off).map(|(g, w)| (g.len(), w));
    assert!(
        matches!(err, Err(GraspError::NoContactPairs { .. })),
        "{err:?}"
    );
    let (grasps, widened) =
        plan_grasps_widened(&scene, &patch, &base, &hand, &GraspConfig::default())
            .expect("a grasp across the block once widened");
    assert!(widened);
    let best = &grasps[0];
    let closing = best.world_from_tcp.rotation * Vector3::y();
    assert!(closing.z.abs() < 0.2, "closing axis {closing}");
    assert!((best.width - 0.06).abs() < 0.006, "width {}", best.width);
    // Within the 5 cm of the patch: the contacts lie in the block's top 4 cm.
    for c in &best.contacts {
        assert!(c.z > 0.075, "contact {c} farther than the widening reaches");
    }
    // A target that has grasps of its own is not widened.
    let top: Vec<TargetPoint> = on(&block, 1.0);
    let (_, widened) = plan_grasps_widened(&scene, &top, &base, &hand, &GraspConfig::default())
        .expect("grasps on the whole block");
    assert!(!widened);
}

/// A plate lying flat 13 mm above the table (a toy airplane's wing: 5 cm chord, 6 mm thick),
/// seeded on its top face: closing through it would put a finger under it, against the
/// table; the jaw closes across its chord instead, holding its edges.
#[test]
fn a_plate_above_the_table_is_held_by_its_edges() {
    let wing = Shape::Box {
        center: Point3::new(0.1, 0.0, 0.016),
        half: Vector3::new(0.025, 0.09, 0.003),
        yaw: 0.0,
    };
    let scene = on_table(vec![wing]);
    let top: Vec<TargetPoint> = on(&wing, 1.0)
        .into_iter()
        .filter(|t| t.position.z > 0.0185)
        .collect();
    assert!(top.len() > 20, "{} top points", top.len());
    let grasps = plan_grasps(
        &scene,
        &top,
        &calib().world_from_base,
        &HandModel::default(),
        &GraspConfig::default(),
    )
    .expect("a grasp across the plate");
    let best = &grasps[0];
    let closing = best.world_from_tcp.rotation * Vector3::y();
    assert!(closing.z.abs() < 0.2, "closing axis {closing}");
    assert!((best.width - 0.05).abs() < 0.004, "width {}", best.width);
}
