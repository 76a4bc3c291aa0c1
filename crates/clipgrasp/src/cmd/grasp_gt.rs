//! `clipgrasp grasp-gt`: ground-truth helpers for measuring the grasp stage on generated
//! scenes (`clipgrasp synth`), used by `bench/grasp_rgb.sh` and the CLI tests.
//!
//! - `grounding`: a `grounding.json` whose points are an object's (or part's) true surface:
//!   the depth pixels of that instance (and part) in a few views, back-projected to the world.
//!   It stands in for the feature-field grounding, so the grasp stage is measured alone.
//! - `geometry`: the analytic scene geometry of the ground truth (each part's oriented box as a
//!   box, or as an upright cylinder for round parts), for the `--scene-geometry` path.
//! - `score`: checks the chosen grasp of a `grasp.json` against the ground truth: its centre
//!   inside the target's box, width within the Franka Hand's 0.08 m, the hand model free of the
//!   other objects' boxes and above the table, and the joint solution reaching the pose
//!   (forward kinematics with `scene.json`'s own `world_from_base`, joint limits).
//!
//! Coordinates are the scene's world frame; a generated scene's run has `world_from_nerf` =
//! identity, so they are also the run's frame.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use clipgrasp_grasp::grasp::{hand_collides, HandSamples, MAX_OPENING};
use clipgrasp_grasp::nalgebra::{
    Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3,
};
use clipgrasp_grasp::panda::{self, EndFrame};
use clipgrasp_grasp::scene::{AnalyticScene, Shape};
use clipgrasp_synth::{read_scene, read_view, Obb, ObjectGt, SceneGt};
use serde_json::{json, Value};

use super::grasp::{load_config, write_atomic};

/// `clipgrasp grasp-gt ...`
#[derive(Subcommand, Debug)]
pub enum GraspGtCommand {
    /// Ground-truth grounding of one object (or part): back-projected depth pixels.
    Grounding(GtGroundingArgs),
    /// Analytic geometry (boxes / cylinders per part) of a generated scene.
    Geometry(GtGeometryArgs),
    /// Score the chosen grasp of a grasp.json against the ground truth (one JSON line).
    Score(GtScoreArgs),
    /// Compare a run's σ1 occupancy with the ground truth for several thresholds (JSON lines).
    Occupancy(GtOccupancyArgs),
}

/// `clipgrasp grasp-gt occupancy`
#[derive(Args, Debug)]
pub struct GtOccupancyArgs {
    /// Generated scene folder.
    #[arg(long)]
    scene: PathBuf,
    /// Radiance-field run trained on it.
    #[arg(long)]
    run: PathBuf,
    /// Occupancy mode: `visibility` (thresholds on the transmittance from the outside) or
    /// `density` (thresholds on σ1's opacity per voxel).
    #[arg(long, default_value = "visibility")]
    mode: String,
    /// Thresholds to compare.
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.3,0.5,0.7,0.9")]
    thresholds: Vec<f32>,
    /// Use every n-th pixel of the test views.
    #[arg(long, default_value_t = 4)]
    pixel_stride: u32,
    /// PickConfig whose `field` settings are used (the threshold is replaced).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `clipgrasp grasp-gt grounding`
#[derive(Args, Debug)]
pub struct GtGroundingArgs {
    /// Generated scene folder (with scene.json and the depth / instance / part maps).
    #[arg(long)]
    scene: PathBuf,
    /// Object id (`objects[].id` of scene.json: 2, 3, ...).
    #[arg(long)]
    object: u16,
    /// Restrict to this part of the object ("handle").
    #[arg(long)]
    part: Option<String>,
    /// Number of views used, spread evenly over all views.
    #[arg(long, default_value_t = 8)]
    views: usize,
    /// Use every n-th pixel in x and y.
    #[arg(long, default_value_t = 2)]
    pixel_stride: u32,
    /// At most this many points (evenly subsampled).
    #[arg(long, default_value_t = 4000)]
    max_points: usize,
    /// Output grounding.json (atomic).
    #[arg(long)]
    out: PathBuf,
}

/// `clipgrasp grasp-gt geometry`
#[derive(Args, Debug)]
pub struct GtGeometryArgs {
    /// Generated scene folder.
    #[arg(long)]
    scene: PathBuf,
    /// Output geometry JSON (atomic).
    #[arg(long)]
    out: PathBuf,
}

/// `clipgrasp grasp-gt score`
#[derive(Args, Debug)]
pub struct GtScoreArgs {
    /// Generated scene folder.
    #[arg(long)]
    scene: PathBuf,
    /// Target object id.
    #[arg(long)]
    object: u16,
    /// Target part name (its box replaces the object's for the inside check).
    #[arg(long)]
    part: Option<String>,
    /// The grasp.json of `clipgrasp grasp`.
    #[arg(long)]
    grasp: PathBuf,
    /// The PickConfig the grasp was planned with (its hand model is checked).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// Run `clipgrasp grasp-gt`.
pub fn run(cmd: GraspGtCommand) -> Result<()> {
    match cmd {
        GraspGtCommand::Grounding(a) => grounding(a),
        GraspGtCommand::Geometry(a) => geometry(a),
        GraspGtCommand::Score(a) => score(a),
        GraspGtCommand::Occupancy(a) => occupancy(a),
    }
}

fn object<'a>(gt: &'a SceneGt, id: u16, scene: &Path) -> Result<&'a ObjectGt> {
    gt.object(id).with_context(|| {
        let ids: Vec<String> = gt.objects.iter().map(|o| o.id.to_string()).collect();
        format!(
            "{}: no object {id} (objects: {})",
            scene.display(),
            ids.join(", ")
        )
    })
}

/// The target's box and part id (`None` for the whole object).
fn target_box(o: &ObjectGt, part: Option<&str>) -> Result<(Obb, Option<u16>, String)> {
    let name = format!("{} {}", o.colour, o.noun);
    match part {
        None => Ok((o.obb, None, name)),
        Some(p) => {
            let found = o.parts.iter().find(|q| q.name == p).with_context(|| {
                let names: Vec<&str> = o.parts.iter().map(|q| q.name.as_str()).collect();
                format!(
                    "object {} ({name}) has no part {p:?} (parts: {})",
                    o.id,
                    names.join(", ")
                )
            })?;
            Ok((found.obb, Some(found.id), format!("the {p} of the {name}")))
        }
    }
}

fn obb_json(b: &Obb) -> Value {
    json!({
        "center": [b.center.x, b.center.y, b.center.z],
        "axes": b.axes.iter().map(|a| [a.x, a.y, a.z]).collect::<Vec<_>>(),
        "half_extents": [b.half_extents.x, b.half_extents.y, b.half_extents.z],
    })
}

fn grounding(a: GtGroundingArgs) -> Result<()> {
    if a.views == 0 || a.pixel_stride == 0 || a.max_points == 0 {
        bail!("--views, --pixel-stride and --max-points must be at least 1");
    }
    let gt = read_scene(&a.scene)?;
    let o = object(&gt, a.object, &a.scene)?;
    let (obb, part_id, name) = target_box(o, a.part.as_deref())?;
    let n = gt.views.len();
    if n == 0 {
        bail!("{}: scene.json lists no views", a.scene.display());
    }
    let k = a.views.min(n);
    let mut pts: Vec<[f32; 3]> = Vec::new();
    for i in 0..k {
        let idx = i * n / k;
        let v = read_view(&a.scene, &gt, idx)?;
        for y in (0..v.height()).step_by(a.pixel_stride as usize) {
            for x in (0..v.width()).step_by(a.pixel_stride as usize) {
                let pix = (y * v.width() + x) as usize;
                if v.instance[pix] != o.id || part_id.is_some_and(|p| v.part[pix] != p) {
                    continue;
                }
                if let Some(p) = v.back_project(x, y) {
                    pts.push(p.to_array());
                }
            }
        }
    }
    if pts.is_empty() {
        bail!(
            "{}: {name} is not seen in any of the {k} views used",
            a.scene.display()
        );
    }
    let seen = pts.len();
    if pts.len() > a.max_points {
        let step = pts.len() as f64 / a.max_points as f64;
        pts = (0..a.max_points)
            .map(|i| pts[((i as f64 * step) as usize).min(seen - 1)])
            .collect();
    }
    let c = pts.iter().fold([0.0f64; 3], |acc, p| {
        [
            acc[0] + p[0] as f64,
            acc[1] + p[1] as f64,
            acc[2] + p[2] as f64,
        ]
    });
    let m = pts.len() as f64;
    let out = json!({
        "query": name, "minus": null, "score": "ground-truth", "opacity": "none", "frame": "world",
        "clusters": [{"centroid": [c[0] / m, c[1] / m, c[2] / m], "score": 1.0, "points": pts.len(),
                      "obb": obb_json(&obb)}],
        "points": pts.iter().map(|p| [p[0], p[1], p[2], 1.0]).collect::<Vec<_>>(),
        "ground_truth": {"object": o.id, "part": a.part, "views": k, "pixels_seen": seen},
        "timing_ms": {"text": 0.0, "ground": 0.0},
    });
    write_atomic(&a.out, &serde_json::to_string(&out)?)?;
    eprintln!(
        "{name}: {} points ({seen} pixels in {k} views) -> {}",
        pts.len(),
        a.out.display()
    );
    Ok(())
}

/// Rotation about +z of an object box; an error when the box is tilted.
fn yaw_of(b: &Obb) -> Result<f64> {
    if b.axes[2].z < 0.999 {
        bail!("box axes {:?} are not upright", b.axes);
    }
    Ok((b.axes[0].y as f64).atan2(b.axes[0].x as f64))
}

fn p3(v: clipgrasp_core::glam::Vec3) -> Point3<f64> {
    Point3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// A box shape from an oriented box.
fn box_shape(b: &Obb) -> Result<Shape> {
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
pub fn analytic_scene(gt: &SceneGt) -> Result<AnalyticScene> {
    let mut shapes = Vec::new();
    let mut names = Vec::new();
    for o in &gt.objects {
        for p in &o.parts {
            let b = &p.obb;
            let key = format!("{}.{}", o.class, p.name);
            let s = if ROUND.contains(&key.as_str()) {
                yaw_of(b)?;
                let h = b.half_extents;
                Shape::Cylinder {
                    base: p3(b.center) - Vector3::new(0.0, 0.0, h.z as f64),
                    radius: h.x.min(h.y) as f64,
                    height: 2.0 * h.z as f64,
                }
            } else {
                box_shape(b)?
            };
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

fn geometry(a: GtGeometryArgs) -> Result<()> {
    let gt = read_scene(&a.scene)?;
    let scene = analytic_scene(&gt).with_context(|| format!("{}", a.scene.display()))?;
    write_atomic(&a.out, &serde_json::to_string_pretty(&scene)?)?;
    eprintln!(
        "{} shapes of {} objects -> {}",
        scene.shapes.len(),
        gt.objects.len(),
        a.out.display()
    );
    Ok(())
}

fn num(v: &Value, what: &str) -> Result<f64> {
    v.as_f64()
        .with_context(|| format!("grasp.json: {what} is not a number"))
}

fn vec_of<const N: usize>(v: &Value, what: &str) -> Result<[f64; N]> {
    let a = v
        .as_array()
        .filter(|a| a.len() == N)
        .with_context(|| format!("grasp.json: {what} is not an array of {N} numbers"))?;
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = num(x, what)?;
    }
    Ok(out)
}

fn pose_of(v: &Value, what: &str) -> Result<Isometry3<f64>> {
    let t = vec_of::<3>(&v["position"], what)?;
    let q = vec_of::<4>(&v["quaternion_xyzw"], what)?;
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
    ))
}

fn score(a: GtScoreArgs) -> Result<()> {
    let gt = read_scene(&a.scene)?;
    let o = object(&gt, a.object, &a.scene)?;
    let text = std::fs::read_to_string(&a.grasp)
        .with_context(|| format!("cannot read {}", a.grasp.display()))?;
    let plan: Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not JSON", a.grasp.display()))?;
    let cfg = load_config(a.config.as_deref())?;
    println!("{}", score_plan(&gt, o, a.part.as_deref(), &plan, &cfg)?);
    Ok(())
}

/// Scores the chosen grasp of a `grasp.json` against the ground truth: centre inside the
/// target (object or part) box, width within the hand, no collision of the hand model with the
/// other objects' boxes or the table, joints reaching the pose. JSON with `ok` and `failures`.
pub fn score_plan(
    gt: &SceneGt,
    o: &ObjectGt,
    part: Option<&str>,
    plan: &Value,
    cfg: &clipgrasp_grasp::pick::PickConfig,
) -> Result<Value> {
    let (obb, _, name) = target_box(o, part)?;
    let chosen = plan["chosen"].as_u64().context("grasp.json: no `chosen`")? as usize;
    let g = plan["grasps"]
        .get(chosen)
        .context("grasp.json: `chosen` is not an index of `grasps`")?;
    let world_from_tcp = pose_of(&g["world"], "grasps[chosen].world")?;
    let width = num(&g["width_m"], "width_m")?;
    let opening = num(&g["opening_m"], "opening_m")?;
    let q = vec_of::<7>(&g["q"], "q")?;
    let c = world_from_tcp.translation.vector;
    let inside = obb.contains(
        clipgrasp_core::glam::Vec3::new(c.x as f32, c.y as f32, c.z as f32),
        0.0,
    );
    let width_ok = width <= MAX_OPENING + 1e-9 && opening <= MAX_OPENING + 1e-9;
    // The hand model against each other object's box and the table top.
    let hand = HandSamples::new(&cfg.hand, 0.0);
    let mut collides_with = Vec::new();
    for other in gt.objects.iter().filter(|x| x.id != o.id) {
        let s = AnalyticScene {
            shapes: vec![box_shape(&other.obb)?],
            table_z: None,
            names: Vec::new(),
        };
        if hand_collides(&s, &hand, opening, &world_from_tcp, 0.0, None) {
            collides_with.push(format!("{} {} ({})", other.colour, other.noun, other.id));
        }
    }
    let mut lowest = f64::INFINITY;
    hand.for_each(opening, |p| {
        lowest = lowest.min((world_from_tcp * p).z);
        false
    });
    let table_clear = lowest >= gt.table_height as f64;
    // Reachability: the joints are within limits and reach the pose, mapped to the base by
    // the scene's own world_from_base.
    let base = clipgrasp_grasp::frames::Similarity::from_rows(
        &gt.world_from_base.map(|r| r.map(|v| v as f64)),
    )
    .map_err(|e| anyhow::anyhow!("scene.json world_from_base {e}"))?;
    let world_from_base = base
        .to_isometry()
        .context("scene.json world_from_base is not rigid")?;
    let want = world_from_base.inverse() * world_from_tcp;
    let got = panda::fk(&q, EndFrame::Tcp);
    let pos_err = (got.translation.vector - want.translation.vector).norm();
    let ang_err = got.rotation.angle_to(&want.rotation).to_degrees();
    let reachable = panda::within_limits(&q, 1e-6) && pos_err < 1e-3 && ang_err < 1.0;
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
    // Chord of the target's box along the closing axis (TCP y) through the centre: for a box
    // (whose oriented box is exact) wider than the hand, no real grasp closes there.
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
    let chord = (t_hi - t_lo).max(0.0);
    let box_too_wide = o.class == "box" && part.is_none() && chord > MAX_OPENING + 0.005;
    let d = c - Vector3::new(
        obb.center.x as f64,
        obb.center.y as f64,
        obb.center.z as f64,
    );
    Ok(json!({
            "object": o.id, "part": part, "name": name, "ok": failures.is_empty(),
            "inside": inside, "centre_world": [c.x, c.y, c.z],
            "box_chord_along_closing_m": chord, "box_too_wide": box_too_wide,
            "ok_strict": failures.is_empty() && !box_too_wide,
            "centre_offset_from_box_centre_m": d.norm(),
            "width_m": width, "width_ok": width_ok,
            "collides_with": collides_with, "lowest_hand_z": lowest, "table_clear": table_clear,
            "reachable": reachable, "ik_position_error_m": pos_err, "ik_orientation_error_deg": ang_err,
            "failures": failures,
    }))
}

/// Depth agreement: along each ground-truth pixel ray of the test views, the first occupied
/// point (1 mm march) against the true surface: `early` more than 1 cm in front of it (haze,
/// floaters), `late` more than 1 cm behind it or never (holes), otherwise `ok`; and the solid
/// fraction of the core (inner 60 % of the box) of boxes, cans and balls, which are solid.
fn occupancy(a: GtOccupancyArgs) -> Result<()> {
    use clipgrasp_grasp::field_scene::FieldScene;
    use clipgrasp_grasp::scene::SceneGeometry;
    use rayon::prelude::*;
    if a.pixel_stride == 0 {
        bail!("--pixel-stride must be at least 1");
    }
    let gt = read_scene(&a.scene)?;
    let loaded = clipgrasp_field::run::open_rgb(&a.run)?;
    let base = load_config(a.config.as_deref())?.field;
    // (origin, dir, t of the true surface), world frame = run frame for generated scenes.
    let mut rays = Vec::new();
    for (idx, v) in gt.views.iter().enumerate() {
        if v.split != "test" {
            continue;
        }
        let view = read_view(&a.scene, &gt, idx)?;
        let fwd = -view.camera.world_from_camera.z_axis.truncate().normalize();
        for y in (0..view.height()).step_by(a.pixel_stride as usize) {
            for x in (0..view.width()).step_by(a.pixel_stride as usize) {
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
            let mut pts = Vec::new();
            for i in 0..n {
                for j in 0..n {
                    for k in 0..n {
                        let f = |t: usize| (t as f32 + 0.5) / n as f32 * 1.2 - 0.6;
                        let p = b.center
                            + b.axes[0] * b.half_extents.x * f(i)
                            + b.axes[1] * b.half_extents.y * f(j)
                            + b.axes[2] * b.half_extents.z * f(k);
                        pts.push(p3(p));
                    }
                }
            }
            pts
        })
        .collect();
    use clipgrasp_grasp::field_scene::OccupancyMode;
    let mode = match a.mode.as_str() {
        "visibility" => OccupancyMode::Visibility,
        "density" => OccupancyMode::Density,
        m => bail!("--mode {m:?}: expected visibility or density"),
    };
    for &threshold in &a.thresholds {
        let mut cfg = clipgrasp_grasp::field_scene::FieldGeometryConfig {
            occupancy: mode,
            ..base.clone()
        };
        match mode {
            OccupancyMode::Visibility => cfg.visibility_threshold = threshold,
            OccupancyMode::Density => cfg.alpha_threshold = threshold,
        }
        let scene = FieldScene::new(
            &loaded.field,
            clipgrasp_grasp::frames::Similarity::identity(),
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
        let calls_s = t0.elapsed().as_secs_f64();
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
            json!({"rays": sel.len(), "ok": 1.0 - early - late, "early": early, "late": late,
                   "median_error_m": ok.get(ok.len() / 2), "median_abs_error_m": abs.get(abs.len() / 2)})
        };
        let core_solid = cores.iter().filter(|p| scene.occupied(p)).count();
        println!(
            "{}",
            json!({
                "mode": a.mode, "threshold": threshold, "fill_interiors": cfg.fill_interiors,
                "all": group(None), "objects": group(Some(false)), "table": group(Some(true)),
                "core_points": cores.len(),
                "core_solid": if cores.is_empty() { None } else { Some(core_solid as f64 / cores.len() as f64) },
                "table_field_z": scene.stats().table_field.map(|t| t.z),
                "filled_points": scene.stats().filled_points,
                "removed_points": scene.stats().removed_points,
                "march_s": calls_s, "build_ms": scene.stats().build_ms,
            })
        );
    }
    Ok(())
}
