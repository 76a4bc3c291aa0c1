//! Text queries on a run's CLIP feature field: relevancy (raw cosine, LERF, difference
//! queries), per-view heatmaps, 3D grounding on the sigma1 surface (clusters, oriented boxes,
//! `grounding.json`) and PLY export. Scoring against generated ground truth lives in
//! `clipgrasp-eval`.
//!
//! [`QueryEngine`] is the entry point: it opens a run (both fields + the text tower) and
//! answers [`GroundRequest`]s with a [`Grounding`]. The modules are private; the root
//! re-exports the surface, and [`testing`] holds the bag-of-words test CLIP.

mod defaults;
mod engine;
mod ground;
mod heatmap;
mod ply;
mod relevancy;
mod support;
pub mod testing;

pub use defaults::{QueryDefaults, QueryDefaultsError, QUERY_DEFAULTS_FILE};
pub use engine::{
    choose_level, GroundRequest, QueryEngine, QueryError, Scored, SurfaceParams, WITHIN_GROW_KEEP,
    WITHIN_MARGIN,
};
pub use ground::{
    ground_points, grow_cluster, threshold, BestPoint, ClusterOut, GroundParams, GroundTruthSource,
    Grounding, GroundingError, LevelChoice, ObbOut, SupportOut, Timing, WithinOut,
};
pub use heatmap::{blend_relevancy, draw_box, draw_line, draw_text, overlay};
pub use ply::{ply_bytes, write_ply};
pub use relevancy::{lerf_relevancy, QueryEmbeddings, Score, Scorer, CANONICAL_NEGATIVES};
pub use support::{fit_support_plane, SupportParams, SupportPlane, CLEARANCE_RMS};
