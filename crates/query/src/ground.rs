//! 3D grounding on a surface point cloud: score every point, keep the relevant ones, cluster
//! them, and describe each cluster by its centroid and oriented box, in the world frame of the
//! run. The result is [`Grounding`], written as `grounding.json`: the contract with the grasp
//! stage (ARCHITECTURE.md, "Grounding result"). It is the one type of that file: the query
//! stage writes it, the grasp stage (through the pipeline) and the ground-truth tools read and
//! write the same type. Reading is lenient where a hand-written file may leave things out
//! (negatives, timings, the relevancy range, `best`).
//!
//! Kept points: relevancy at least `keep` of the way from the cloud's minimum to its maximum
//! (relative, so raw cosines and LERF scores are treated alike). Clusters: connected
//! components of the kept points over a grid of cells of side `cluster_cell` (26-neighbours),
//! scored by their best relevancy, best first.

use std::collections::{HashMap, HashSet};

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::QueryError;
use crate::relevancy::Score;
use clipgrasp_field::Opacity;

/// Knobs of grounding (serde defaults; all lengths in world units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GroundParams {
    /// Relative relevancy threshold of the kept points, in `[0, 1]`.
    pub keep: f32,
    /// Cell side of the clustering grid; 0 = three merge cells of the surface cloud.
    pub cluster_cell: f32,
    /// Clusters with fewer points are dropped (unless none is larger).
    pub min_cluster_points: usize,
    /// At most this many kept points are written to `points` (the best ones).
    pub max_points: usize,
    /// Surface points lower than this above the support plane (the table, where the cloud has
    /// one: [`crate::fit_support_plane`]) are not scored; 0 = the clearance of
    /// [`crate::SupportPlane::clearance`] (from how rough the table was reconstructed), at
    /// least one merge cell of the surface cloud.
    pub support_clearance: f32,
    /// Score the support plane's points too (a query about the table itself).
    pub keep_support: bool,
}

impl Default for GroundParams {
    fn default() -> Self {
        Self {
            keep: 0.8,
            cluster_cell: 0.0,
            min_cluster_points: 3,
            max_points: 20_000,
            support_clearance: 0.0,
            keep_support: false,
        }
    }
}

/// Oriented box: centre, three unit axes (rows), half extents along them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObbOut {
    pub center: [f32; 3],
    pub axes: [[f32; 3]; 3],
    pub half_extents: [f32; 3],
}

impl ObbOut {
    /// Whether `p` lies within the box grown by `margin` (computed in f64).
    pub fn contains(&self, p: [f32; 3], margin: f64) -> bool {
        let d: [f64; 3] = std::array::from_fn(|k| p[k] as f64 - self.center[k] as f64);
        (0..3).all(|k| {
            let a = self.axes[k];
            let along = a[0] as f64 * d[0] + a[1] as f64 * d[1] + a[2] as f64 * d[2];
            along.abs() <= self.half_extents[k] as f64 + margin
        })
    }
}

/// One cluster of the grounded region.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClusterOut {
    pub centroid: [f32; 3],
    /// Best relevancy in the cluster.
    #[serde(default)]
    pub score: f32,
    /// Mean relevancy of its points.
    #[serde(default)]
    pub mean_score: f32,
    #[serde(default)]
    pub points: usize,
    pub obb: ObbOut,
}

/// The most relevant surface point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestPoint {
    pub point: [f32; 3],
    pub relevancy: f32,
}

/// Timings in milliseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Embedding the texts.
    pub text: f64,
    /// Scoring, thresholding and clustering.
    pub ground: f64,
}

/// Where a ground-truth grounding's points came from (`clipgrasp grasp-gt grounding`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthSource {
    /// Object id in `scene.json`.
    pub object: u16,
    /// Part name, for a part.
    pub part: Option<String>,
    /// Views whose depth pixels were back-projected.
    pub views: usize,
    /// Pixels of the target seen in them (before subsampling).
    pub pixels_seen: usize,
}

fn world() -> String {
    "world".into()
}

/// `grounding.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grounding {
    #[serde(default)]
    pub query: String,
    #[serde(default)]
    pub minus: Option<String>,
    #[serde(default)]
    pub negatives: Vec<String>,
    /// The relevancy score; `None` (null) for a grounding not scored by a feature field.
    #[serde(default)]
    pub score: Option<Score>,
    /// The opacity the features were rendered under; `None` (null) likewise.
    #[serde(default)]
    pub opacity: Option<Opacity>,
    /// Always "world": the run's frame.
    #[serde(default = "world")]
    pub frame: String,
    #[serde(default)]
    pub best: Option<BestPoint>,
    /// Best first.
    #[serde(default)]
    pub clusters: Vec<ClusterOut>,
    /// Kept points `[x, y, z, relevancy]`, best first.
    #[serde(default)]
    pub points: Vec<[f32; 4]>,
    /// Minimum and maximum relevancy over the surface cloud.
    #[serde(default)]
    pub relevancy_range: [f32; 2],
    /// Points of the surface cloud scored.
    #[serde(default)]
    pub surface_points: usize,
    #[serde(default)]
    pub timing_ms: Timing,
    /// Set for a ground-truth grounding.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<GroundTruthSource>,
    /// The feature level scored, for a run with several.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<LevelChoice>,
    /// The object an object-conditioned query was scored within.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub within: Option<WithinOut>,
    /// The support plane whose points were not scored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support: Option<SupportOut>,
}

/// The support plane left out of a grounding.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SupportOut {
    pub plane: crate::SupportPlane,
    /// Points lower than this above the plane were not scored.
    pub clearance: f32,
    /// How many surface points that was.
    pub dropped: usize,
}

/// Which feature level a grounding scored, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelChoice {
    pub index: usize,
    pub name: String,
    /// Forced by the request (`--level`) rather than chosen.
    pub forced: bool,
    /// Highest relevancy at each level (null: not scored).
    pub max_relevancy: Vec<Option<f32>>,
}

/// The object of an object-conditioned query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WithinOut {
    pub text: String,
    /// The box of its best cluster: points inside it (with a 1 cm margin) were scored.
    pub obb: Option<ObbOut>,
    pub best: Option<BestPoint>,
}

impl Grounding {
    /// Parses `grounding.json` text; `path` names the source in errors.
    pub fn from_json_str(text: &str, path: &std::path::Path) -> Result<Self, QueryError> {
        let g: Grounding =
            serde_json::from_str(text).map_err(|cause| QueryError::GroundingJson {
                path: path.to_path_buf(),
                cause,
            })?;
        if let Some(p) = g.points.iter().find(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(QueryError::GroundingNotFinite {
                path: path.to_path_buf(),
                point: *p,
            });
        }
        Ok(g)
    }

    /// Reads a `grounding.json`.
    pub fn load(path: &std::path::Path) -> Result<Self, QueryError> {
        let text = std::fs::read_to_string(path).map_err(|cause| QueryError::GroundingRead {
            path: path.to_path_buf(),
            cause,
        })?;
        Self::from_json_str(&text, path)
    }

    /// The points to act on, in the run's frame: those of the best cluster that lie inside
    /// its box grown by `margin` (all points when there is no cluster).
    pub fn target_points(&self, margin: f64) -> impl Iterator<Item = [f32; 4]> + '_ {
        let obb = self.clusters.first().map(|c| &c.obb);
        self.points
            .iter()
            .filter(move |p| obb.is_none_or(|b| b.contains([p[0], p[1], p[2]], margin)))
            .copied()
    }
}

/// What [`ground_points`] returns besides the clusters: the keep mask and range.
#[derive(Clone, Debug)]
pub struct Grounded {
    pub clusters: Vec<ClusterOut>,
    pub best: Option<BestPoint>,
    pub kept: Vec<u32>,
    pub range: [f32; 2],
}

/// Relative threshold: the score at fraction `keep` between `lo` and `hi`.
pub fn threshold(range: [f32; 2], keep: f32) -> f32 {
    range[0] + keep.clamp(0.0, 1.0) * (range[1] - range[0])
}

/// Grounds scored points: keeps, clusters, boxes. `points` and `scores` have the same length.
pub fn ground_points(
    points: &[[f32; 3]],
    scores: &[f32],
    params: &GroundParams,
    default_cell: f32,
) -> Grounded {
    let mut range = [f32::INFINITY, f32::NEG_INFINITY];
    let mut best: Option<usize> = None;
    for (i, &s) in scores.iter().enumerate() {
        if !s.is_finite() {
            continue;
        }
        range[0] = range[0].min(s);
        range[1] = range[1].max(s);
        if best.is_none_or(|b| s > scores[b]) {
            best = Some(i);
        }
    }
    let Some(best) = best else {
        return Grounded {
            clusters: vec![],
            best: None,
            kept: vec![],
            range: [0.0, 0.0],
        };
    };
    let thr = threshold(range, params.keep);
    let kept: Vec<u32> = (0..scores.len() as u32)
        .filter(|&i| scores[i as usize] >= thr && scores[i as usize].is_finite())
        .collect();
    let cell = if params.cluster_cell > 0.0 {
        params.cluster_cell
    } else {
        default_cell.max(1e-6)
    };
    let grid = CellGrid::new(points, kept.iter().copied(), cell);
    // Connected components of occupied cells (26-neighbourhood).
    let mut seen: HashSet<[i32; 3]> = HashSet::new();
    let mut comps: Vec<Vec<u32>> = Vec::new();
    let mut keys: Vec<[i32; 3]> = grid.cells.keys().copied().collect();
    keys.sort_unstable();
    for seed in keys {
        if !seen.contains(&seed) {
            comps.push(grid.flood([seed], &mut seen));
        }
    }
    let largest = comps.iter().map(Vec::len).max().unwrap_or(0);
    let min_pts = params.min_cluster_points.min(largest);
    let mut clusters: Vec<ClusterOut> = comps
        .iter()
        .filter(|m| m.len() >= min_pts)
        .map(|m| cluster(points, scores, m))
        .collect();
    clusters.sort_by(|a, b| b.score.total_cmp(&a.score).then(b.points.cmp(&a.points)));
    Grounded {
        clusters,
        best: Some(BestPoint {
            point: points[best],
            relevancy: scores[best],
        }),
        kept,
        range,
    }
}

/// Points hashed into cubic cells of side `cell`.
struct CellGrid {
    cell: f32,
    cells: HashMap<[i32; 3], Vec<u32>>,
}

impl CellGrid {
    /// The cells of the points `members` (indices into `points`).
    fn new(points: &[[f32; 3]], members: impl Iterator<Item = u32>, cell: f32) -> Self {
        let mut g = Self {
            cell,
            cells: HashMap::new(),
        };
        for i in members {
            let k = g.key(&points[i as usize]);
            g.cells.entry(k).or_default().push(i);
        }
        g
    }

    fn key(&self, p: &[f32; 3]) -> [i32; 3] {
        p.map(|v| (v / self.cell).floor() as i32)
    }

    /// The points of every occupied cell reached from the occupied cells of `starts` through
    /// occupied cells (26-neighbourhood), skipping and marking the cells in `seen`.
    fn flood(
        &self,
        starts: impl IntoIterator<Item = [i32; 3]>,
        seen: &mut HashSet<[i32; 3]>,
    ) -> Vec<u32> {
        let mut stack: Vec<[i32; 3]> = starts
            .into_iter()
            .filter(|k| self.cells.contains_key(k) && seen.insert(*k))
            .collect();
        let mut members = Vec::new();
        while let Some(c) = stack.pop() {
            members.extend_from_slice(&self.cells[&c]);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let n = [c[0] + dx, c[1] + dy, c[2] + dz];
                        if self.cells.contains_key(&n) && seen.insert(n) {
                            stack.push(n);
                        }
                    }
                }
            }
        }
        members
    }
}

/// Hysteresis growth of a cluster (Canny's two thresholds, in 3D): from `seeds`, through the
/// grid cells of side `cell` (26-neighbourhood) that hold a point scoring at least `low`; the
/// cluster of every point in the cells reached. An object's grounding keeps its most
/// relevant core (the best cluster above the `keep` threshold: the middle of a banana, the
/// body of a mug); grown, it reaches the object's ends, where its parts are. `None` without
/// seeds.
pub fn grow_cluster(
    points: &[[f32; 3]],
    scores: &[f32],
    seeds: &[u32],
    low: f32,
    cell: f32,
) -> Option<ClusterOut> {
    if seeds.is_empty() {
        return None;
    }
    let above = (0..points.len() as u32).filter(|&i| {
        let s = scores[i as usize];
        s.is_finite() && s >= low
    });
    let grid = CellGrid::new(points, above, cell.max(1e-6));
    let starts: Vec<[i32; 3]> = seeds
        .iter()
        .map(|&i| grid.key(&points[i as usize]))
        .collect();
    let members = grid.flood(starts, &mut HashSet::new());
    (!members.is_empty()).then(|| cluster(points, scores, &members))
}

fn cluster(points: &[[f32; 3]], scores: &[f32], members: &[u32]) -> ClusterOut {
    let n = members.len() as f64;
    let mut c = Vector3::<f64>::zeros();
    let (mut best, mut sum) = (f32::NEG_INFINITY, 0.0f64);
    for &i in members {
        let p = points[i as usize];
        c += Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        best = best.max(scores[i as usize]);
        sum += scores[i as usize] as f64;
    }
    c /= n;
    let mut cov = Matrix3::<f64>::zeros();
    for &i in members {
        let p = points[i as usize];
        let d = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut axes = [[0.0f32; 3]; 3];
    for (r, &k) in order.iter().enumerate() {
        let v = eig.eigenvectors.column(k);
        axes[r] = [v[0] as f32, v[1] as f32, v[2] as f32];
    }
    // Right-handed: third axis = first x second.
    let a0 = Vector3::from(axes[0].map(|v| v as f64));
    let a1 = Vector3::from(axes[1].map(|v| v as f64));
    let a2 = a0.cross(&a1);
    axes[2] = [a2[0] as f32, a2[1] as f32, a2[2] as f32];
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for &i in members {
        let p = points[i as usize];
        let d = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - c;
        for k in 0..3 {
            let a = Vector3::from(axes[k].map(|v| v as f64));
            let t = a.dot(&d);
            lo[k] = lo[k].min(t);
            hi[k] = hi[k].max(t);
        }
    }
    let mut center = c;
    for k in 0..3 {
        center += Vector3::from(axes[k].map(|v| v as f64)) * (0.5 * (lo[k] + hi[k]));
    }
    ClusterOut {
        centroid: [c[0] as f32, c[1] as f32, c[2] as f32],
        score: best,
        mean_score: (sum / n) as f32,
        points: members.len(),
        obb: ObbOut {
            center: [center[0] as f32, center[1] as f32, center[2] as f32],
            axes,
            half_extents: [0, 1, 2].map(|k| (0.5 * (hi[k] - lo[k])) as f32),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two blobs of relevant points 1 m apart, the second more relevant, plus irrelevant
    /// points: two clusters, the second first, with the right centroids and boxes.
    #[test]
    fn two_clusters_sorted_with_centroids_and_boxes() {
        let mut pts = vec![];
        let mut sc = vec![];
        for i in 0..5 {
            for j in 0..3 {
                pts.push([i as f32 * 0.01, j as f32 * 0.01, 0.0]);
                sc.push(0.9);
                pts.push([1.0 + i as f32 * 0.01, j as f32 * 0.01, 0.5]);
                sc.push(if i == 2 && j == 1 { 1.0 } else { 0.95 });
            }
        }
        for i in 0..10 {
            pts.push([0.5, 0.5 + i as f32 * 0.01, 0.0]);
            sc.push(0.0);
        }
        let g = ground_points(&pts, &sc, &GroundParams::default(), 0.015);
        assert_eq!(g.range, [0.0, 1.0]);
        assert_eq!(g.kept.len(), 30);
        assert_eq!(g.clusters.len(), 2);
        let c0 = &g.clusters[0];
        assert_eq!((c0.score, c0.points), (1.0, 15));
        assert!((c0.centroid[0] - 1.02).abs() < 1e-5 && (c0.centroid[2] - 0.5).abs() < 1e-6);
        // Longest axis along x with half extent 0.02, then y with 0.01, then z with 0.
        assert!(c0.obb.axes[0][0].abs() > 0.999);
        assert!((c0.obb.half_extents[0] - 0.02).abs() < 1e-5);
        assert!((c0.obb.half_extents[1] - 0.01).abs() < 1e-5);
        assert!(c0.obb.half_extents[2].abs() < 1e-5);
        assert_eq!(g.best.as_ref().map(|b| b.point), Some([1.02, 0.01, 0.5]));
        assert!((g.clusters[1].centroid[0] - 0.02).abs() < 1e-5);
    }

    #[test]
    fn a_cluster_grows_through_connected_points_above_the_low_threshold() {
        // Points along x, one per unit cell; the seed is point 0. Point 4 is below the low
        // threshold, so the growth stops there and never reaches point 5 behind it.
        let points: Vec<[f32; 3]> = (0..6).map(|i| [i as f32 + 0.5, 0.5, 0.5]).collect();
        let scores = [0.9, 0.9, 0.6, 0.6, 0.2, 0.6];
        let c = grow_cluster(&points, &scores, &[0], 0.5, 1.0).expect("a cluster");
        assert_eq!(c.points, 4);
        assert_eq!(c.score, 0.9);
        assert!((c.mean_score - 0.75).abs() < 1e-6, "{}", c.mean_score);
        assert!((c.centroid[0] - 2.0).abs() < 1e-6, "{:?}", c.centroid);
        assert!((c.obb.half_extents[0] - 1.5).abs() < 1e-5, "{:?}", c.obb);
        // A seed below the low threshold starts nothing; no seeds, no cluster.
        assert!(grow_cluster(&points, &scores, &[4], 0.5, 1.0).is_none());
        assert!(grow_cluster(&points, &scores, &[], 0.5, 1.0).is_none());
    }

    #[test]
    fn empty_or_non_finite_scores_give_no_cluster() {
        let g = ground_points(&[[0.0; 3]], &[f32::NAN], &GroundParams::default(), 0.01);
        assert!(g.best.is_none() && g.clusters.is_empty());
        assert!((threshold([1.0, 3.0], 0.5) - 2.0).abs() < 1e-6);
    }

    /// A hand-written grounding (no negatives, timings or range) parses; the target points
    /// are those of the best cluster inside its box grown by the margin; a non-finite point
    /// is refused with the file named.
    #[test]
    fn grounding_json_reads_leniently_and_selects_target_points() {
        let text = r#"{"query": "the red can", "score": "lerf", "opacity": "product",
            "clusters": [{"centroid": [0, 0, 0], "score": 0.9,
                "obb": {"center": [0, 0, 0], "axes": [[1,0,0],[0,1,0],[0,0,1]],
                        "half_extents": [0.1, 0.1, 0.1]}}],
            "points": [[0.05, 0, 0, 0.9], [0.105, 0, 0, 0.8], [0.5, 0, 0, 0.7]]}"#;
        let path = std::path::Path::new("g.json");
        let g = Grounding::from_json_str(text, path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(g.frame, "world");
        assert_eq!(g.score, Some(Score::Lerf));
        assert_eq!(g.opacity, Some(Opacity::Product));
        assert!(g.negatives.is_empty() && g.best.is_none() && g.ground_truth.is_none());
        let inside: Vec<[f32; 4]> = g.target_points(0.0).collect();
        assert_eq!(inside, vec![[0.05, 0.0, 0.0, 0.9]]);
        // 0.105 is 5 mm outside the box: kept with a 1 cm margin, not with none.
        assert_eq!(g.target_points(0.01).count(), 2);
        // Written back, it reads the same.
        let again = serde_json::to_string(&g).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(Grounding::from_json_str(&again, path).ok(), Some(g));
        let bad = text.replace("0.105", "1e999");
        let e = Grounding::from_json_str(&bad, path).expect_err("not finite");
        assert!(e.to_string().contains("g.json"), "{e}");
        let e = Grounding::from_json_str("\"text\"", path).expect_err("not an object");
        assert!(e.to_string().contains("not a valid grounding.json"), "{e}");
    }
}
