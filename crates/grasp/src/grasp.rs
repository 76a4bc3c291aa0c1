//! The grasp planner: top-K parallel-jaw grasps for the Franka Hand on a grounded region.
//!
//! Antipodal sampling in the spirit of the grasp-point detection the paper's robot experiment
//! calls for (the paper hard-codes the object position and leaves automatic grasp points to
//! future work): the candidates of `candidates` (antipodal contact pairs, approach directions
//! around the closing axis, contact patch) are ranked by relevancy, antipodal quality,
//! top-down preference and patch, then the best are checked for collision of the hand model
//! of `hand` (palm, two fingers, wrist) with the scene and the table, and for reachability
//! by the Panda's inverse kinematics with the arm's links free; clearance joins the score.
//! [`plan_grasps_widened`] widens a target that gives no grasp to its surroundings.
//!
//! Hand frame = the Panda TCP frame (`panda::EndFrame::Tcp`): z is the approach direction
//! (out of the flange, toward the object), y the closing direction of the fingers.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::arm::{ArmModel, ArmSamples};
use crate::candidates::{candidates_from, contact_patch, densify_target, Candidate};
use crate::error::GraspError;
use crate::hand::{
    approach_opening, free_fraction, hand_collides, HandModel, HandSamples, MAX_OPENING,
};
use crate::panda::{self, EndFrame, IkOptions, IkSolution, Joints};
use crate::scene::{Plane, SceneGeometry, TargetPoint};

/// Grasp planner settings.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct GraspConfig {
    /// Number of grasps returned.
    pub top_k: usize,
    /// At most this many target points seed contact pairs (highest relevancy first).
    pub max_seed_points: usize,
    /// Approach directions sampled around each closing axis.
    pub approaches: usize,
    /// Closing directions tilted from a contact's inward normal by half the friction cone,
    /// tried besides the normal itself (and its horizontal part on side faces): 0 tries the
    /// normal only.
    pub closing_tilts: usize,
    /// When fewer target points than `max_seed_points` arrive, the surface of the scene within
    /// this distance of them (m) joins the target (see [`densify_target`]); 0 turns it off.
    pub densify_radius: f64,
    /// Lattice spacing of that surface (m).
    pub densify_spacing: f64,
    /// When the target yields no feasible grasp, the surface within this distance of it (m)
    /// joins the target and planning runs once more (0: off). A grounding that covers only
    /// the top of a low object (a banana, a toy airplane lying on the table: contact pairs
    /// across its top and the table, or across a wing) then also seeds pairs on its sides;
    /// the added points carry the relevancy of their nearest target point, so grasps near
    /// the grounding still rank first. [`plan_grasps_widened`] says when it was used.
    pub widen_radius: f64,
    /// Friction coefficient of the contacts (cone half-angle `atan(mu)`).
    pub friction: f64,
    /// Minimum object width between the contacts (m).
    pub min_width: f64,
    /// Extra opening beyond the object width when approaching (m), capped at 0.08; when the
    /// hand collides at that opening, the full 0.08 m is tried.
    pub opening_margin: f64,
    /// Step of the march through the occupancy to the far contact (m).
    pub march_step: f64,
    /// Target points are first moved along their normal onto the occupancy boundary, by at
    /// most this distance (m); points farther from it seed nothing. A grounding sampled on a
    /// surface that differs slightly from the occupancy's (σ1 iso-surface, another threshold,
    /// depth noise) still seeds contacts at the occupancy's own surface.
    pub surface_snap: f64,
    /// Fingertips must stay this far above the table (m).
    pub table_clearance: f64,
    /// Safety margin (m): the hand model is inflated by this much for the collision check, for
    /// a reconstruction that places surfaces a few millimetres off. 0 by default: the approach
    /// opening already leaves 1 cm on either side of the object, and on the grasp benchmark
    /// (seeds 0, 22-24) 2 mm and 4 mm lost two of 20 object grasps (a toy airplane, a box:
    /// floaters and a bumpy table slab close to them) and gained none.
    pub collision_margin: f64,
    /// Inflation of the hand model for the clearance score (m).
    pub clearance_margin: f64,
    /// Candidates (best first by the geometric score) passed to collision and IK checks.
    pub max_checked: usize,
    /// Score weight of relevancy (normalised over the target points).
    pub w_relevancy: f64,
    /// Score weight of antipodal quality.
    pub w_antipodal: f64,
    /// Score weight of the clearance.
    pub w_clearance: f64,
    /// Score weight of approaching from above.
    pub w_top_down: f64,
    /// Score weight of the contact patch (see `patch`).
    pub w_patch: f64,
    /// Finger pad size (m): across the finger (TCP x) and along it (TCP z), centred on the
    /// contact. The contact patch is the fraction of the pad that lies on the solid
    /// `patch_depth` inside the surface, the smaller of the two fingers'.
    pub pad: [f64; 2],
    /// Depth below the surface at which the pad's overlap with the solid is measured (m).
    pub patch_depth: f64,
    /// The TCP may slide up to this far (m) deeper along the approach, in
    /// [`DEEPEN_STEPS`](crate::candidates::DEEPEN_STEPS) steps, to the depth where the contact
    /// patch is largest: a pair found at the top of a wall (a bowl's rim, a box's top edge) is
    /// then held by the pads' middle instead of their edge (0: off). 6 mm gained grasps on ten
    /// held-out seeds, 12 mm lost some (docs/BENCHMARKS.md, "The grasp slid deeper").
    pub max_deepen: f64,
    /// Distances (m) the hand is pulled back along the approach when it collides at the
    /// contacts' depth, tried in order (0 first): a shallower grasp. At most about half the
    /// pad length, so the contacts stay on the pads.
    pub depth_backoffs: Vec<f64>,
    /// Candidates whose contact patch is below this fraction are dropped (a pinch on a thin
    /// edge or a sliver of the reconstruction).
    pub min_patch: f64,
    /// The arm's collision model (base to flange), checked at the grasp's joint solution and
    /// along the motion; an empty `capsules` list turns the check off.
    pub arm: ArmModel,
    /// Reject approaches whose direction points upward by more than this (dot with +z).
    pub max_upward_approach: f64,
    /// Inverse kinematics settings used for reachability.
    pub ik: IkOptions,
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            top_k: 5,
            max_seed_points: 400,
            approaches: 12,
            closing_tilts: 4,
            densify_radius: 0.01,
            densify_spacing: 0.004,
            widen_radius: 0.05,
            friction: 0.5,
            min_width: 0.004,
            opening_margin: 0.02,
            march_step: 0.001,
            surface_snap: 0.01,
            table_clearance: 0.005,
            collision_margin: 0.0,
            clearance_margin: 0.01,
            max_checked: 300,
            w_relevancy: 1.0,
            w_antipodal: 1.0,
            w_clearance: 0.5,
            w_top_down: 0.5,
            w_patch: 1.0,
            pad: [0.018, 0.02],
            patch_depth: 0.002,
            max_deepen: 0.006,
            min_patch: 0.15,
            depth_backoffs: vec![0.0, 0.004, 0.008],
            arm: ArmModel::default(),
            max_upward_approach: 0.2,
            ik: IkOptions {
                seeds: 12,
                ..IkOptions::default()
            },
        }
    }
}

/// One 6-DoF grasp.
#[derive(Clone, Debug, Serialize)]
pub struct Grasp {
    /// Pose of the hand TCP in the world.
    pub world_from_tcp: Isometry3<f64>,
    /// Pose of the hand TCP in the robot base (`panda_link0`).
    pub base_from_tcp: Isometry3<f64>,
    /// Object width between the contacts (m), what the hand closes to.
    pub width: f64,
    /// Finger opening on approach (m), at most 0.08.
    pub opening: f64,
    /// The two contacts (world).
    pub contacts: [Point3<f64>; 2],
    /// Total score (higher is better).
    pub score: f64,
    /// Normalised relevancy of the seeding point, in [0, 1].
    pub relevancy: f64,
    /// Antipodal quality in [0, 1] (1: both normals along the closing axis).
    pub antipodal: f64,
    /// Fraction of the inflated hand model's samples that are free, in [0, 1].
    pub clearance: f64,
    /// How much the approach points down, in [0, 1].
    pub top_down: f64,
    /// Contact patch in [0, 1]: the fraction of the finger pads on the solid (the smaller
    /// finger's); a pinch on a thin edge scores low.
    pub patch: f64,
    /// The arm configuration reaching it (collision-free for the arm model).
    pub ik: IkSolution,
}

/// Whether the hand of `c` clears the table (by `cfg.table_clearance`) at some depth back-off
/// and opening that the collision check tries: the table test of [`hand_collides`] on the
/// corners of the hand's boxes, which are among its sample points.
fn clears_table(hand: &HandModel, c: &Candidate, table: &Plane, cfg: &GraspConfig) -> bool {
    let nominal = approach_opening(c.width, cfg);
    cfg.depth_backoffs.iter().any(|&d| {
        let pose = c.world_from_tcp * Translation3::new(0.0, 0.0, -d);
        [nominal, MAX_OPENING]
            .into_iter()
            .filter(|&o| o >= nominal)
            .any(|o| {
                hand.boxes(o, cfg.collision_margin).iter().all(|b| {
                    (0..8).all(|k| {
                        let corner = Point3::new(
                            if k & 1 == 0 { b.min[0] } else { b.max[0] },
                            if k & 2 == 0 { b.min[1] } else { b.max[1] },
                            if k & 4 == 0 { b.min[2] } else { b.max[2] },
                        );
                        table.height(&(pose * corner)) >= cfg.table_clearance
                    })
                })
            })
    })
}

/// Seeds of the inverse kinematics tried when the first arm configuration collides: the ready
/// pose with the elbow swung to either side (another branch of the redundant arm).
fn arm_seeds() -> [Joints; 3] {
    let mut a = panda::Q_READY;
    a[0] -= 0.5;
    a[2] += 0.9;
    let mut b = panda::Q_READY;
    b[0] += 0.5;
    b[2] -= 0.9;
    [panda::Q_READY, a, b]
}

/// Plan the top-K grasps on `target` (world frame), collision-free with `scene` and its table
/// and reachable by the Panda mounted at `world_from_base`; best first.
pub fn plan_grasps(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    world_from_base: &Isometry3<f64>,
    hand: &HandModel,
    cfg: &GraspConfig,
) -> Result<Vec<Grasp>, GraspError> {
    plan_grasps_widened(scene, target, world_from_base, hand, cfg).map(|(g, _)| g)
}

/// [`plan_grasps`], also saying whether the target had to be widened by
/// [`GraspConfig::widen_radius`] (the error is the one of the target as given).
pub fn plan_grasps_widened(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    world_from_base: &Isometry3<f64>,
    hand: &HandModel,
    cfg: &GraspConfig,
) -> Result<(Vec<Grasp>, bool), GraspError> {
    if target.is_empty() {
        return Err(GraspError::NoTargetPoints);
    }
    let dense;
    let target = if target.len() < cfg.max_seed_points && cfg.densify_radius > 0.0 {
        dense = densify_target(scene, target, cfg, cfg.densify_radius);
        &dense[..]
    } else {
        target
    };
    let first = match plan_on(scene, target, world_from_base, hand, cfg) {
        Ok(g) => return Ok((g, false)),
        Err(e) => e,
    };
    if !(cfg.widen_radius > cfg.densify_radius && cfg.widen_radius.is_finite()) {
        return Err(first);
    }
    let wide = densify_target(scene, target, cfg, cfg.widen_radius);
    if wide.len() == target.len() {
        return Err(first);
    }
    plan_on(scene, &wide, world_from_base, hand, cfg)
        .map(|g| (g, true))
        .map_err(|_| first)
}

/// The planner proper on a target already densified.
fn plan_on(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    world_from_base: &Isometry3<f64>,
    hand: &HandModel,
    cfg: &GraspConfig,
) -> Result<Vec<Grasp>, GraspError> {
    let (rmin, rmax) = target
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
            (lo.min(t.relevancy), hi.max(t.relevancy))
        });
    let norm = |r: f64| {
        if rmax - rmin > 1e-12 {
            (r - rmin) / (rmax - rmin)
        } else {
            1.0
        }
    };
    let mut order: Vec<usize> = (0..target.len()).collect();
    order.sort_by(|&a, &b| target[b].relevancy.total_cmp(&target[a].relevancy));
    // Spread the seeds over the region: a stride through the relevancy ranking.
    let keep = (target.len() as f64 * 0.5)
        .ceil()
        .max(cfg.max_seed_points.min(target.len()) as f64) as usize;
    let pool = &order[..keep.min(order.len())];
    let stride = (pool.len() as f64 / cfg.max_seed_points.max(1) as f64).max(1.0);
    let seeds: Vec<usize> = (0..cfg.max_seed_points.min(pool.len()))
        .map(|i| pool[((i as f64 * stride) as usize).min(pool.len() - 1)])
        .collect();
    let mut cands: Vec<Candidate> = seeds
        .par_iter()
        .fold(Vec::new, |mut acc, &i| {
            candidates_from(
                scene,
                &target[i].position,
                norm(target[i].relevancy),
                cfg,
                &mut acc,
            );
            acc
        })
        .flatten()
        .collect();
    if cands.is_empty() {
        return Err(GraspError::NoContactPairs {
            seeds: seeds.len(),
            max_opening: MAX_OPENING,
        });
    }
    // The table part of the hand check, exact on the boxes' corners and cheap: candidates
    // whose hand reaches under the table at every depth and opening the check would try are
    // dropped before the best are chosen for the full check (a plate lying flat seeds hundreds
    // of pairs through itself, each with a finger under it, which would crowd out the pairs
    // across its edges).
    let before = cands.len();
    if let Some(table) = scene.table() {
        cands.retain(|c| clears_table(hand, c, &table, cfg));
    }
    let under_table = before - cands.len();
    if cands.is_empty() {
        return Err(GraspError::NoneFeasible {
            candidates: before,
            colliding: before,
            arm_colliding: 0,
            unreachable: 0,
        });
    }
    cands.sort_by(|a, b| b.pre_score.total_cmp(&a.pre_score));
    cands.truncate(cfg.max_checked);
    let base_from_world = world_from_base.inverse();
    let flip = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    let body = HandSamples::new(hand, cfg.collision_margin);
    let halo = HandSamples::new(hand, cfg.clearance_margin);
    let arm = ArmSamples::new(&cfg.arm);
    let seeds_ik = arm_seeds();
    enum Outcome {
        Collides,
        ArmCollides,
        Unreachable,
        Ok(Box<Grasp>),
    }
    let check = |c: &Candidate| -> Outcome {
        // The nominal opening first; when the fingers touch something there, the hand's full
        // opening (more room on both sides, for surfaces known only to a few millimetres);
        // then the same hand pulled back along the approach (a shallower grasp: an object
        // lying low on the table is held higher up, the fingertips clear of the table).
        let nominal = approach_opening(c.width, cfg);
        let Some((opening, world_from_tcp)) = cfg
            .depth_backoffs
            .iter()
            .map(|&d| c.world_from_tcp * Translation3::new(0.0, 0.0, -d))
            .flat_map(|pose| {
                [nominal, MAX_OPENING]
                    .into_iter()
                    .filter(move |&o| o >= nominal)
                    .map(move |o| (o, pose))
            })
            .find(|(o, pose)| !hand_collides(scene, &body, *o, pose, cfg.table_clearance, None))
        else {
            return Outcome::Collides;
        };
        let c = &Candidate {
            patch: if world_from_tcp == c.world_from_tcp {
                c.patch
            } else {
                contact_patch(
                    scene,
                    &world_from_tcp,
                    [&c.contacts[0], &c.contacts[1]],
                    cfg,
                )
            },
            world_from_tcp,
            ..*c
        };
        if c.patch < cfg.min_patch {
            return Outcome::Collides;
        }
        let clearance = free_fraction(
            scene,
            &halo,
            opening,
            &c.world_from_tcp,
            cfg.table_clearance,
        );
        // The hand is symmetric under a half turn about the approach: try both. When the
        // arm collides at a solution, other IK seeds (other branches) are tried.
        let mut best: Option<(Isometry3<f64>, IkSolution)> = None;
        let mut arm_hit = false;
        for pose in [c.world_from_tcp, c.world_from_tcp * flip] {
            let base_from_tcp = base_from_world * pose;
            for seed in &seeds_ik {
                let s = panda::ik(&base_from_tcp, EndFrame::Tcp, Some(seed), &cfg.ik);
                if !s.reachable {
                    // Every seed's search already ran through the same fallback seeds.
                    break;
                }
                if arm
                    .contact(scene, &s.q, world_from_base, cfg.table_clearance, None)
                    .is_some()
                {
                    arm_hit = true;
                    continue;
                }
                let cost = joint_distance(&s.q, &panda::Q_READY);
                if best
                    .as_ref()
                    .is_none_or(|(_, b)| cost < joint_distance(&b.q, &panda::Q_READY))
                {
                    best = Some((pose, s));
                }
                break;
            }
        }
        let Some((pose, ik)) = best else {
            return if arm_hit {
                Outcome::ArmCollides
            } else {
                Outcome::Unreachable
            };
        };
        Outcome::Ok(Box::new(Grasp {
            world_from_tcp: pose,
            base_from_tcp: base_from_world * pose,
            width: c.width,
            opening,
            contacts: c.contacts,
            score: c.pre_score + cfg.w_clearance * clearance,
            relevancy: c.relevancy,
            antipodal: c.antipodal,
            clearance,
            top_down: c.top_down,
            patch: c.patch,
            ik,
        }))
    };
    // Check in chunks, best geometric score first; stop once no remaining candidate can beat
    // the k-th feasible grasp (its final score is at most pre_score + w_clearance).
    let k = cfg.top_k.max(1);
    let (mut colliding, mut arm_colliding, mut unreachable, mut checked) =
        (under_table, 0, 0, under_table);
    let mut grasps: Vec<Grasp> = Vec::new();
    for chunk in cands.chunks(32) {
        if grasps.len() >= k {
            grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
            if chunk[0].pre_score + cfg.w_clearance.max(0.0) < grasps[k - 1].score {
                break;
            }
        }
        let outcomes: Vec<Outcome> = chunk.par_iter().map(&check).collect();
        checked += chunk.len();
        for o in outcomes {
            match o {
                Outcome::Collides => colliding += 1,
                Outcome::ArmCollides => arm_colliding += 1,
                Outcome::Unreachable => unreachable += 1,
                Outcome::Ok(g) => grasps.push(*g),
            }
        }
    }
    if grasps.is_empty() {
        return Err(GraspError::NoneFeasible {
            candidates: checked,
            colliding,
            arm_colliding,
            unreachable,
        });
    }
    grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
    grasps.truncate(cfg.top_k.max(1));
    Ok(grasps)
}

/// Largest absolute joint difference.
pub fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}
