//! Text queries on a run's CLIP feature field: relevancy (raw cosine, LERF, difference
//! queries), per-view heatmaps, 3D grounding on the sigma1 surface (clusters, oriented boxes,
//! `grounding.json`), PLY export, and evaluation against the ground truth of generated scenes.
//!
//! [`engine::QueryEngine`] is the entry point: it opens a run (both fields + the text tower)
//! and answers [`engine::GroundRequest`]s.

pub mod engine;
pub mod eval;
pub mod ground;
pub mod heatmap;
pub mod ply;
pub mod relevancy;
pub mod testing;

pub use engine::{GroundRequest, QueryEngine, QueryError};
pub use ground::{GroundParams, Grounding};
pub use relevancy::{Score, Scorer};
