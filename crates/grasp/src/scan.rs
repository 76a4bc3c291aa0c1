//! Scan planning for open-world capture: `N` reachable Franka Panda poses whose wrist camera
//! (through the hand-eye transform [`crate::HandEye`]) looks at a target point from many
//! directions, joined into one joint trajectory.
//!
//! 1. **Candidates.** View directions on the upper hemisphere cap around the target, between
//!    two elevations (default 20-75 deg above the horizontal), spread by a Fibonacci spiral
//!    (equal area: uniform in `sin(elevation)`, the azimuth advancing by the golden angle
//!    `pi (3 - sqrt 5)` per point). The camera sits at `radius` from the target along the
//!    direction, its -Z axis (OpenGL convention) through the target, rolled so that its +Y
//!    axis is as close to world up as possible.
//! 2. **Reachability.** For each candidate and roll offset about the viewing axis (smallest
//!    first), `base_from_flange = base_from_camera * camera_from_flange` goes to
//!    [`crate::panda::ik`] (joint limits, several seeds, the first seed the start pose); a
//!    solution is kept when the arm's capsules ([`crate::ArmModel`]) and the Franka Hand
//!    ([`crate::HandModel`]) stay above the table plane. A candidate with no kept solution
//!    counts as unreachable, or colliding when some solution reached it but hit the table.
//! 3. **Selection.** When more candidates are reachable than views asked for, farthest-point
//!    sampling on the view directions picks an evenly spread subset.
//! 4. **Order.** Greedy nearest neighbour in joint space from the start pose (the Panda's
//!    ready pose by default), then 2-opt, with the time the slowest joint needs at its limit
//!    (`max_i |dq_i| / dq_max_i`) as the distance.
//! 5. **Trajectory.** Straight joint-space segments between consecutive views, each timed
//!    with the pick motion's cubic rest-to-rest profile within `velocity_scale` of the joint
//!    velocity limits, with a dwell at every view for the picture; every segment is checked
//!    against the table at `check_step` (the pick motion's arm and hand check). A segment that
//!    hits the table is retried through the start pose; a view that still cannot be reached is
//!    dropped (counted as unconnected).
//!
//! Frames: the target is given in the robot base (`panda_link0`) or, with a calibration's
//! `world_from_base`, in the world (+z up); the table is a horizontal plane of that frame.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::arm::{ArmModel, ArmSamples};
use crate::error::GraspError;
use crate::hand::{HandModel, HandSamples, MAX_OPENING};
use crate::handeye::HandEye;
use crate::motion::{append_timed, check_path, path_duration, MotionConfig, JOINT_NAMES};
use crate::panda::{self, EndFrame, IkOptions, Joints, DOF, DQ_MAX};
use crate::scene::{Plane, SceneGeometry};

/// Settings of [`plan_scan`].
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct ScanConfig {
    /// Views asked for.
    pub views: usize,
    /// Distance from the camera to the target (m).
    pub radius: f64,
    /// Lowest view elevation above the horizontal (degrees).
    pub min_elevation_deg: f64,
    /// Highest view elevation (degrees, below 90).
    pub max_elevation_deg: f64,
    /// Candidate directions sampled; 0 = `max(3 * views, 24)`.
    pub candidates: usize,
    /// Roll offsets about the viewing axis tried in turn (degrees; 0 = camera +Y nearest up).
    pub roll_offsets_deg: Vec<f64>,
    /// Table height in the target's frame (world with a calibration, else base); `None`: the
    /// base's mounting plane (z = 0 of `panda_link0`).
    pub table_z: Option<f64>,
    /// Samples of the arm and hand closer than this to the table count as contact (m); the
    /// arm model's own margin comes on top.
    pub table_clearance: f64,
    /// Check the Franka Hand (open) against the table too.
    pub check_hand: bool,
    /// The arm's collision model.
    pub arm: ArmModel,
    /// The hand's collision model.
    pub hand: HandModel,
    /// Inverse kinematics settings.
    pub ik: IkOptions,
    /// Start (and fallback via) configuration of the trajectory.
    pub start: Joints,
    /// Fraction of the joint velocity limits used.
    pub velocity_scale: f64,
    /// Largest joint change between two collision-checked samples (rad).
    pub check_step: f64,
    /// Spacing of the trajectory points (s).
    pub sample_dt: f64,
    /// Time the arm rests at each view (s).
    pub dwell_s: f64,
}

impl Default for ScanConfig {
    fn default() -> Self {
        Self {
            views: 12,
            radius: 0.35,
            min_elevation_deg: 20.0,
            max_elevation_deg: 75.0,
            candidates: 0,
            roll_offsets_deg: vec![0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 180.0],
            table_z: None,
            table_clearance: 0.0,
            check_hand: true,
            arm: ArmModel::default(),
            hand: HandModel::default(),
            ik: IkOptions {
                seeds: 12,
                ..IkOptions::default()
            },
            start: panda::Q_READY,
            velocity_scale: 0.5,
            check_step: 0.02,
            sample_dt: 0.05,
            dwell_s: 0.5,
        }
    }
}

/// How the candidates fared.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScanCounts {
    /// Candidate directions tried.
    pub candidates: usize,
    /// No IK solution within the joint limits at any roll offset.
    pub unreachable: usize,
    /// Reached, but every solution had the arm or hand on the table.
    pub colliding: usize,
    /// Reached without touching the table.
    pub reachable: usize,
    /// Picked from the reachable ones (at most the views asked for).
    pub selected: usize,
    /// Selected but dropped: no collision-free segment led to them.
    pub unconnected: usize,
    /// In the trajectory.
    pub planned: usize,
}

/// One planned view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanView {
    /// Order along the trajectory (0 first).
    pub index: usize,
    /// Index of its candidate direction.
    pub candidate: usize,
    /// Elevation of the camera above the target's horizontal (degrees).
    pub elevation_deg: f64,
    /// Azimuth about the up axis of the target's frame, from +x toward +y (degrees).
    pub azimuth_deg: f64,
    /// Roll offset about the viewing axis that was reachable (degrees).
    pub roll_offset_deg: f64,
    /// `base_from_camera` reached (forward kinematics times the hand-eye), row-major 4x4.
    pub base_from_camera: [[f64; 4]; 4],
    /// `world_from_camera`, when a calibration was given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_from_camera: Option<[[f64; 4]; 4]>,
    /// Joint configuration (rad).
    pub joints: Joints,
    /// Arrival time on the trajectory (s).
    pub time_from_start: f64,
    /// Angle between the reached camera's -Z and the direction to the target (degrees).
    pub look_error_deg: f64,
    /// Reached camera-to-target distance (m).
    pub distance_m: f64,
}

/// One trajectory point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanTrajectoryPoint {
    /// Joint positions (rad), in `joint_names` order.
    pub positions: Joints,
    /// Joint velocities (rad/s).
    pub velocities: Joints,
    /// Time from the start (s).
    pub time_from_start: f64,
}

/// The timed joint trajectory through the views (a ROS `JointTrajectory`'s content).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanTrajectory {
    /// `panda_joint1` .. `panda_joint7`.
    pub joint_names: Vec<String>,
    /// The points, 0 s first.
    pub points: Vec<ScanTrajectoryPoint>,
    /// Duration (s).
    pub duration_s: f64,
    /// Largest |joint velocity| / limit.
    pub peak_velocity_fraction: f64,
}

/// The scan plan, as written to its file (`scan.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ScanPlanFile {
    /// Frame of `target` and `table_z`: `"base"` or `"world"`.
    pub frame: String,
    /// The target as given.
    pub target: [f64; 3],
    /// The target in the base frame.
    pub target_base: [f64; 3],
    /// `world_from_base` when a calibration was given (row-major 4x4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_from_base: Option<[[f64; 4]; 4]>,
    /// The hand-eye transform used (row-major 4x4; camera in the OpenGL convention).
    pub flange_from_camera: [[f64; 4]; 4],
    /// Height of the table plane in `frame` (m).
    pub table_z: f64,
    /// Views asked for.
    pub views_requested: usize,
    /// Views in the trajectory.
    pub views_planned: usize,
    /// Whether every view asked for was planned.
    pub complete: bool,
    /// Why fewer views than asked, when so.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// How the candidates fared.
    pub counts: ScanCounts,
    /// The views in trajectory order.
    pub views: Vec<ScanView>,
    /// The joint trajectory from the start pose through every view.
    pub trajectory: ScanTrajectory,
    /// The settings used.
    pub config: ScanConfig,
}

/// The table alone, as scene geometry for the arm and hand checks (world frame).
struct TableOnly(Plane);

impl SceneGeometry for TableOnly {
    fn occupied(&self, _p: &Point3<f64>) -> bool {
        false
    }
    fn surface_normal(&self, _p: &Point3<f64>) -> Option<Vector3<f64>> {
        None
    }
    fn table(&self) -> Option<Plane> {
        Some(self.0)
    }
}

/// A rigid pose as row-major 4x4 rows (the JSON form of `scan.json`, `capture.json`).
pub fn isometry_rows(m: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let h = m.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| h[(r, c)]))
}

/// Candidate view directions (unit, target frame, +z up) with elevation and azimuth (rad):
/// a Fibonacci spiral uniform in area between the two elevations.
pub(crate) fn cap_directions(n: usize, min_el: f64, max_el: f64) -> Vec<(Vector3<f64>, f64, f64)> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let (z0, z1) = (min_el.sin(), max_el.sin());
    (0..n)
        .map(|k| {
            let z = z0 + (k as f64 + 0.5) / n as f64 * (z1 - z0);
            let el = z.clamp(-1.0, 1.0).asin();
            let az = (k as f64 * golden).rem_euclid(std::f64::consts::TAU);
            let d = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            (d, el, az)
        })
        .collect()
}

/// `frame_from_camera` at `target + radius * dir` looking at the target (-Z through it), +Y
/// nearest `up`, then rolled by `roll` about the viewing axis.
fn look_at(
    target: &Point3<f64>,
    dir: &Vector3<f64>,
    up: &Vector3<f64>,
    radius: f64,
    roll: f64,
) -> Isometry3<f64> {
    let z = dir.normalize();
    let y = (up - z * up.dot(&z)).normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(target.coords + z * radius),
        UnitQuaternion::from_rotation_matrix(&r)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll),
    )
}

/// Time the slowest joint needs at its velocity limit between two configurations (s).
fn joint_time(a: &Joints, b: &Joints) -> f64 {
    (0..DOF)
        .map(|i| (a[i] - b[i]).abs() / DQ_MAX[i])
        .fold(0.0, f64::max)
}

/// Greedy nearest neighbour from `start` through `nodes`, then 2-opt (open path, start
/// fixed); returns the visiting order of `nodes`.
fn order_views(start: &Joints, nodes: &[Joints]) -> Vec<usize> {
    let n = nodes.len();
    let mut left: Vec<usize> = (0..n).collect();
    let mut order = Vec::with_capacity(n);
    let mut cur = *start;
    while !left.is_empty() {
        let (pos, _) = left
            .iter()
            .enumerate()
            .map(|(p, &k)| (p, joint_time(&cur, &nodes[k])))
            .fold((0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
        let k = left.swap_remove(pos);
        cur = nodes[k];
        order.push(k);
    }
    // 2-opt on the path start, order[0], ..: reverse order[i..=j] when it shortens it.
    let q = |path: &[usize], p: usize| -> Joints {
        if p == 0 {
            *start
        } else {
            nodes[path[p - 1]]
        }
    };
    let mut improved = true;
    let mut rounds = 0;
    while improved && rounds < 100 {
        improved = false;
        rounds += 1;
        for i in 1..=n {
            for j in i + 1..=n {
                let before = joint_time(&q(&order, i - 1), &q(&order, i))
                    + if j < n {
                        joint_time(&q(&order, j), &q(&order, j + 1))
                    } else {
                        0.0
                    };
                let after = joint_time(&q(&order, i - 1), &q(&order, j))
                    + if j < n {
                        joint_time(&q(&order, i), &q(&order, j + 1))
                    } else {
                        0.0
                    };
                if after < before - 1e-9 {
                    order[i - 1..j].reverse();
                    improved = true;
                }
            }
        }
    }
    order
}

/// A straight joint-space path from `a` to `b`, sampled at most 0.05 rad apart.
fn joint_line(a: &Joints, b: &Joints) -> Vec<Joints> {
    let jump = crate::grasp::joint_distance(a, b);
    let sub = ((jump / 0.05).ceil() as usize).max(1);
    (0..=sub)
        .map(|s| {
            let t = s as f64 / sub as f64;
            std::array::from_fn(|i| a[i] + t * (b[i] - a[i]))
        })
        .collect()
}

enum Outcome {
    Reachable { q: Joints, roll: f64 },
    Colliding,
    Unreachable,
}

/// Plan a scan of `target` (base frame, or world frame when `world_from_base` is given) with
/// the wrist camera of `hand_eye`; see the module docs. Fewer views than asked is not an
/// error (`complete` is false and `note` says why); none is.
pub fn plan_scan(
    target: &Point3<f64>,
    hand_eye: &HandEye,
    world_from_base: Option<&Isometry3<f64>>,
    cfg: &ScanConfig,
) -> Result<ScanPlanFile, GraspError> {
    let config = |reason: String| GraspError::BadScanConfig { reason };
    if !target.coords.iter().all(|v| v.is_finite()) {
        return Err(config(format!("target {target} is not finite")));
    }
    if !(cfg.radius.is_finite() && cfg.radius > 0.0) {
        return Err(config(format!(
            "radius {} is not a positive distance",
            cfg.radius
        )));
    }
    if cfg.views == 0 {
        return Err(config("asks for 0 views".into()));
    }
    let (lo, hi) = (cfg.min_elevation_deg, cfg.max_elevation_deg);
    if !(lo.is_finite() && hi.is_finite() && (-89.0..=89.0).contains(&lo) && lo <= hi && hi <= 89.0)
    {
        return Err(config(format!(
            "elevation limits {lo}..{hi} deg: need -89 <= min <= max <= 89"
        )));
    }
    if cfg.roll_offsets_deg.is_empty() || cfg.roll_offsets_deg.iter().any(|r| !r.is_finite()) {
        return Err(config(format!(
            "roll offsets {:?} deg: need at least one finite offset",
            cfg.roll_offsets_deg
        )));
    }
    if !(cfg.velocity_scale > 0.0 && cfg.velocity_scale <= 1.0) {
        return Err(config(format!(
            "velocity scale {} is not in (0, 1]",
            cfg.velocity_scale
        )));
    }
    if !(cfg.check_step > 0.0 && cfg.sample_dt > 0.0 && cfg.dwell_s >= 0.0) {
        return Err(config(format!(
            "check step {}, sample dt {} and dwell {} must be positive (dwell may be 0)",
            cfg.check_step, cfg.sample_dt, cfg.dwell_s
        )));
    }
    if let Some(z) = cfg.table_z {
        if !z.is_finite() {
            return Err(config(format!("table height {z} is not finite")));
        }
    }
    if !panda::within_limits(&cfg.start, 1e-9) {
        return Err(config(format!(
            "start configuration {:?} is outside the joint limits",
            cfg.start
        )));
    }
    let world_from_base_iso = world_from_base.copied().unwrap_or_else(Isometry3::identity);
    let base_from_world = world_from_base_iso.inverse();
    let target_base = base_from_world * target;
    // Sound early out: the flange of any view is at least this far from the shoulder.
    let shoulder = Point3::new(0.0, 0.0, panda::DH[0].d);
    let offset = hand_eye.flange_from_camera.translation.vector.norm();
    let flange_distance = (target_base - shoulder).norm() - cfg.radius - offset;
    let reach = panda::max_reach_flange();
    if flange_distance > reach {
        return Err(GraspError::ScanOutOfReach {
            target_base: [target_base.x, target_base.y, target_base.z],
            radius_m: cfg.radius,
            flange_distance_m: flange_distance,
            reach_m: reach,
        });
    }
    // The table plane in the world (the base frame when there is no calibration).
    let (table, table_z) = match cfg.table_z {
        Some(z) => (Plane::table(z), z),
        None => (
            Plane {
                point: Point3::from(world_from_base_iso.translation.vector),
                normal: world_from_base_iso.rotation * Vector3::z(),
            },
            world_from_base_iso.translation.vector.z,
        ),
    };
    let scene = TableOnly(table);
    let arm = ArmSamples::new(&cfg.arm);
    let hand = HandSamples::new(&cfg.hand, 0.0);
    let motion_cfg = MotionConfig {
        velocity_scale: cfg.velocity_scale,
        check_step: cfg.check_step,
        sample_dt: cfg.sample_dt,
        ..MotionConfig::default()
    };
    let check = |path: &[Joints]| -> bool {
        if cfg.check_hand {
            check_path(
                "scan",
                &scene,
                &hand,
                &arm,
                MAX_OPENING,
                path,
                &world_from_base_iso,
                &motion_cfg,
                cfg.table_clearance,
                None,
            )
            .is_ok()
        } else {
            path.windows(2).all(|w| {
                joint_line(&w[0], &w[1]).iter().all(|q| {
                    arm.contact(&scene, q, &world_from_base_iso, cfg.table_clearance, None)
                        .is_none()
                })
            })
        }
    };

    // 1-2. Candidates and their reachability.
    let n_cand = if cfg.candidates == 0 {
        (3 * cfg.views).max(24)
    } else {
        cfg.candidates
    };
    let dirs = cap_directions(n_cand, lo.to_radians(), hi.to_radians());
    let up = Vector3::z();
    let camera_from_flange = hand_eye.camera_from_flange();
    let evaluate = |dir: &Vector3<f64>| -> Outcome {
        let mut collided = false;
        for &roll in &cfg.roll_offsets_deg {
            let frame_from_camera = look_at(target, dir, &up, cfg.radius, roll.to_radians());
            let world_from_camera = frame_from_camera;
            if table.height(&Point3::from(world_from_camera.translation.vector))
                < cfg.table_clearance
            {
                collided = true;
                continue;
            }
            let base_from_camera = base_from_world * world_from_camera;
            let goal = base_from_camera * camera_from_flange;
            let s = panda::ik(&goal, EndFrame::Flange, Some(&cfg.start), &cfg.ik);
            if !s.reachable {
                continue;
            }
            if check(&[s.q, s.q]) {
                return Outcome::Reachable { q: s.q, roll };
            }
            collided = true;
        }
        if collided {
            Outcome::Colliding
        } else {
            Outcome::Unreachable
        }
    };
    use rayon::prelude::*;
    let outcomes: Vec<Outcome> = dirs.par_iter().map(|(d, _, _)| evaluate(d)).collect();
    let mut counts = ScanCounts {
        candidates: n_cand,
        ..ScanCounts::default()
    };
    let mut reachable: Vec<(usize, Joints, f64)> = Vec::new();
    for (k, o) in outcomes.into_iter().enumerate() {
        match o {
            Outcome::Reachable { q, roll } => reachable.push((k, q, roll)),
            Outcome::Colliding => counts.colliding += 1,
            Outcome::Unreachable => counts.unreachable += 1,
        }
    }
    counts.reachable = reachable.len();

    // 3. Farthest-point selection on the view directions.
    let selected: Vec<(usize, Joints, f64)> = if reachable.len() <= cfg.views {
        reachable
    } else {
        let first = (0..reachable.len())
            .min_by(|&a, &b| {
                joint_time(&cfg.start, &reachable[a].1)
                    .total_cmp(&joint_time(&cfg.start, &reachable[b].1))
            })
            .unwrap_or(0);
        let mut taken = vec![first];
        let mut nearest: Vec<f64> = reachable
            .iter()
            .map(|r| dirs[r.0].0.angle(&dirs[reachable[first].0].0))
            .collect();
        while taken.len() < cfg.views {
            let (next, _) = nearest
                .iter()
                .enumerate()
                .filter(|(i, _)| !taken.contains(i))
                .fold(
                    (usize::MAX, -1.0),
                    |b, (i, &d)| if d > b.1 { (i, d) } else { b },
                );
            if next == usize::MAX {
                break;
            }
            taken.push(next);
            for (i, r) in reachable.iter().enumerate() {
                nearest[i] = nearest[i].min(dirs[r.0].0.angle(&dirs[reachable[next].0].0));
            }
        }
        taken.sort_unstable();
        taken.into_iter().map(|i| reachable[i]).collect()
    };
    counts.selected = selected.len();

    // 4. Order.
    let qs: Vec<Joints> = selected.iter().map(|s| s.1).collect();
    let order = order_views(&cfg.start, &qs);

    // 5. Connect and time.
    let mut points: Vec<crate::motion::TrajectoryPoint> = Vec::new();
    let mut peak = 0.0;
    let mut t = 0.0;
    let mut cur = cfg.start;
    let mut views = Vec::new();
    for &k in &order {
        let (cand, q, roll) = selected[k];
        let direct = joint_line(&cur, &q);
        let legs: Vec<Vec<Joints>> = if check(&direct) {
            vec![direct]
        } else {
            let a = joint_line(&cur, &cfg.start);
            let b = joint_line(&cfg.start, &q);
            if check(&a) && check(&b) {
                vec![a, b]
            } else {
                counts.unconnected += 1;
                continue;
            }
        };
        for leg in &legs {
            if path_duration(leg, &motion_cfg) > 0.0 {
                t += append_timed(&mut points, leg, (0.0, 0.0), 0.0, t, &motion_cfg, &mut peak);
            }
        }
        let arrival = t;
        if cfg.dwell_s > 0.0 {
            t += append_timed(
                &mut points,
                &[q],
                (0.0, 0.0),
                cfg.dwell_s,
                t,
                &motion_cfg,
                &mut peak,
            );
        }
        cur = q;
        let base_from_camera = hand_eye.base_from_camera(&q);
        let to_target = target_base - Point3::from(base_from_camera.translation.vector);
        let look = base_from_camera.rotation * -Vector3::z();
        let (_, el, az) = dirs[cand];
        views.push(ScanView {
            index: views.len(),
            candidate: cand,
            elevation_deg: el.to_degrees(),
            azimuth_deg: az.to_degrees(),
            roll_offset_deg: roll,
            base_from_camera: isometry_rows(&base_from_camera),
            world_from_camera: world_from_base.map(|w| isometry_rows(&(w * base_from_camera))),
            joints: q,
            time_from_start: arrival,
            look_error_deg: look.angle(&to_target).to_degrees(),
            distance_m: to_target.norm(),
        });
    }
    counts.planned = views.len();
    if views.is_empty() {
        return Err(GraspError::NoScanView {
            candidates: counts.candidates,
            unreachable: counts.unreachable,
            colliding: counts.colliding,
            unconnected: counts.unconnected,
        });
    }
    if points.is_empty() {
        // Every view sits at the start pose: one resting point.
        points.push(crate::motion::TrajectoryPoint {
            time_from_start: 0.0,
            positions: cfg.start,
            velocities: [0.0; DOF],
            gripper: 0.0,
        });
    }
    let complete = views.len() >= cfg.views;
    let note = (!complete).then(|| {
        format!(
            "only {} of {} views planned: of {} candidate directions {} were unreachable, {} hit \
             the table, {} reachable{}",
            views.len(),
            cfg.views,
            counts.candidates,
            counts.unreachable,
            counts.colliding,
            counts.reachable,
            if counts.unconnected > 0 {
                format!(", {} could not be connected", counts.unconnected)
            } else {
                String::new()
            }
        )
    });
    Ok(ScanPlanFile {
        frame: if world_from_base.is_some() {
            "world"
        } else {
            "base"
        }
        .into(),
        target: [target.x, target.y, target.z],
        target_base: [target_base.x, target_base.y, target_base.z],
        world_from_base: world_from_base.map(isometry_rows),
        flange_from_camera: isometry_rows(&hand_eye.flange_from_camera),
        table_z,
        views_requested: cfg.views,
        views_planned: views.len(),
        complete,
        note,
        counts,
        views,
        trajectory: ScanTrajectory {
            joint_names: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
            duration_s: t,
            peak_velocity_fraction: peak,
            points: points
                .into_iter()
                .map(|p| ScanTrajectoryPoint {
                    positions: p.positions,
                    velocities: p.velocities,
                    time_from_start: p.time_from_start,
                })
                .collect(),
        },
        config: cfg.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cap_directions_stay_between_the_elevations_and_spread_in_azimuth() {
        let d = cap_directions(40, 20f64.to_radians(), 75f64.to_radians());
        assert_eq!(d.len(), 40);
        for (v, el, az) in &d {
            assert!((v.norm() - 1.0).abs() < 1e-12);
            assert!((20.0..=75.0).contains(&el.to_degrees()), "{el}");
            assert!(
                (v.z - el.sin()).abs() < 1e-12
                    && (v.y.atan2(v.x).rem_euclid(std::f64::consts::TAU) - az).abs() < 1e-9
            );
        }
        // Every 90 degree quadrant of azimuth holds some of them.
        for q in 0..4 {
            let n = d
                .iter()
                .filter(|(_, _, az)| (az.to_degrees() / 90.0).floor() as usize == q)
                .count();
            assert!(n >= 6, "quadrant {q}: {n}");
        }
    }

    #[test]
    fn look_at_points_minus_z_at_the_target_with_y_up() {
        let t = Point3::new(0.5, 0.0, 0.1);
        let d = Vector3::new(-1.0, 0.5, 0.8).normalize();
        let c = look_at(&t, &d, &Vector3::z(), 0.3, 0.0);
        let p = Point3::from(c.translation.vector);
        assert!(((p - t).norm() - 0.3).abs() < 1e-12);
        let look = c.rotation * -Vector3::z();
        assert!(look.angle(&(t - p)) < 1e-9);
        let y = c.rotation * Vector3::y();
        assert!(y.z > 0.0 && y.dot(&d).abs() < 1e-12);
        // No other unit vector orthogonal to the view is closer to up.
        assert!((y.z - (1.0 - d.z * d.z).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn two_opt_untangles_a_crossing_path() {
        let j = |x: f64, y: f64| -> Joints { [x, y, 0.0, -1.5, 0.0, 1.5, 0.0] };
        let start = j(0.0, 0.0);
        let nodes = [j(1.0, 0.0), j(2.0, 0.0), j(3.0, 0.0), j(0.5, 0.0)];
        let order = order_views(&start, &nodes);
        assert_eq!(order, vec![3, 0, 1, 2]);
    }
}
