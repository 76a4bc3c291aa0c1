//! The pick trial, as grasp benchmarks on a physics engine run it (ACRONYM, Eppner et al.,
//! ICRA 2021; Dex-Net 2.0, Mahler et al., RSS 2017): from the plan's pre-grasp the open hand
//! moves straight to the grasp pose, closes until its force limit, lifts 10 cm, holds, and is
//! shaken (two translations and two rotations within 1.4 s). Success: the target is lifted and
//! still between both pads at the end. A failure is named by the first thing that went wrong:
//! the hand touched another object on the way in, pushed the target on the way in or away
//! while closing, closed on air or on one pad only, the target slipped on lift or dropped on
//! shake, or a neighbour was knocked by more than 1 cm.
//!
//! Frames: every pose is `world_from_tcp` in the scene's world frame (z up); the scene file is
//! the generator's `scene.xml` (one body `object_<id>` with a free joint per object, in order,
//! geoms `object_<id>_…`). The trial is deterministic for a given plan and scene.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::engine::{Sim, STATE_CTRL, STATE_MOCAP_POS, STATE_MOCAP_QUAT, STATE_QPOS};
use crate::error::PhysicsError;
use crate::hand::{
    hand_mjcf, HandParams, CLOSE_TARGET, HAND_GEOMS, MAX_OPENING, PAD_LEFT, PAD_RIGHT,
};

/// Timing and thresholds of the trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrialConfig {
    pub hand: HandParams,
    /// Phase durations (s).
    pub settle_s: f64,
    pub approach_s: f64,
    pub close_s: f64,
    pub lift_s: f64,
    pub hold_s: f64,
    /// Each of the four shake motions (s).
    pub shake_s: f64,
    /// Lift height (m).
    pub lift_m: f64,
    /// Shake amplitudes: translation (m) and rotation (rad).
    pub shake_m: f64,
    pub shake_rad: f64,
    /// A pad touches the target when their distance is at most this (m).
    pub touch_m: f64,
    /// The target is lifted when it is farther than this from the table (m).
    pub clear_m: f64,
    /// A neighbour moved by more than this on the way in was touched (m).
    pub touched_m: f64,
    /// A neighbour moved by more than this at the end was knocked (m).
    pub knocked_m: f64,
    /// The target moved by more than this before it was held was pushed (m).
    pub pushed_m: f64,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            hand: HandParams::default(),
            settle_s: 0.2,
            approach_s: 0.6,
            close_s: 0.5,
            lift_s: 1.0,
            hold_s: 0.3,
            shake_s: 0.35,
            lift_m: 0.10,
            shake_m: 0.015,
            shake_rad: 0.2,
            touch_m: 0.002,
            clear_m: 0.01,
            touched_m: 0.002,
            knocked_m: 0.01,
            pushed_m: 0.01,
        }
    }
}

/// What the trial replays: the target and the hand's path.
#[derive(Clone, Debug)]
pub struct TrialPlan {
    /// Instance id of the target object (`object_<id>` in the scene file).
    pub target: u16,
    pub world_from_pregrasp: Isometry3<f64>,
    pub world_from_grasp: Isometry3<f64>,
    /// Finger opening on approach (m).
    pub opening: f64,
}

/// Why a trial failed, the first thing that went wrong.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    TouchedOtherOnApproach,
    PushedOnApproach,
    PushedWhileClosing,
    ClosedOnAir,
    OnePadOnly,
    SlippedOnLift,
    DroppedOnShake,
    KnockedNeighbour,
}

impl Failure {
    pub fn phrase(&self) -> &'static str {
        match self {
            Failure::TouchedOtherOnApproach => "touched another object on the way in",
            Failure::PushedOnApproach => "pushed the target on the way in",
            Failure::PushedWhileClosing => "pushed the target away while closing",
            Failure::ClosedOnAir => "closed on air",
            Failure::OnePadOnly => "only one finger touches the target",
            Failure::SlippedOnLift => "slipped on lift",
            Failure::DroppedOnShake => "dropped on shake",
            Failure::KnockedNeighbour => "knocked a neighbour by more than 1 cm",
        }
    }
}

/// The outcome of one trial (`--physics` in `grasp_bench.json`, `clipgrasp simulate`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub target: u16,
    /// Lifted and between both pads at the end.
    pub held: bool,
    pub failure: Option<Failure>,
    /// `held`, or the failure's phrase with its figures.
    pub summary: String,
    /// Target shift from rest when the hand had closed (m).
    pub shift_on_close_m: f64,
    /// Height gained by the target's origin after the lift and after the shake (m).
    pub lifted_m: f64,
    pub lifted_after_shake_m: f64,
    /// Gap between the target and the table after the lift and at the end (m, capped at 5 cm).
    pub clear_after_lift_m: f64,
    pub clear_at_end_m: f64,
    /// Largest move of another object, on the way in and at the end, and which (`object_<id>`).
    pub neighbour_on_approach_m: f64,
    pub neighbour_at_end_m: f64,
    pub neighbour: Option<u16>,
    /// Pads touching the target after closing, after the lift, at the end.
    pub pads_after_close: u8,
    pub pads_after_lift: u8,
    pub pads_at_end: u8,
    /// Finger opening after closing (m).
    pub closed_opening_m: f64,
    pub friction: f64,
    pub steps: usize,
    pub sim_s: f64,
    pub wall_ms: f64,
}

/// The bodies and geoms of a generated scene file.
#[derive(Clone, Debug)]
pub struct SceneLayout {
    pub path: PathBuf,
    pub text: String,
    /// Object instance ids in body order.
    pub objects: Vec<u16>,
    /// Geom names of each object, same order.
    pub geoms: Vec<Vec<String>>,
}

impl SceneLayout {
    /// Reads a generator-written `scene.xml`.
    pub fn read(path: &Path) -> Result<SceneLayout, PhysicsError> {
        let text = std::fs::read_to_string(path).map_err(|cause| PhysicsError::Io {
            path: path.to_path_buf(),
            what: "read the scene",
            cause,
        })?;
        Self::parse(path, text)
    }

    /// Scans `text` for `<body name="object_<id>"` and `<geom name="object_<id>_…"`.
    pub fn parse(path: &Path, text: String) -> Result<SceneLayout, PhysicsError> {
        let bad = |message: String| PhysicsError::Scene {
            path: path.to_path_buf(),
            message,
        };
        if !text.contains("<mujoco") || text.matches("</worldbody>").count() != 1 {
            return Err(bad(
                "not a clipgrasp scene file (it needs one <mujoco> with one <worldbody>)".into(),
            ));
        }
        let mut objects = Vec::new();
        let mut geoms: Vec<Vec<String>> = Vec::new();
        for piece in text.split('<').skip(1) {
            let name = piece
                .split_once("name=\"")
                .and_then(|(_, r)| r.split_once('"'))
                .map(|(n, _)| n);
            let Some(name) = name else { continue };
            if piece.starts_with("body ") {
                if let Some(id) = name.strip_prefix("object_").and_then(|s| s.parse().ok()) {
                    objects.push(id);
                    geoms.push(Vec::new());
                }
            } else if piece.starts_with("geom ") && name.starts_with("object_") {
                let Some(last) = geoms.last_mut() else {
                    return Err(bad(format!("geom {name:?} outside an object body")));
                };
                last.push(name.to_string());
            }
        }
        if objects.is_empty() {
            return Err(bad("no object bodies (`object_<id>`) in the scene".into()));
        }
        if let Some(k) = geoms.iter().position(Vec::is_empty) {
            return Err(bad(format!("object_{} has no geoms", objects[k])));
        }
        Ok(SceneLayout {
            path: path.to_path_buf(),
            text,
            objects,
            geoms,
        })
    }

    pub(crate) fn index_of(&self, id: u16) -> Result<usize, PhysicsError> {
        self.objects.iter().position(|&o| o == id).ok_or_else(|| {
            let ids: Vec<String> = self.objects.iter().map(u16::to_string).collect();
            PhysicsError::Scene {
                path: self.path.clone(),
                message: format!("no object {id} (objects: {})", ids.join(", ")),
            }
        })
    }
}

/// The scene with the hand spliced in, compiled.
fn compile(
    layout: &SceneLayout,
    cfg: &TrialConfig,
    hand_at: &Isometry3<f64>,
) -> Result<Sim, PhysicsError> {
    let (body, sections) = hand_mjcf(&cfg.hand, hand_at);
    let text = layout
        .text
        .replacen("</worldbody>", &format!("{body}</worldbody>"), 1);
    let Some(end) = text.rfind("</mujoco>") else {
        return Err(PhysicsError::Scene {
            path: layout.path.clone(),
            message: "no closing </mujoco>".into(),
        });
    };
    load_text(&format!("{}{sections}</mujoco>\n", &text[..end]), "trial")
}

/// Compiles MJCF `text` (through a file in the temp folder, removed after loading).
fn load_text(text: &str, tag: &str) -> Result<Sim, PhysicsError> {
    let file = std::env::temp_dir().join(format!(
        "clipgrasp-{tag}-{}-{:?}.xml",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::write(&file, text).map_err(|cause| PhysicsError::Io {
        path: file.clone(),
        what: "write the MuJoCo model",
        cause,
    })?;
    let sim = Sim::load(&file);
    let _ = std::fs::remove_file(&file);
    sim
}

fn smooth(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

fn lerp(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a
        .rotation
        .try_slerp(&b.rotation, s, 1e-9)
        .unwrap_or(b.rotation);
    Isometry3::from_parts(Translation3::from(t), r)
}

/// A running trial: the compiled model and the indices the judge reads.
struct Run<'a> {
    sim: Sim,
    cfg: &'a TrialConfig,
    n: usize,
    pads: [usize; 2],
    table: usize,
    target_geoms: Vec<usize>,
    rest: Vec<Vector3<f64>>,
    qpos: Vec<f64>,
    steps: usize,
}

impl Run<'_> {
    fn positions(&mut self) -> Vec<Vector3<f64>> {
        self.sim.get(STATE_QPOS, &mut self.qpos);
        (0..self.n)
            .map(|i| Vector3::new(self.qpos[7 * i], self.qpos[7 * i + 1], self.qpos[7 * i + 2]))
            .collect()
    }

    fn opening(&mut self) -> f64 {
        self.sim.get(STATE_QPOS, &mut self.qpos);
        self.qpos[7 * self.n + 7] + self.qpos[7 * self.n + 8]
    }

    fn set_hand(&mut self, p: &Isometry3<f64>) -> Result<(), PhysicsError> {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        self.sim.set(STATE_MOCAP_POS, &[t.x, t.y, t.z])?;
        self.sim.set(STATE_MOCAP_QUAT, &[q.w, q.i, q.j, q.k])
    }

    /// Steps for `secs` with the hand along `path(s)`, s in [0, 1]; every fifth step and after
    /// the last, `watch` sees the object positions.
    fn phase(
        &mut self,
        secs: f64,
        dt: f64,
        path: &dyn Fn(f64) -> Isometry3<f64>,
        watch: &mut dyn FnMut(&[Vector3<f64>]),
    ) -> Result<(), PhysicsError> {
        let n = (secs / dt).round().max(1.0) as usize;
        for k in 1..=n {
            self.set_hand(&path(k as f64 / n as f64))?;
            self.sim.step();
            self.steps += 1;
            if k % 5 == 0 || k == n {
                let p = self.positions();
                watch(&p);
            }
        }
        Ok(())
    }

    /// How many pads touch the target.
    fn pads_touching(&mut self) -> u8 {
        let mut count = 0;
        for pad in self.pads {
            let d = self
                .target_geoms
                .iter()
                .map(|&g| self.sim.geom_distance(pad, g, 0.05))
                .fold(f64::INFINITY, f64::min);
            count += u8::from(d <= self.cfg.touch_m);
        }
        count
    }

    /// How far the target is from the table (m, capped at 5 cm).
    fn above_table(&mut self) -> f64 {
        let t = self.table;
        self.target_geoms
            .iter()
            .map(|&g| self.sim.geom_distance(t, g, 0.05))
            .fold(f64::INFINITY, f64::min)
    }
}

/// Largest move from `rest` of an object other than `target` in `p`, and which.
fn neighbour_shift(
    p: &[Vector3<f64>],
    rest: &[Vector3<f64>],
    target: usize,
) -> (f64, Option<usize>) {
    let mut best = (0.0, None);
    for (i, (a, b)) in p.iter().zip(rest).enumerate() {
        let d = (a - b).norm();
        if i != target && d > best.0 {
            best = (d, Some(i));
        }
    }
    best
}

/// The simulation time step of a generator scene (its `<option timestep>`, else MuJoCo's 2 ms).
fn timestep(text: &str) -> f64 {
    text.split_once("timestep=\"")
        .and_then(|(_, r)| r.split_once('"'))
        .and_then(|(v, _)| v.parse().ok())
        .unwrap_or(0.002)
}

/// Runs the trial of `plan` on the scene (see the module header).
pub fn run_trial(
    layout: &SceneLayout,
    plan: &TrialPlan,
    cfg: &TrialConfig,
) -> Result<Trial, PhysicsError> {
    let clock = Instant::now();
    if !(0.0..=MAX_OPENING + 1e-9).contains(&plan.opening) {
        return Err(PhysicsError::Plan(format!(
            "opening {:.4} m is outside the hand's 0-{MAX_OPENING} m",
            plan.opening
        )));
    }
    let target = layout.index_of(plan.target)?;
    let sim = compile(layout, cfg, &plan.world_from_pregrasp)?;
    let n = layout.objects.len();
    if sim.nq() != 7 * n + 9 || sim.nu() != 2 || sim.nmocap() != 1 {
        return Err(PhysicsError::Model(format!(
            "{}: expected {} positions, 2 controls and 1 mocap body for {n} free objects and the hand; the model has {}, {} and {}",
            layout.path.display(),
            7 * n + 9,
            sim.nq(),
            sim.nu(),
            sim.nmocap()
        )));
    }
    let pads = [sim.geom(PAD_LEFT)?, sim.geom(PAD_RIGHT)?];
    let table = sim.geom("table")?;
    for g in HAND_GEOMS {
        sim.geom(g)?;
    }
    let target_geoms = layout.geoms[target]
        .iter()
        .map(|g| sim.geom(g))
        .collect::<Result<Vec<_>, _>>()?;
    let dt = timestep(&layout.text);
    let mut run = Run {
        sim,
        cfg,
        n,
        pads,
        table,
        target_geoms,
        rest: Vec::new(),
        qpos: Vec::new(),
        steps: 0,
    };
    // Fingers open as planned, servos holding them there.
    let half = 0.5 * plan.opening;
    let mut q = run.sim.qpos();
    q[7 * n + 7] = half;
    q[7 * n + 8] = half;
    run.sim.set(STATE_QPOS, &q)?;
    run.sim.set(STATE_CTRL, &[half, half])?;
    run.sim.forward();

    let pre = plan.world_from_pregrasp;
    let grasp = plan.world_from_grasp;
    let none = &mut |_: &[Vector3<f64>]| {};
    run.phase(cfg.settle_s, dt, &|_| pre, none)?;
    run.rest = run.positions();
    let rest_target = run.rest[target];

    // Approach, then close; a neighbour moved on either counts as touched on the way in.
    let rest = run.rest.clone();
    let (mut near, mut near_id) = (0.0f64, None);
    let track = |p: &[Vector3<f64>], near: &mut f64, near_id: &mut Option<usize>| {
        let (d, i) = neighbour_shift(p, &rest, target);
        if d > *near {
            (*near, *near_id) = (d, i);
        }
    };
    let mut pushed = 0.0f64;
    run.phase(
        cfg.approach_s,
        dt,
        &|s| lerp(&pre, &grasp, smooth(s)),
        &mut |p| {
            pushed = pushed.max((p[target] - rest_target).norm());
            track(p, &mut near, &mut near_id);
        },
    )?;
    run.sim.set(STATE_CTRL, &[CLOSE_TARGET, CLOSE_TARGET])?;
    run.phase(cfg.close_s, dt, &|_| grasp, &mut |p| {
        track(p, &mut near, &mut near_id)
    })?;
    let after_close = run.positions();
    let shift_on_close = (after_close[target] - rest_target).norm();
    let pads_after_close = run.pads_touching();
    let closed_opening = run.opening();

    // Lift.
    let lifted_pose = Isometry3::from_parts(
        Translation3::from(grasp.translation.vector + Vector3::new(0.0, 0.0, cfg.lift_m)),
        grasp.rotation,
    );
    run.phase(
        cfg.lift_s,
        dt,
        &|s| lerp(&grasp, &lifted_pose, smooth(s)),
        none,
    )?;
    run.phase(cfg.hold_s, dt, &|_| lifted_pose, none)?;
    let p = run.positions();
    let lifted = p[target].z - rest_target.z;
    let pads_after_lift = run.pads_touching();
    let clear_after_lift = run.above_table();

    // Shake: along world x, along world z, about the hand's approach axis, about its closing
    // axis; one full sine period each.
    let shake = |s: f64, k: usize| -> Isometry3<f64> {
        let w = (2.0 * std::f64::consts::PI * s).sin();
        let (dx, dz, ra, rc) = match k {
            0 => (cfg.shake_m * w, 0.0, 0.0, 0.0),
            1 => (0.0, cfg.shake_m * w, 0.0, 0.0),
            2 => (0.0, 0.0, cfg.shake_rad * w, 0.0),
            _ => (0.0, 0.0, 0.0, cfg.shake_rad * w),
        };
        let r = lifted_pose.rotation * UnitQuaternion::from_scaled_axis(Vector3::new(0.0, rc, ra));
        Isometry3::from_parts(
            Translation3::from(lifted_pose.translation.vector + Vector3::new(dx, 0.0, dz)),
            r,
        )
    };
    for k in 0..4 {
        run.phase(cfg.shake_s, dt, &|s| shake(s, k), none)?;
    }
    run.phase(cfg.hold_s, dt, &|_| lifted_pose, none)?;
    let end = run.positions();
    let lifted_after_shake = end[target].z - rest_target.z;
    let pads_at_end = run.pads_touching();
    let clear_at_end = run.above_table();
    let (far, far_id) = neighbour_shift(&end, &run.rest, target);

    // Lifted: off the table by more than `clear_m` (the object's origin may sink below the
    // grip when it turns in the hand, a bowl held by its rim).
    let held_at_end = clear_at_end > cfg.clear_m && pads_at_end == 2;
    let failure = if near > cfg.touched_m {
        Some(Failure::TouchedOtherOnApproach)
    } else if pads_after_close == 0 {
        Some(if shift_on_close > cfg.pushed_m {
            Failure::PushedWhileClosing
        } else {
            Failure::ClosedOnAir
        })
    } else if pads_after_close == 1 {
        Some(if shift_on_close > cfg.pushed_m {
            Failure::PushedWhileClosing
        } else {
            Failure::OnePadOnly
        })
    } else if pushed > cfg.pushed_m && !held_at_end {
        Some(Failure::PushedOnApproach)
    } else if !(clear_after_lift > cfg.clear_m && pads_after_lift == 2) {
        Some(Failure::SlippedOnLift)
    } else if !held_at_end {
        Some(Failure::DroppedOnShake)
    } else if far > cfg.knocked_m {
        Some(Failure::KnockedNeighbour)
    } else {
        None
    };
    let id = |i: Option<usize>| i.map(|i| layout.objects[i]);
    let neighbour = if failure == Some(Failure::TouchedOtherOnApproach) {
        id(near_id)
    } else {
        id(far_id)
    };
    let summary = match &failure {
        None => format!(
            "held: lifted {:.1} cm, kept through the shake (friction {})",
            lifted_after_shake * 100.0,
            cfg.hand.friction
        ),
        Some(Failure::TouchedOtherOnApproach) => format!(
            "{}: object {} moved {:.1} mm",
            Failure::TouchedOtherOnApproach.phrase(),
            neighbour.unwrap_or(0),
            near * 1e3
        ),
        Some(Failure::KnockedNeighbour) => format!(
            "{}: object {} moved {:.1} cm",
            Failure::KnockedNeighbour.phrase(),
            neighbour.unwrap_or(0),
            far * 100.0
        ),
        Some(f @ (Failure::PushedWhileClosing | Failure::PushedOnApproach)) => format!(
            "{}: it moved {:.1} cm",
            f.phrase(),
            shift_on_close.max(pushed) * 100.0
        ),
        Some(f @ (Failure::SlippedOnLift | Failure::DroppedOnShake)) => {
            let (h, pads) = if *f == Failure::SlippedOnLift {
                (lifted, pads_after_lift)
            } else {
                (lifted_after_shake, pads_at_end)
            };
            if h < -0.05 {
                format!("{}: it fell off the table, {pads} pad(s) on it", f.phrase())
            } else {
                format!(
                    "{}: lifted {:.1} cm, {pads} pad(s) on it",
                    f.phrase(),
                    h * 100.0
                )
            }
        }
        Some(f) => format!(
            "{}: fingers closed to {:.1} mm",
            f.phrase(),
            closed_opening * 1e3
        ),
    };
    Ok(Trial {
        target: plan.target,
        held: failure.is_none(),
        failure,
        summary,
        shift_on_close_m: shift_on_close,
        lifted_m: lifted,
        lifted_after_shake_m: lifted_after_shake,
        clear_after_lift_m: clear_after_lift,
        clear_at_end_m: clear_at_end,
        neighbour_on_approach_m: near,
        neighbour_at_end_m: far,
        neighbour,
        pads_after_close,
        pads_after_lift,
        pads_at_end,
        closed_opening_m: closed_opening,
        friction: cfg.hand.friction,
        steps: run.steps,
        sim_s: run.steps as f64 * dt,
        wall_ms: clock.elapsed().as_secs_f64() * 1e3,
    })
}

/// The scene alone, compiled (no hand).
pub(crate) fn load_scene(layout: &SceneLayout) -> Result<Sim, PhysicsError> {
    load_text(&layout.text, "scene")
}

/// How far any object moves in `secs` of simulation with nothing touching it (the scene at
/// rest), and which: the largest displacement (m) and its object id.
pub fn rest_drift(layout: &SceneLayout, secs: f64) -> Result<(f64, u16), PhysicsError> {
    let mut sim = load_scene(layout)?;
    let n = layout.objects.len();
    if sim.nq() != 7 * n {
        return Err(PhysicsError::Model(format!(
            "{}: {} positions for {n} free objects",
            layout.path.display(),
            sim.nq()
        )));
    }
    let start = sim.qpos();
    let steps = (secs / timestep(&layout.text)).round() as usize;
    for _ in 0..steps {
        sim.step();
    }
    let end = sim.qpos();
    let mut worst = (0.0, layout.objects[0]);
    for i in 0..n {
        let d = (Vector3::new(end[7 * i], end[7 * i + 1], end[7 * i + 2])
            - Vector3::new(start[7 * i], start[7 * i + 1], start[7 * i + 2]))
        .norm();
        if d > worst.0 {
            worst = (d, layout.objects[i]);
        }
    }
    Ok(worst)
}
