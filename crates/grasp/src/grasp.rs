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

use crate::arm::ArmSamples;
use crate::candidates::{candidates_from, contact_patch, densify_target, Candidate};
use crate::error::GraspError;
use crate::hand::{
    approach_opening, free_fraction, hand_collides, HandModel, HandSamples, MAX_OPENING,
};
use crate::panda::{self, EndFrame, IkSolution, Joints};
use crate::scene::{Plane, SceneGeometry, TargetPoint};
pub use crate::types::{Grasp, GraspConfig};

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
    // The open hand swept back along the approach: fingers from the tips to where they were at
    // the pre-grasp, and the palm there.
    let sweep = (cfg.approach_sweep > 0.0).then(|| {
        HandSamples::new(
            &HandModel {
                finger_length: hand.finger_length + cfg.approach_sweep,
                ..hand.clone()
            },
            cfg.collision_margin,
        )
    });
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
        if let Some(sw) = &sweep {
            if hand_collides(
                scene,
                sw,
                opening,
                &c.world_from_tcp,
                cfg.table_clearance,
                None,
            ) {
                return Outcome::Collides;
            }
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
