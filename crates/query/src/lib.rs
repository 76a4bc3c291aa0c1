//! Text queries on a run's CLIP feature field: relevancy (raw cosine, LERF, difference
//! queries), per-view heatmaps, 3D grounding on the sigma1 surface (clusters, oriented boxes,
//! `grounding.json`) and PLY export. Scoring against generated ground truth lives in
//! `clipgrasp-eval`.
//!
//! [`QueryEngine`] is the entry point: it opens a run (both fields + the text tower) and
//! answers [`GroundRequest`]s with a [`Grounding`]. The modules are private; the root
//! re-exports the surface, and [`testing`] holds the bag-of-words test CLIP. [`QueryError`]
//! is the crate's one error type (the evaluation keeps its own, `EvalError`).

mod defaults;
mod engine;
mod error;
mod ground;
mod heatmap;
mod ply;
mod relevancy;
mod support;
pub mod testing;

pub use defaults::{QueryDefaults, QUERY_DEFAULTS_FILE};
pub use engine::{
    choose_level, GroundRequest, QueryEngine, Scored, SurfaceParams, WITHIN_GROW_KEEP,
    WITHIN_MARGIN,
};
pub use error::QueryError;
pub use ground::{
    ground_points, grow_cluster, threshold, BestPoint, ClusterOut, GroundParams, GroundTruthSource,
    Grounding, LevelChoice, ObbOut, SupportOut, Timing, WithinOut,
};
pub use heatmap::{blend_relevancy, draw_box, draw_line, draw_text, overlay};
pub use ply::{ply_bytes, write_ply};
pub use relevancy::{lerf_relevancy, QueryEmbeddings, Score, Scorer, CANONICAL_NEGATIVES};
pub use support::{fit_support_plane, SupportParams, SupportPlane, CLEARANCE_RMS};
