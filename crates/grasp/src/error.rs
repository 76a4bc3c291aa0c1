//! The grasp crate's one error type ([`GraspError`]): each variant carries the file, key,
//! shape or value at fault, so that its message reads as one line. The ground-truth checks
//! of `clipgrasp-eval` keep their own (`EvalError`).

use std::path::PathBuf;

/// Why a stage of the grasp crate did not finish: a calibration, hand-eye or `grasp.json`
/// file that cannot be used, a transform or scene that is malformed, a field scene that
/// cannot be built, or no grasp, motion, pick or scan for the request.
#[derive(Debug, thiserror::Error)]
pub enum GraspError {
    // --- Calibration files (`frames`).
    /// The calibration file could not be read.
    #[error("cannot read calibration {path}: {cause}")]
    CalibrationRead {
        /// File at fault.
        path: PathBuf,
        /// Underlying error.
        cause: std::io::Error,
    },
    /// The calibration file is not valid JSON.
    #[error("calibration {path} is not valid JSON: {cause}")]
    CalibrationJson {
        /// File at fault.
        path: PathBuf,
        /// Underlying error.
        cause: serde_json::Error,
    },
    /// A required transform is absent from the calibration.
    #[error("calibration {path} has no `{key}` (top level or under `calibration`)")]
    CalibrationMissing {
        /// File at fault.
        path: PathBuf,
        /// Missing key.
        key: &'static str,
    },
    /// A transform of the calibration is malformed.
    #[error("calibration {path}: `{key}` {reason}")]
    CalibrationBad {
        /// File at fault.
        path: PathBuf,
        /// Key of the transform.
        key: &'static str,
        /// What is wrong with it.
        reason: String,
    },

    // --- Similarity transforms (`frames`): the messages complete "`key` ...".
    /// A homogeneous matrix has a non-finite entry.
    #[error("has a non-finite entry")]
    NonFiniteMatrix,
    /// A homogeneous matrix whose last row is not `[0, 0, 0, 1]`.
    #[error("last row is {last:?}, expected [0, 0, 0, 1]")]
    BadLastRow {
        /// The last row.
        last: [f64; 4],
    },
    /// A homogeneous matrix whose 3x3 block does not have a positive determinant.
    #[error("3x3 block has determinant {det}, expected a positive scale cubed")]
    BadDeterminant {
        /// Determinant of the 3x3 block.
        det: f64,
    },
    /// A homogeneous matrix whose 3x3 block is not a rotation times a scale.
    #[error("3x3 block is not a scaled rotation (|R^T R - I| = {ortho:.2e})")]
    NotScaledRotation {
        /// Largest entry of `|R^T R - I|` (NaN when the entries overflow).
        ortho: f64,
    },
    /// The scale of a parts-form transform is not a positive number.
    #[error("scale {scale} is not a positive number")]
    BadScale {
        /// The scale given.
        scale: f64,
    },
    /// The rotation or translation of a parts-form transform is not usable.
    #[error("rotation {rotation_xyzw:?} / translation {translation:?} is not usable")]
    BadParts {
        /// The quaternion given (x y z w).
        rotation_xyzw: [f64; 4],
        /// The translation given.
        translation: [f64; 3],
    },
    /// A pose is in none of the transform forms (`rigid_from_json`).
    #[error(
        "is {value}, neither {{\"matrix\": 4x4}}, a 4x4 array nor {{\"rotation_xyzw\", \"translation\"}}"
    )]
    NotAPose {
        /// The value, abbreviated to 60 characters.
        value: String,
    },
    /// A camera or flange pose with a scale (`rigid_from_json`).
    #[error("has scale {scale}, a camera or flange pose must be rigid (scale 1 within 1e-6)")]
    NotRigid {
        /// Its scale.
        scale: f64,
    },

    // --- Analytic scenes (`scene`).
    /// A shape with a non-positive or non-finite size.
    #[error("shape {index} ({shape}) has a non-positive or non-finite size")]
    BadShape {
        /// Index of the shape.
        index: usize,
        /// The shape as written (`Debug` of `scene::Shape`).
        shape: String,
    },
    /// The table height is not finite.
    #[error("table_z is not finite")]
    TableNotFinite {
        /// The height given.
        table_z: f64,
    },
    /// The names do not match the shapes one for one.
    #[error("{names} names for {shapes} shapes")]
    NameCount {
        /// Names given.
        names: usize,
        /// Shapes given.
        shapes: usize,
    },
    /// A ground-truth query has no words to match.
    #[error("query {query:?} has no words")]
    QueryNoWords {
        /// The query.
        query: String,
    },
    /// No shape's name shares a word with a ground-truth query.
    #[error("no object matches {query:?} (known: {})", known.join(", "))]
    NoMatch {
        /// The query.
        query: String,
        /// The names of the scene.
        known: Vec<String>,
    },
    /// Several shapes' names match a ground-truth query equally well.
    #[error("query {query:?} is ambiguous between {}", names.join(", "))]
    Ambiguous {
        /// The query.
        query: String,
        /// The names that tie.
        names: Vec<String>,
    },

    // --- The radiance field as scene geometry (`field_scene`).
    /// The threshold is not a probability.
    #[error("alpha_threshold {0} must lie strictly between 0 and 1")]
    BadThreshold(f32),
    /// The normal step is not positive.
    #[error("normal_step_voxels {0} must be a positive number")]
    BadNormalStep(f32),
    /// The field's grid is unusable.
    #[error("the radiance field's grid {res:?} (voxel {voxel}) is not usable")]
    BadGrid {
        /// Points per axis.
        res: [usize; 3],
        /// Voxel size.
        voxel: f32,
    },
    /// The table source is `calibration` but the calibration has no `table_height`.
    #[error("table source is `calibration` but the calibration has no table_height")]
    NoCalibratedTable,

    // --- Grasp candidates (`grasp`).
    /// The target region is empty.
    #[error("the target region has no points")]
    NoTargetPoints,
    /// No antipodal contact pair fits the hand.
    #[error("no antipodal contact pair within {max_opening} m among {seeds} target points")]
    NoContactPairs {
        /// Target points tried.
        seeds: usize,
        /// The hand's opening (m).
        max_opening: f64,
    },
    /// Every candidate collides or is out of reach.
    #[error("{candidates} candidates, none collision-free and reachable ({colliding} collide, {arm_colliding} reachable only with the arm in collision, {unreachable} unreachable)")]
    NoneFeasible {
        /// Candidates checked.
        candidates: usize,
        /// How many collided (the hand).
        colliding: usize,
        /// How many had a free hand and joint solutions, all with the arm in collision.
        arm_colliding: usize,
        /// How many were collision-free but unreachable.
        unreachable: usize,
    },

    // --- Motions (`motion`).
    /// A Cartesian sample of a motion has no IK solution.
    #[error("{segment}: pose {step}/{steps} is unreachable (error {position_error_m:.4} m)")]
    Unreachable {
        /// Segment name.
        segment: &'static str,
        /// Sample index.
        step: usize,
        /// Samples in the segment.
        steps: usize,
        /// Position error of the best IK attempt.
        position_error_m: f64,
    },
    /// The IK jumped branches between samples of a motion.
    #[error("{segment}: joint jump of {jump:.3} rad between samples")]
    Discontinuous {
        /// Segment name.
        segment: &'static str,
        /// Largest joint jump.
        jump: f64,
    },
    /// The hand hits something on a motion.
    #[error("{segment}: the hand collides at {position:?} (world)")]
    Collision {
        /// Segment name.
        segment: &'static str,
        /// TCP position at the collision (world).
        position: [f64; 3],
    },
    /// A link of the arm hits the scene or the table on a path sample.
    #[error("{segment}: the arm's {link} hits {what} at ({:.3}, {:.3}, {:.3})", position[0], position[1], position[2])]
    ArmCollision {
        /// Segment name.
        segment: &'static str,
        /// The capsule of the arm model.
        link: String,
        /// "the table" or "the scene".
        what: &'static str,
        /// The colliding sample (world).
        position: [f64; 3],
    },

    // --- Picks (`pick`).
    /// Grasps exist but none has a feasible motion; the reason of the best one.
    #[error("{grasps} grasps, none with a feasible motion; best: {first}")]
    NoFeasibleMotion {
        /// Grasps tried.
        grasps: usize,
        /// Motion error of the best grasp.
        first: Box<GraspError>,
    },

    // --- `grasp.json` (`plan`).
    /// The plan file could not be read.
    #[error("cannot read {}: {cause}", path.display())]
    PlanRead {
        /// File at fault.
        path: PathBuf,
        /// Underlying error.
        cause: std::io::Error,
    },
    /// The plan file is not a valid `grasp.json`.
    #[error("{} is not a valid grasp.json: {cause}", path.display())]
    PlanJson {
        /// File at fault.
        path: PathBuf,
        /// Underlying error.
        cause: serde_json::Error,
    },
    /// The plan's `chosen` index is out of range.
    #[error("{}: `chosen` is {chosen} but there are {grasps} grasps", path.display())]
    PlanChosen {
        /// File at fault.
        path: PathBuf,
        /// The index given.
        chosen: usize,
        /// Grasps in the file.
        grasps: usize,
    },

    // --- Scans (`scan`).
    /// A scan setting is unusable.
    #[error("scan: {reason}")]
    BadScanConfig {
        /// What is wrong.
        reason: String,
    },
    /// No camera position at `radius` from the scan target is within the arm's reach.
    #[error(
        "scan target ({:.3}, {:.3}, {:.3}) (base frame) is out of reach: cameras at {radius_m} m \
         from it put the flange at least {flange_distance_m:.3} m from the shoulder, the arm \
         reaches {reach_m:.3} m", target_base[0], target_base[1], target_base[2]
    )]
    ScanOutOfReach {
        /// The target in the base frame.
        target_base: [f64; 3],
        /// The camera distance asked for (m).
        radius_m: f64,
        /// Lower bound on the shoulder-to-flange distance of any view (m).
        flange_distance_m: f64,
        /// Longest shoulder-to-flange distance of the Panda (m).
        reach_m: f64,
    },
    /// Every scan candidate was unreachable, hit the table or could not be connected.
    #[error(
        "scan: no view of the target can be planned ({candidates} candidates: {unreachable} \
         unreachable, {colliding} hitting the table, {unconnected} not connectable)"
    )]
    NoScanView {
        /// Candidates tried.
        candidates: usize,
        /// Candidates with no IK solution.
        unreachable: usize,
        /// Candidates whose solutions all hit the table.
        colliding: usize,
        /// Selected views no collision-free segment reached.
        unconnected: usize,
    },

    // --- Hand-eye files (`handeye`).
    /// The hand-eye (or pairs) file could not be read.
    #[error("cannot read hand-eye file {path}: {cause}")]
    HandEyeRead {
        /// File at fault.
        path: PathBuf,
        /// Underlying error.
        cause: std::io::Error,
    },
    /// The hand-eye file is not valid JSON (NaN and Infinity are not JSON either).
    #[error("hand-eye file {path} is not valid JSON: {cause}")]
    HandEyeJson {
        /// File at fault.
        path: PathBuf,
        /// Underlying error.
        cause: serde_json::Error,
    },
    /// A required key of the hand-eye file is absent.
    #[error("hand-eye file {path} has no `{key}`")]
    HandEyeMissing {
        /// File at fault.
        path: PathBuf,
        /// Missing key (`flange_from_camera`, `pairs[3].target_from_camera`).
        key: String,
    },
    /// A value of the hand-eye file is malformed.
    #[error("hand-eye file {path}: `{key}` {reason}")]
    HandEyeBad {
        /// File at fault.
        path: PathBuf,
        /// Key of the value.
        key: String,
        /// What is wrong with it.
        reason: String,
    },

    // --- The hand-eye solver (`handeye`, `solve_hand_eye`).
    /// Fewer than `min` (`handeye::MIN_POSES`) poses.
    #[error("hand-eye needs at least {min} poses, got {poses}")]
    TooFewPoses {
        /// Poses given.
        poses: usize,
        /// Poses needed.
        min: usize,
    },
    /// A hand-eye pose has a non-finite entry.
    #[error("hand-eye pose {index} has a non-finite entry")]
    NonFinitePose {
        /// Index of the pair.
        index: usize,
    },
    /// The hand-eye rotation is not observable: the relative rotations are (nearly) about one
    /// axis, or do not rotate at all.
    #[error(
        "hand-eye rotation is not observable: the relative rotations (largest {largest_deg:.2} deg) \
         are about one axis (spread {spread_deg:.2} deg, need {min_spread_deg} deg); \
         record poses that also turn the wrist about other axes"
    )]
    Degenerate {
        /// Spread of the rotation axes (degrees).
        spread_deg: f64,
        /// The spread needed (`handeye::MIN_AXIS_SPREAD_DEG`).
        min_spread_deg: f64,
        /// Largest relative rotation (degrees).
        largest_deg: f64,
    },
}
