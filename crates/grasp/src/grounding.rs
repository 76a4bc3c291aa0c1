//! Reader of `grounding.json`, the contract between `clipgrasp query` and `clipgrasp grasp`
//! (shared/DESIGN.md, "Grounding result"): the query, clusters (best first, with an oriented
//! box) and the grounded points `[x, y, z, relevancy]` in the run's frame.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use serde::Deserialize;

use crate::frames::Similarity;
use crate::grasp::TargetPoint;

/// Errors reading a grounding, with the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum GroundingError {
    /// Unreadable file.
    #[error("cannot read grounding {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// Not the documented JSON.
    #[error("grounding {path} is not a valid grounding.json: {source}")]
    Json {
        /// File.
        path: PathBuf,
        /// Cause.
        source: serde_json::Error,
    },
    /// Content that cannot be used.
    #[error("grounding {path}: {reason}")]
    Bad {
        /// File.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// Oriented box of a cluster.
#[derive(Clone, Debug, Deserialize)]
pub struct Obb {
    /// Centre.
    pub center: [f64; 3],
    /// Three unit axes (rows).
    pub axes: [[f64; 3]; 3],
    /// Half extents along the axes.
    pub half_extents: [f64; 3],
}

impl Obb {
    /// Whether `p` lies within the box grown by `margin`.
    pub fn contains(&self, p: &Point3<f64>, margin: f64) -> bool {
        let d = p - Point3::from(self.center);
        (0..3).all(|k| Vector3::from(self.axes[k]).dot(&d).abs() <= self.half_extents[k] + margin)
    }
}

/// One cluster of the grounded region.
#[derive(Clone, Debug, Deserialize)]
pub struct Cluster {
    /// Centroid.
    pub centroid: [f64; 3],
    /// Cluster score.
    #[serde(default)]
    pub score: f64,
    /// Oriented box, when given.
    #[serde(default)]
    pub obb: Option<Obb>,
}

/// The parts of `grounding.json` the grasp stage reads.
#[derive(Clone, Debug, Deserialize)]
pub struct Grounding {
    /// The text query.
    #[serde(default)]
    pub query: String,
    /// The subtracted query of a part query.
    #[serde(default)]
    pub minus: Option<String>,
    /// Clusters, best first.
    #[serde(default)]
    pub clusters: Vec<Cluster>,
    /// Points `[x, y, z, relevancy]`.
    #[serde(default)]
    pub points: Vec<[f64; 4]>,
}

impl Grounding {
    /// Parse JSON text; `path` names the source in errors.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Self, GroundingError> {
        let g: Grounding = serde_json::from_str(text).map_err(|source| GroundingError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        if let Some(p) = g.points.iter().find(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(GroundingError::Bad {
                path: path.to_path_buf(),
                reason: format!("point {p:?} is not finite"),
            });
        }
        Ok(g)
    }

    /// Read a file.
    pub fn load(path: &Path) -> Result<Self, GroundingError> {
        let text = std::fs::read_to_string(path).map_err(|source| GroundingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json_str(&text, path)
    }

    /// The target points in the world: those of the best cluster (inside its box grown by
    /// `margin`, when it has one; all points otherwise), mapped by `world_from_nerf`.
    pub fn target_points(&self, world_from_nerf: &Similarity, margin: f64) -> Vec<TargetPoint> {
        let obb = self.clusters.first().and_then(|c| c.obb.as_ref());
        self.points
            .iter()
            .map(|p| (Point3::new(p[0], p[1], p[2]), p[3]))
            .filter(|(p, _)| obb.is_none_or(|b| b.contains(p, margin)))
            .map(|(p, r)| TargetPoint {
                position: world_from_nerf.point(&p),
                relevancy: r,
            })
            .collect()
    }
}
