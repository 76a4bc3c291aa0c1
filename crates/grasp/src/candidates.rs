//! Grasp candidates on a target region: antipodal contact pairs and the parallel-jaw poses
//! around them, before any collision or reachability check.
//!
//! Antipodal sampling: for each target surface point `p1` with outward normal `n1`, march
//! through the occupancy along `-n1` (and a few directions near it,
//! [`closing_directions`]) to the far side `p2`; when `|p2 - p1|` fits the hand's opening and
//! the closing axis lies inside the friction cone of both normals, the pair is a contact
//! pair (the two-finger force-closure condition of Nguyen, "Constructing force-closure
//! grasps", IJRR 7(3), 1988). An object lying on the table is closed across instead. Around
//! the closing axis, approach directions are sampled; each pose is slid deeper while that
//! puts more of the finger pads on the solid ([`deepen`], [`contact_patch`]) and pre-scored by
//! relevancy, antipodal quality, top-down preference and contact patch. [`densify_target`]
//! adds the surface around a sparse target so that it seeds pairs all over.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use crate::hand::MAX_OPENING;
use crate::scene::{object_solid, Plane, SceneGeometry, TargetPoint};
use crate::types::GraspConfig;

/// A grasp pose before the hand and arm checks, with its geometric scores.
#[derive(Clone, Copy)]
pub(crate) struct Candidate {
    pub(crate) world_from_tcp: Isometry3<f64>,
    pub(crate) width: f64,
    pub(crate) contacts: [Point3<f64>; 2],
    pub(crate) relevancy: f64,
    pub(crate) antipodal: f64,
    pub(crate) top_down: f64,
    pub(crate) patch: f64,
    pub(crate) pre_score: f64,
}

/// The TCP pose with approach `z` and closing axis `y` (orthonormalised) at `center`.
fn tcp_pose(center: &Point3<f64>, y: &Vector3<f64>, z: &Vector3<f64>) -> Isometry3<f64> {
    let x = y.cross(z).normalize();
    let z = x.cross(y).normalize();
    let rot = Rotation3::from_basis_unchecked(&[x, *y, z]);
    Isometry3::from_parts(
        Translation3::from(center.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Moves `p` along its outward normal `n` onto the occupancy boundary (the midpoint of the
/// last occupied and the first free step), at most `cfg.surface_snap` away.
fn snap_to_surface(
    scene: &dyn SceneGeometry,
    p: &Point3<f64>,
    n: &Vector3<f64>,
    cfg: &GraspConfig,
) -> Option<Point3<f64>> {
    let table = scene.table();
    let inside = object_solid(scene, table.as_ref(), cfg.table_clearance, p);
    // Inside: walk out along n until free; outside: walk in along -n until occupied.
    let dir = if inside { *n } else { -n };
    let steps = (cfg.surface_snap / cfg.march_step).ceil() as usize;
    (1..=steps.max(1)).find_map(|k| {
        let q = p + dir * (k as f64 * cfg.march_step);
        (object_solid(scene, table.as_ref(), cfg.table_clearance, &q) != inside)
            .then(|| p + dir * ((k as f64 - 0.5) * cfg.march_step))
    })
}

/// Pushes onto `out` the candidates seeded by the target point `p0` (its relevancy normalised
/// to `relevancy`): its contact pairs along the closing directions, or across the object when
/// the march runs into the table.
pub(crate) fn candidates_from(
    scene: &dyn SceneGeometry,
    p0: &Point3<f64>,
    relevancy: f64,
    cfg: &GraspConfig,
    out: &mut Vec<Candidate>,
) {
    let Some(n0) = scene.surface_normal(p0) else {
        return;
    };
    if n0.norm() < 0.5 {
        return;
    }
    let Some(p1) = snap_to_surface(scene, p0, &n0.normalize(), cfg) else {
        return;
    };
    let p1 = &p1;
    let Some(n1) = scene.surface_normal(p1) else {
        return;
    };
    if n1.norm() < 0.5 {
        return;
    }
    let a = -n1.normalize();
    // March inside the solid along a until it is left: the far contact. A surface known to a
    // voxel has noisy normals, and its chord along one of them may run into the table or
    // past the hand's opening: the other closing directions (see `closing_directions`) give
    // the same contact more chances; `push_pair` still checks both friction cones.
    let table = scene.table();
    for (k, a) in closing_directions(&a, cfg).into_iter().enumerate() {
        if k > 0 {
            if let March::Exit(p2) = march_through(scene, table.as_ref(), p1, &a, cfg) {
                push_pair(scene, p1, &p2, relevancy, cfg, out);
            }
        }
    }
    match march_through(scene, table.as_ref(), p1, &a, cfg) {
        March::Exit(p2) => push_pair(scene, p1, &p2, relevancy, cfg, out),
        March::Table(depth) => {
            // An object lying on the table, seen from above: the jaw cannot close through
            // it and the table. Close across it instead, at half its height under the
            // point, along directions perpendicular to the normal.
            if depth < 2.0 * cfg.table_clearance {
                return;
            }
            let mid = p1 + a * (0.5 * depth);
            let (u, v) = perpendicular_basis(&a);
            for i in 0..ACROSS_DIRECTIONS {
                let th = i as f64 / ACROSS_DIRECTIONS as f64 * std::f64::consts::PI;
                let d = u * th.cos() + v * th.sin();
                let (March::Exit(q1), March::Exit(q2)) = (
                    march_through(scene, table.as_ref(), &mid, &-d, cfg),
                    march_through(scene, table.as_ref(), &mid, &d, cfg),
                ) else {
                    continue;
                };
                push_pair(scene, &q1, &q2, relevancy, cfg, out);
            }
        }
        March::Nothing => {}
    }
}

/// The closing directions tried from one contact whose inward normal is `a` (unit): `a`
/// itself first, then, for a side face (`a` within 45 degrees of horizontal), `a` made
/// horizontal (an upright object is held across, and the approach from above stays free),
/// then `cfg.closing_tilts` directions tilted from `a` by half the friction cone.
fn closing_directions(a: &Vector3<f64>, cfg: &GraspConfig) -> Vec<Vector3<f64>> {
    let mut dirs = vec![*a];
    let flat = Vector3::new(a.x, a.y, 0.0);
    if a.z.abs() < std::f64::consts::FRAC_1_SQRT_2 && flat.norm() > 1e-6 {
        let flat = flat.normalize();
        if flat.dot(a) < 1.0 - 1e-6 {
            dirs.push(flat);
        }
    }
    let tilt = 0.5 * cfg.friction.atan();
    let (u, v) = perpendicular_basis(a);
    for i in 0..cfg.closing_tilts {
        let th = i as f64 / cfg.closing_tilts as f64 * std::f64::consts::TAU;
        let off = u * th.cos() + v * th.sin();
        dirs.push((a * tilt.cos() + off * tilt.sin()).normalize());
    }
    dirs
}

/// Two unit vectors perpendicular to the unit vector `a` and to each other.
fn perpendicular_basis(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if a.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let u = a.cross(&helper).normalize();
    (u, a.cross(&u).normalize())
}

/// Closing directions tried across an object lying on the table (half a turn).
const ACROSS_DIRECTIONS: usize = 8;

/// How a march through the solid ended.
enum March {
    /// Left the solid here (the far contact).
    Exit(Point3<f64>),
    /// Ran into the table after this distance inside the object.
    Table(f64),
    /// Not in a solid, or no exit within the hand's opening.
    Nothing,
}

/// Marches from `p` along `a` through the objects' solid until it is left. A start that is not
/// in the solid within three steps, a march that runs into the table, or one longer than the
/// hand's opening gives no exit.
fn march_through(
    scene: &dyn SceneGeometry,
    table: Option<&Plane>,
    p: &Point3<f64>,
    a: &Vector3<f64>,
    cfg: &GraspConfig,
) -> March {
    let max_steps = ((MAX_OPENING + 0.01) / cfg.march_step).ceil() as usize;
    let mut inside_seen = false;
    for k in 1..=max_steps {
        let q = p + a * (k as f64 * cfg.march_step);
        if object_solid(scene, table, cfg.table_clearance, &q) {
            inside_seen = true;
        } else if scene.occupied(&q) {
            // The object rests on the table: the jaw cannot close there.
            return March::Table(k as f64 * cfg.march_step);
        } else if inside_seen {
            return March::Exit(p + a * ((k as f64 - 0.5) * cfg.march_step));
        } else if k > 3 {
            return March::Nothing; // the normal does not point out of a solid here
        }
    }
    March::Nothing
}

/// The candidates of the contact pair `p1`, `p2` (the jaw closing from `p1` toward `p2`): width
/// and friction-cone checks on the surface normals there, then approach directions around the
/// closing axis, each with its contact patch.
fn push_pair(
    scene: &dyn SceneGeometry,
    p1: &Point3<f64>,
    p2: &Point3<f64>,
    relevancy: f64,
    cfg: &GraspConfig,
    out: &mut Vec<Candidate>,
) {
    let width = (p2 - p1).norm();
    if width < cfg.min_width || width > cfg.max_width.min(MAX_OPENING) {
        return;
    }
    let a = (p2 - p1) / width;
    let (Some(n1), Some(n2)) = (scene.surface_normal(p1), scene.surface_normal(p2)) else {
        return;
    };
    if n1.norm() < 0.5 || n2.norm() < 0.5 {
        return;
    }
    // Friction cone: the closing axis must lie within atan(mu) of both normals.
    let cone = cfg.friction.atan();
    let ang1 = (-n1.normalize()).dot(&a).clamp(-1.0, 1.0).acos();
    let ang2 = n2.normalize().dot(&a).clamp(-1.0, 1.0).acos();
    let worst = ang1.max(ang2);
    if worst > cone {
        return;
    }
    let antipodal = 1.0 - worst / cone;
    let center = Point3::from((p1.coords + p2.coords) * 0.5);
    // Approach directions perpendicular to the closing axis.
    let (u, v) = perpendicular_basis(&a);
    for i in 0..cfg.approaches {
        let th = i as f64 / cfg.approaches as f64 * std::f64::consts::TAU;
        let z = u * th.cos() + v * th.sin();
        if z.z > cfg.max_upward_approach {
            continue;
        }
        if !pads_on_surface(scene, p1, &a, &z, cone, cfg)
            || !pads_on_surface(scene, p2, &-a, &z, cone, cfg)
        {
            continue;
        }
        let top_down = (-z.z).max(0.0);
        let (pose, patch) = deepen(scene, &tcp_pose(&center, &a, &z), [p1, p2], cfg);
        if patch < cfg.min_patch {
            continue;
        }
        let pre_score = cfg.w_relevancy * relevancy
            + cfg.w_antipodal * antipodal
            + cfg.w_top_down * top_down
            + cfg.w_patch * patch;
        out.push(Candidate {
            world_from_tcp: pose,
            width,
            contacts: [*p1, *p2],
            relevancy,
            antipodal,
            top_down,
            patch,
            pre_score,
        });
    }
}

/// Whether the pad pressing at `contact` along `inward` (unit, the closing direction at this
/// contact), spanned by the TCP's `z` (approach) and `inward x z`, presses on a surface that
/// holds: at four points `cfg.pad_normal_offset` of the pad's size from the contact, where the
/// surface met along `inward` lies within 1.5 mm of the contact's plane or stands out of it
/// (the pad touches there), its outward normal must lie within `cone` of `-inward`. Where the
/// surface falls away (a cylinder's sides, the far side of an edge) the pad does not touch and
/// nothing is asked. A pad across an edge or a corner touches the other face there and fails,
/// so the pair's force closure holds over the pad and not only at one point (Nguyen 1988).
fn pads_on_surface(
    scene: &dyn SceneGeometry,
    contact: &Point3<f64>,
    inward: &Vector3<f64>,
    z: &Vector3<f64>,
    cone: f64,
    cfg: &GraspConfig,
) -> bool {
    if cfg.pad_normal_offset <= 0.0 {
        return true;
    }
    let x = inward.cross(z).normalize();
    let (dx, dz) = (
        cfg.pad_normal_offset * cfg.pad[0],
        cfg.pad_normal_offset * cfg.pad[1],
    );
    let (reach, touch) = (0.008, 0.0015);
    let steps = ((reach + touch) / cfg.march_step).ceil() as usize;
    let table = scene.table();
    [(dx, 0.0), (-dx, 0.0), (0.0, dz), (0.0, -dz)]
        .into_iter()
        .all(|(ox, oz)| {
            let start = contact + x * ox + z * oz - inward * reach;
            if object_solid(scene, table.as_ref(), cfg.table_clearance, &start) {
                return false; // a step under the pad, 8 mm proud of the contact
            }
            let hit = (1..=steps).find_map(|k| {
                let q = start + inward * (k as f64 * cfg.march_step);
                object_solid(scene, table.as_ref(), cfg.table_clearance, &q).then_some(q)
            });
            let Some(q) = hit else {
                return true; // the surface falls away: the pad does not touch here
            };
            scene.surface_normal(&q).is_some_and(|n| {
                n.norm() > 0.5 && (-n.normalize()).dot(inward).clamp(-1.0, 1.0).acos() <= cone
            })
        })
}

/// Depths tried between 0 and [`GraspConfig::max_deepen`] (the first at a third of it).
pub const DEEPEN_STEPS: usize = 3;

/// The grasp at `world_from_tcp` slid deeper along its approach (the TCP's z) by up to
/// [`GraspConfig::max_deepen`], to the depth of [`DEEPEN_STEPS`] with the largest
/// [`contact_patch`] (the shallowest of equals); returns the pose and its patch. A pair found
/// at the top edge of a wall has half the pad above it; a few millimetres deeper the pad's
/// middle holds the wall. The hand's collision check comes later and backs off as needed.
pub fn deepen(
    scene: &dyn SceneGeometry,
    world_from_tcp: &Isometry3<f64>,
    contacts: [&Point3<f64>; 2],
    cfg: &GraspConfig,
) -> (Isometry3<f64>, f64) {
    let mut best = (
        *world_from_tcp,
        contact_patch(scene, world_from_tcp, contacts, cfg),
    );
    if !(cfg.max_deepen > 0.0 && cfg.max_deepen.is_finite()) {
        return best;
    }
    let z = world_from_tcp.rotation * Vector3::z();
    for k in 1..=DEEPEN_STEPS {
        if best.1 >= 1.0 {
            break;
        }
        let d = cfg.max_deepen * k as f64 / DEEPEN_STEPS as f64;
        let deeper = Translation3::from(z * d) * world_from_tcp;
        let patch = contact_patch(scene, &deeper, contacts, cfg);
        if patch > best.1 {
            best = (deeper, patch);
        }
    }
    best
}

/// Samples per side of the pad lattice of [`contact_patch`].
const PAD_SAMPLES: usize = 6;

/// The contact patch of a grasp at `world_from_tcp` with contacts `[p1, p2]` (either order): for each contact, the pad (`cfg.pad`, spanned by the TCP's
/// x and z axes) is moved `cfg.patch_depth` into the solid along the closing axis and sampled
/// on a lattice; the patch is the smaller of the two occupied fractions, in [0, 1]. A flat face
/// under the whole pad gives 1; a rod or an edge as thin as a fifth of the pad about 0.2.
pub fn contact_patch(
    scene: &dyn SceneGeometry,
    world_from_tcp: &Isometry3<f64>,
    contacts: [&Point3<f64>; 2],
    cfg: &GraspConfig,
) -> f64 {
    let x = world_from_tcp.rotation * Vector3::x();
    let z = world_from_tcp.rotation * Vector3::z();
    let centre = world_from_tcp.translation.vector;
    let n = PAD_SAMPLES;
    let at = |i: usize| (i as f64 + 0.5) / n as f64 - 0.5;
    let mut worst: f64 = 1.0;
    for c in contacts {
        // The pad is fixed to the finger: centred at the TCP's depth along the approach, at
        // the contact's place across it; into the solid is toward the TCP across the jaw.
        let along = z * (centre - c.coords).dot(&z);
        let inward = centre - c.coords - along;
        let len = inward.norm();
        if len < 1e-9 {
            return 0.0;
        }
        let base = c + along + inward * (cfg.patch_depth.min(len) / len);
        let mut hits = 0usize;
        for i in 0..n {
            for j in 0..n {
                let p = base + x * (at(i) * cfg.pad[0]) + z * (at(j) * cfg.pad[1]);
                if scene.occupied(&p) {
                    hits += 1;
                }
            }
        }
        worst = worst.min(hits as f64 / (n * n) as f64);
    }
    worst
}

/// `target` plus the surface points of `scene` (occupied, with a free neighbour one
/// `cfg.densify_spacing` away) on a lattice of that spacing within `radius` of a
/// target point, each with the relevancy of its nearest target point. (Keeping the lattice
/// inside the target's bounding box instead lost one part grasp of 12 and the red mug on one
/// of three captured fields: `clipgrasp bench grasp`, docs/BENCHMARKS.md.) A grounding sampled
/// sparsely (a few dozen points) then seeds contact pairs all over its surface.
pub fn densify_target(
    scene: &dyn SceneGeometry,
    target: &[TargetPoint],
    cfg: &GraspConfig,
    radius: f64,
) -> Vec<TargetPoint> {
    let (h, r) = (cfg.densify_spacing, radius);
    let usable = |v: f64| v.is_finite() && v > 0.0;
    if target.is_empty() || !usable(h) || !usable(r) {
        return target.to_vec();
    }
    let (mut lo, mut hi) = (target[0].position, target[0].position);
    for t in target {
        for k in 0..3 {
            lo[k] = lo[k].min(t.position[k] - r);
            hi[k] = hi[k].max(t.position[k] + r);
        }
    }
    let n: [usize; 3] = std::array::from_fn(|k| ((hi[k] - lo[k]) / h).floor() as usize + 1);
    // Guard against a target spread over metres: at most about 2 million lattice points.
    if n.iter().map(|&v| v as f64).product::<f64>() > 2.0e6 {
        return target.to_vec();
    }
    let table = scene.table();
    let solid = |p: &Point3<f64>| object_solid(scene, table.as_ref(), cfg.table_clearance, p);
    let steps = [
        Vector3::x() * h,
        -Vector3::x() * h,
        Vector3::y() * h,
        -Vector3::y() * h,
        Vector3::z() * h,
        -Vector3::z() * h,
    ];
    let r2 = r * r;
    let added: Vec<TargetPoint> = (0..n[0])
        .into_par_iter()
        .flat_map_iter(|i| {
            let mut out = Vec::new();
            for j in 0..n[1] {
                for k in 0..n[2] {
                    let p = lo + Vector3::new(i as f64, j as f64, k as f64) * h;
                    // The cheap test first: most lattice points are empty space.
                    if !solid(&p) {
                        continue;
                    }
                    let nearest = target
                        .iter()
                        .map(|t| ((t.position - p).norm_squared(), t.relevancy))
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    let Some((d2, relevancy)) = nearest else {
                        continue;
                    };
                    if d2 > r2 || steps.iter().all(|s| solid(&(p + s))) {
                        continue;
                    }
                    out.push(TargetPoint {
                        position: p,
                        relevancy,
                    });
                }
            }
            out
        })
        .collect();
    let mut all = target.to_vec();
    all.extend(added);
    all
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Solid below z = 0, nothing else.
    struct HalfSpace;
    impl SceneGeometry for HalfSpace {
        fn occupied(&self, p: &Point3<f64>) -> bool {
            p.z < 0.0
        }
        fn surface_normal(&self, _p: &Point3<f64>) -> Option<Vector3<f64>> {
            Some(Vector3::z())
        }
    }

    #[test]
    fn densify_adds_the_surface_layer_within_the_radius() {
        let cfg = GraspConfig {
            densify_spacing: 0.004,
            ..GraspConfig::default()
        };
        let target = [TargetPoint {
            position: Point3::origin(),
            relevancy: 0.7,
        }];
        // Lattice from -9 mm in steps of 4 mm: -9, -5, -1, 3, 7 mm per axis. Solid with a free
        // neighbour: the layer z = -1 mm. Within 9 mm of the origin there: x^2 + y^2 <= 80
        // mm^2 with x, y in {-5, -1, 3, 7} (not -9: 81 + 1 > 81), all 16 pairs but (7, 7): 15.
        let d = densify_target(&HalfSpace, &target, &cfg, 0.009);
        assert_eq!(d.len(), 1 + 15);
        for t in &d[1..] {
            assert!((t.position.z + 0.001).abs() < 1e-12, "{:?}", t.position);
            assert_eq!(t.relevancy, 0.7);
        }
        // Turned off: the target alone.
        assert_eq!(densify_target(&HalfSpace, &target, &cfg, 0.0).len(), 1);
    }

    #[test]
    fn closing_directions_are_the_normal_its_horizontal_part_and_tilts() {
        let cfg = GraspConfig::default();
        let tilt = 0.5 * cfg.friction.atan();
        // A side face whose inward normal points 30 deg below the horizontal, along +x.
        let a = Vector3::new(30f64.to_radians().cos(), 0.0, -30f64.to_radians().sin());
        let d = closing_directions(&a, &cfg);
        assert_eq!(d.len(), 2 + cfg.closing_tilts);
        assert!((d[0] - a).norm() < 1e-12);
        assert!((d[1] - Vector3::x()).norm() < 1e-12, "{:?}", d[1]);
        for t in &d[2..] {
            assert!((t.norm() - 1.0).abs() < 1e-12);
            assert!((t.dot(&a).acos() - tilt).abs() < 1e-9);
        }
        // A top face (normal straight down): no horizontal part, the tilts only.
        let down = -Vector3::z();
        assert_eq!(closing_directions(&down, &cfg).len(), 1 + cfg.closing_tilts);
        // Already horizontal: not repeated.
        assert_eq!(
            closing_directions(
                &Vector3::y(),
                &GraspConfig {
                    closing_tilts: 0,
                    ..cfg.clone()
                }
            )
            .len(),
            1
        );
    }
}
