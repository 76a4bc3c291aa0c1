//! clipgrasp-cliptrain: a compact CLIP trained here, because no pretrained CLIP can be
//! downloaded for the offline demo.
//!
//! Both towers of CLIP (Radford et al. 2021, "Learning Transferable Visual Models From Natural
//! Language Supervision") are trained from scratch with the symmetric InfoNCE loss and the
//! learned logit scale, on image windows cropped from generated tabletop scenes
//! (`clipgrasp-synth`) and their ground-truth descriptions (`describe_window`), in the
//! window sizes the sliding-window encoder uses. Several windows in a batch can share a
//! text, and one window has several true phrasings, so the loss takes every true pair as a
//! positive (multi-positive InfoNCE: `-log` of the summed softmax over the positives, in
//! both directions), instead of calling a true pair a negative.
//!
//! Modules (private; the root re-exports the trainer's surface):
//! - `config`: `TrainClipConfig` (serde defaults) and the model shapes.
//! - `data`: the scene pool (seed range 1000..; evaluation uses seeds < 1000), window
//!   sampling, crops and labels.
//! - `train`: initialisation, the loss, AdamW, checkpoints, export in the Hugging Face
//!   layout read by `clipgrasp_encoder::Clip::load`.
//! - `eval`: zero-shot top-1 accuracy on held-out windows.

mod config;
mod data;
mod error;
mod eval;
mod train;

pub use config::{ModelShape, TrainClipConfig};
pub use data::ScenePool;
pub use error::{Result, TrainError};
pub use eval::{eval_windows, EvalConfig, EvalReport, TaskScore};
pub use train::{export_model, StepStats, Trainer};
