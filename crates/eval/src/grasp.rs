//! The grasp stage measured against the ground truth of a generated scene (`clipgrasp-synth`),
//! beside the grounding evaluation ([`crate::evaluate`]):
//!
//! - [`score_plan`]: the chosen grasp of a plan against the target's true box, the hand's
//!   opening, the other objects' shapes (one per part, as [`analytic_scene`] has them) and the table, and the joints (forward kinematics with
//!   `scene.json`'s own `world_from_base`): [`GraspCheck`], with every failure spelled out.
//! - [`analytic_scene`]: the scene's ground truth as analytic geometry (each part's oriented
//!   box as a box, round parts as upright cylinders), for planning without a field.
//! - [`occupancy_agreement`]: a radiance field's σ1 occupancy against the true surfaces of the
//!   test views, for choosing occupancy thresholds.
//!
//! Coordinates are the scene's world frame; a generated scene's run has `world_from_nerf` =
//! identity, so they are also the run's frame.

use std::path::Path;

use clipgrasp_field::RadianceField;
use clipgrasp_synth::{read_view, Obb, ObjectGt, SceneGt};
use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use clipgrasp_grasp::panda::{self, EndFrame};
use clipgrasp_grasp::{
    hand_collides, AnalyticScene, ArmModel, ArmSamples, FieldGeometryConfig, FieldScene, HandModel,
    HandSamples, OccupancyMode, PickPlanFile, SceneGeometry, Shape, Similarity, MAX_OPENING,
};

use crate::error::EvalError;

/// The chosen grasp of a plan checked against the ground truth (`clipgrasp grasp-gt score`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspCheck {
    pub object: u16,
    pub part: Option<String>,
    /// "green cup", or "the handle of the green cup".
    pub name: String,
    /// Every check passed.
    pub ok: bool,
    /// The TCP lies inside the target's box.
    pub inside: bool,
    pub centre_world: [f64; 3],
    /// Chord of the target's box along the closing axis through the TCP.
    pub box_chord_along_closing_m: f64,
    /// A box target whose chord is wider than the hand: no real grasp closes there.
    pub box_too_wide: bool,
    /// `ok` and not `box_too_wide`.
    pub ok_strict: bool,
    pub centre_offset_from_box_centre_m: f64,
    pub width_m: f64,
    pub width_ok: bool,
    /// Other objects the hand model hits ("orange cup (3)").
    pub collides_with: Vec<String>,
    /// Objects (or "the table") the arm's capsules hit anywhere along the trajectory, with the
    /// link ("orange cup (3) by the forearm (link 4-5)"); the target counts until the hand
    /// closes on it.
    #[serde(default)]
    pub arm_collides_with: Vec<String>,
    pub lowest_hand_z: f64,
    pub table_clear: bool,
    pub reachable: bool,
    pub ik_position_error_m: f64,
    pub ik_orientation_error_deg: f64,
    /// Two-contact force closure on the true surfaces at the pads' centres (with MuJoCo:
    /// [`crate::add_force_closure`]); reported, not among the checks of `ok`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force_closure: Option<clipgrasp_physics::ForceClosure>,
    /// What failed, one phrase each.
    pub failures: Vec<String>,
}

fn p3(v: clipgrasp_core::glam::Vec3) -> Point3<f64> {
    Point3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// Rotation about +z of an object box; an error when the box is tilted.
fn yaw_of(b: &Obb) -> Result<f64, EvalError> {
    if b.axes[2].z < 0.999 {
        return Err(EvalError::Invalid(format!(
            "box axes {:?} are not upright",
            b.axes
        )));
    }
    Ok((b.axes[0].y as f64).atan2(b.axes[0].x as f64))
}

/// A box shape from an oriented box.
fn box_shape(b: &Obb) -> Result<Shape, EvalError> {
    Ok(Shape::Box {
        center: p3(b.center),
        half: Vector3::new(
            b.half_extents.x as f64,
            b.half_extents.y as f64,
            b.half_extents.z as f64,
        ),
        yaw: yaw_of(b)?,
    })
}

/// Parts that are round about their vertical axis.
const ROUND: [&str; 8] = [
    "mug.body",
    "cup.body",
    "bottle.body",
    "bottle.neck",
    "bottle.cap",
    "can.body",
    "bowl.body",
    "ball.body",
];

/// The analytic scene of a generated scene: one shape per part, named after its object.
pub fn analytic_scene(gt: &SceneGt) -> Result<AnalyticScene, EvalError> {
    let mut shapes = Vec::new();
    let mut names = Vec::new();
    for o in &gt.objects {
        for s in object_shapes(o)? {
            shapes.push(s);
            names.push(format!("{} {}", o.colour, o.noun));
        }
    }
    Ok(AnalyticScene {
        shapes,
        table_z: Some(gt.table_height as f64),
        names,
    })
}

/// One shape per part of `o`: an upright cylinder for the round parts, the part's box otherwise.
fn object_shapes(o: &ObjectGt) -> Result<Vec<Shape>, EvalError> {
    o.parts
        .iter()
        .map(|p| {
            let b = &p.obb;
            let key = format!("{}.{}", o.class, p.name);
            if ROUND.contains(&key.as_str()) {
                yaw_of(b)?;
                let h = b.half_extents;
                Ok(Shape::Cylinder {
                    base: p3(b.center) - Vector3::new(0.0, 0.0, h.z as f64),
                    radius: h.x.min(h.y) as f64,
                    height: 2.0 * h.z as f64,
                })
            } else {
                box_shape(b)
            }
        })
        .collect()
}

/// Scores the chosen grasp of `plan` against the ground truth of `object` (or its `part`):
/// centre inside the target box, width within the hand, no collision of the `hand` model with
/// the other objects' part shapes (cylinders for round parts, boxes otherwise) or the table, no collision of the `arm` model (nominal radii) with
/// any object's part shapes or the table along the trajectory, joints reaching the pose.
pub fn score_plan(
    gt: &SceneGt,
    object: &ObjectGt,
    part: Option<&str>,
    plan: &PickPlanFile,
    hand: &HandModel,
    arm: &ArmModel,
) -> Result<GraspCheck, EvalError> {
    let target = object.target(part)?;
    let obb = target.obb;
    let g = plan.chosen_grasp().ok_or_else(|| {
        EvalError::Invalid(format!(
            "the plan's `chosen` {} is not an index of its {} grasps",
            plan.chosen,
            plan.grasps.len()
        ))
    })?;
    let world_from_tcp = g.world.isometry();
    let (width, opening, q) = (g.width_m, g.opening_m, g.q);
    let c = world_from_tcp.translation.vector;
    let inside = obb.contains(
        clipgrasp_core::glam::Vec3::new(c.x as f32, c.y as f32, c.z as f32),
        0.0,
    );
    let width_ok = width <= MAX_OPENING + 1e-9 && opening <= MAX_OPENING + 1e-9;
    // The hand model against each other object's shapes (one per part, as `analytic_scene`)
    // and the table top.
    let samples = HandSamples::new(hand, 0.0);
    let mut collides_with = Vec::new();
    for other in gt.objects.iter().filter(|x| x.id != object.id) {
        let s = AnalyticScene {
            shapes: object_shapes(other)?,
            table_z: None,
            names: Vec::new(),
        };
        if hand_collides(&s, &samples, opening, &world_from_tcp, 0.0, None) {
            collides_with.push(format!("{} {} ({})", other.colour, other.noun, other.id));
        }
    }
    let mut lowest = f64::INFINITY;
    samples.for_each(opening, |p| {
        lowest = lowest.min((world_from_tcp * p).z);
        false
    });
    let table_clear = lowest >= gt.table_height as f64;
    // Reachability: the joints are within limits and reach the pose, mapped to the base by
    // the scene's own world_from_base.
    let base = Similarity::from_rows(&gt.world_from_base.map(|r| r.map(|v| v as f64)))
        .map_err(|e| EvalError::Invalid(format!("scene.json world_from_base {e}")))?;
    let world_from_base: Isometry3<f64> = base
        .to_isometry()
        .ok_or_else(|| EvalError::Invalid("scene.json world_from_base is not rigid".into()))?;
    let want = world_from_base.inverse() * world_from_tcp;
    let got = panda::fk(&q, EndFrame::Tcp);
    let pos_err = (got.translation.vector - want.translation.vector).norm();
    let ang_err = got.rotation.angle_to(&want.rotation).to_degrees();
    let reachable = panda::within_limits(&q, 1e-6) && pos_err < 1e-3 && ang_err < 1.0;
    let arm_collides_with = arm_contacts(gt, object, plan, arm, &world_from_base)?;
    let mut failures = Vec::new();
    if !inside {
        failures.push("centre outside the target box".to_string());
    }
    if !width_ok {
        failures.push(format!("width {width:.3} / opening {opening:.3} > 0.08"));
    }
    if !collides_with.is_empty() {
        failures.push(format!("hand hits {}", collides_with.join(", ")));
    }
    if !arm_collides_with.is_empty() {
        failures.push(format!("arm hits {}", arm_collides_with.join(", ")));
    }
    if !table_clear {
        failures.push(format!(
            "hand {:.1} mm below the table",
            (gt.table_height as f64 - lowest) * 1e3
        ));
    }
    if !reachable {
        failures.push(format!(
            "joints do not reach the pose ({:.1} mm, {ang_err:.2} deg)",
            pos_err * 1e3
        ));
    }
    let chord = box_chord(&obb, &world_from_tcp);
    let box_too_wide = object.class == "box" && part.is_none() && chord > MAX_OPENING + 0.005;
    let d = c - p3(obb.center).coords;
    let ok = failures.is_empty();
    Ok(GraspCheck {
        object: object.id,
        part: part.map(str::to_string),
        name: target.name,
        ok,
        inside,
        centre_world: [c.x, c.y, c.z],
        box_chord_along_closing_m: chord,
        box_too_wide,
        ok_strict: ok && !box_too_wide,
        centre_offset_from_box_centre_m: d.norm(),
        width_m: width,
        width_ok,
        collides_with,
        arm_collides_with,
        lowest_hand_z: lowest,
        table_clear,
        reachable,
        ik_position_error_m: pos_err,
        ik_orientation_error_deg: ang_err,
        force_closure: None,
        failures,
    })
}

/// What the arm model hits along the plan's trajectory (its points, plus the grasp's joint
/// solution): each object's box (the target's only before the hand closes, i.e. before the
/// `close` waypoint) and the table top; one entry per object and link.
fn arm_contacts(
    gt: &SceneGt,
    target: &ObjectGt,
    plan: &PickPlanFile,
    arm: &ArmModel,
    world_from_base: &Isometry3<f64>,
) -> Result<Vec<String>, EvalError> {
    // The real arm: nominal radii, without the planner's safety margin.
    let samples = ArmSamples::new(&ArmModel {
        margin: 0.0,
        ..arm.clone()
    });
    let t_close = plan
        .waypoints
        .iter()
        .find(|w| w.name == "grasp")
        .map_or(f64::INFINITY, |w| w.time);
    let mut configs: Vec<(f64, panda::Joints)> = plan
        .trajectory
        .points
        .iter()
        .map(|p| (p.time_from_start, p.positions))
        .collect();
    configs.push((t_close, plan.joint_solution));
    let mut out: Vec<String> = Vec::new();
    let mut add = |s: String| {
        if !out.contains(&s) {
            out.push(s);
        }
    };
    let table = AnalyticScene {
        shapes: Vec::new(),
        table_z: Some(gt.table_height as f64),
        names: Vec::new(),
    };
    for o in &gt.objects {
        let s = AnalyticScene {
            shapes: object_shapes(o)?,
            table_z: None,
            names: Vec::new(),
        };
        let until = if o.id == target.id {
            t_close
        } else {
            f64::INFINITY
        };
        if let Some(c) = configs
            .par_iter()
            .filter(|(t, _)| *t <= until)
            .find_map_first(|(_, q)| samples.contact(&s, q, world_from_base, 0.0, None))
        {
            add(format!(
                "{} {} ({}) by the {}",
                o.colour, o.noun, o.id, c.link
            ));
        }
    }
    if let Some(c) = configs
        .par_iter()
        .find_map_first(|(_, q)| samples.contact(&table, q, world_from_base, 0.0, None))
    {
        add(format!("the table by the {}", c.link));
    }
    Ok(out)
}

/// Chord of `obb` along the closing axis (TCP y) through the TCP: for a box (whose oriented
/// box is exact) wider than the hand, no real grasp closes there.
fn box_chord(obb: &Obb, world_from_tcp: &Isometry3<f64>) -> f64 {
    let c = world_from_tcp.translation.vector;
    let closing = world_from_tcp.rotation * Vector3::y();
    let (mut t_lo, mut t_hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        let ax = Vector3::new(
            obb.axes[k].x as f64,
            obb.axes[k].y as f64,
            obb.axes[k].z as f64,
        );
        let along = closing.dot(&ax);
        let off = (c - p3(obb.center).coords).dot(&ax);
        let half = obb.half_extents[k] as f64;
        if along.abs() > 1e-9 {
            // |off + t * along| <= half.
            let (a, b) = ((-half - off) / along, (half - off) / along);
            t_lo = t_lo.max(a.min(b));
            t_hi = t_hi.min(a.max(b));
        } else if off.abs() > half {
            t_hi = t_lo;
        }
    }
    (t_hi - t_lo).max(0.0)
}

/// Depth agreement of a set of rays (see [`occupancy_agreement`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthAgreement {
    pub rays: usize,
    /// First occupied point within 1 cm of the true surface.
    pub ok: f64,
    /// More than 1 cm in front of it (haze, floaters).
    pub early: f64,
    /// More than 1 cm behind it, or never (holes).
    pub late: f64,
    pub median_error_m: Option<f32>,
    pub median_abs_error_m: Option<f32>,
}

/// One threshold of [`occupancy_agreement`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OccupancyRow {
    pub mode: OccupancyMode,
    pub threshold: f32,
    pub fill_interiors: bool,
    pub all: DepthAgreement,
    pub objects: DepthAgreement,
    pub table: DepthAgreement,
    /// Sample points in the cores (inner 60 %) of boxes, cans and balls, which are solid.
    pub core_points: usize,
    /// Their solid fraction.
    pub core_solid: Option<f64>,
    pub table_field_z: Option<f64>,
    pub filled_points: usize,
    pub removed_points: usize,
    pub march_s: f64,
    pub build_ms: f64,
}

/// Compares the σ1 occupancy of `field` with the ground truth, for each of `thresholds` of
/// `mode` (the rest of the settings from `base`): along each ground-truth pixel ray of the
/// test views (every `pixel_stride`-th pixel), the first occupied point (1 mm march) against
/// the true surface; and the solid fraction of the cores of boxes, cans and balls.
pub fn occupancy_agreement(
    scene_dir: &Path,
    gt: &SceneGt,
    field: &RadianceField,
    base: &FieldGeometryConfig,
    mode: OccupancyMode,
    thresholds: &[f32],
    pixel_stride: u32,
) -> Result<Vec<OccupancyRow>, EvalError> {
    if pixel_stride == 0 {
        return Err(EvalError::Invalid(
            "the pixel stride must be at least 1".into(),
        ));
    }
    // (origin, dir, t of the true surface, on the table), world frame = run frame.
    let mut rays = Vec::new();
    for (idx, v) in gt.views.iter().enumerate() {
        if v.split != "test" {
            continue;
        }
        let view = read_view(scene_dir, gt, idx)?;
        let fwd = -view.camera.world_from_camera.z_axis.truncate().normalize();
        for y in (0..view.height()).step_by(pixel_stride as usize) {
            for x in (0..view.width()).step_by(pixel_stride as usize) {
                let pix = (y * view.width() + x) as usize;
                let d = view.depth[pix];
                if d > 0.0 {
                    let r = view.camera.pixel_ray(x, y);
                    rays.push((r.origin, r.dir, d / r.dir.dot(fwd), view.instance[pix] == 1));
                }
            }
        }
    }
    let cores: Vec<Point3<f64>> = gt
        .objects
        .iter()
        .filter(|o| matches!(o.class.as_str(), "box" | "can" | "ball"))
        .flat_map(|o| {
            let b = o.obb;
            let n = 6;
            let f = move |t: usize| (t as f32 + 0.5) / n as f32 * 1.2 - 0.6;
            (0..n * n * n).map(move |ijk| {
                let (i, j, k) = (ijk / (n * n), (ijk / n) % n, ijk % n);
                p3(b.center
                    + b.axes[0] * b.half_extents.x * f(i)
                    + b.axes[1] * b.half_extents.y * f(j)
                    + b.axes[2] * b.half_extents.z * f(k))
            })
        })
        .collect();
    let mut out = Vec::new();
    for &threshold in thresholds {
        let mut cfg = FieldGeometryConfig {
            occupancy: mode,
            ..base.clone()
        };
        match mode {
            OccupancyMode::Visibility => cfg.visibility_threshold = threshold,
            OccupancyMode::Density => cfg.alpha_threshold = threshold,
        }
        let scene = FieldScene::new(
            field,
            Similarity::identity(),
            Some(gt.table_height as f64),
            &cfg,
        )?;
        let t0 = std::time::Instant::now();
        let errs: Vec<Option<f32>> = rays
            .par_iter()
            .map(|&(o, d, t_gt, _)| {
                let mut t = (t_gt - 0.3).max(0.0);
                while t < t_gt + 0.05 {
                    if scene.occupied(&p3(o + d * t)) {
                        return Some(t - t_gt);
                    }
                    t += 0.001;
                }
                None
            })
            .collect();
        let march_s = t0.elapsed().as_secs_f64();
        let group = |want_table: Option<bool>| {
            let sel: Vec<Option<f32>> = errs
                .iter()
                .zip(&rays)
                .filter(|(_, r)| want_table.is_none_or(|t| r.3 == t))
                .map(|(e, _)| *e)
                .collect();
            let n = sel.len().max(1) as f64;
            let early = sel.iter().filter(|e| e.is_some_and(|e| e < -0.01)).count() as f64 / n;
            let late = sel.iter().filter(|e| e.is_none_or(|e| e > 0.01)).count() as f64 / n;
            let mut ok: Vec<f32> = sel
                .iter()
                .flatten()
                .copied()
                .filter(|e| e.abs() <= 0.01)
                .collect();
            ok.sort_by(f32::total_cmp);
            let mut abs: Vec<f32> = ok.iter().map(|e| e.abs()).collect();
            abs.sort_by(f32::total_cmp);
            DepthAgreement {
                rays: sel.len(),
                ok: 1.0 - early - late,
                early,
                late,
                median_error_m: ok.get(ok.len() / 2).copied(),
                median_abs_error_m: abs.get(abs.len() / 2).copied(),
            }
        };
        let core_solid = cores.iter().filter(|p| scene.occupied(p)).count();
        let st = scene.stats();
        out.push(OccupancyRow {
            mode,
            threshold,
            fill_interiors: cfg.fill_interiors,
            all: group(None),
            objects: group(Some(false)),
            table: group(Some(true)),
            core_points: cores.len(),
            core_solid: (!cores.is_empty()).then(|| core_solid as f64 / cores.len() as f64),
            table_field_z: st.table_field.map(|t| t.z),
            filled_points: st.filled_points,
            removed_points: st.removed_points,
            march_s,
            build_ms: st.build_ms,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn upright(center: [f32; 3], half: [f32; 3], yaw: f32) -> Obb {
        use clipgrasp_core::glam::Vec3;
        let (s, c) = yaw.sin_cos();
        Obb {
            center: Vec3::from_array(center),
            axes: [Vec3::new(c, s, 0.0), Vec3::new(-s, c, 0.0), Vec3::Z],
            half_extents: Vec3::from_array(half),
        }
    }

    /// A 0.1 m cube closed across its x axis has a 0.1 m chord; closed along a diagonal in
    /// the xy plane, 0.1 * sqrt(2); a TCP outside the box, none.
    #[test]
    fn box_chord_is_hand_computed() {
        let b = upright([0.0, 0.0, 0.05], [0.05, 0.05, 0.05], 0.0);
        // TCP y axis along world x: rotate -90 deg about z.
        let across = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.05),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_2),
        );
        assert!((box_chord(&b, &across) - 0.1).abs() < 1e-6);
        let diag = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.05),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_4),
        );
        assert!((box_chord(&b, &diag) - 0.1 * 2f64.sqrt()).abs() < 1e-6);
        let outside = Isometry3::from_parts(Translation3::new(0.0, 0.2, 0.05), across.rotation);
        assert_eq!(box_chord(&b, &outside), 0.0);
        // Yaw of an upright box, and a tilted one refused.
        assert!((yaw_of(&upright([0.0; 3], [0.1; 3], 0.3)).expect("upright") - 0.3).abs() < 1e-6);
        let mut tilted = b;
        tilted.axes[2] = clipgrasp_core::glam::Vec3::new(0.0, 0.1, 0.99).normalize();
        assert!(yaw_of(&tilted).is_err());
    }
}
