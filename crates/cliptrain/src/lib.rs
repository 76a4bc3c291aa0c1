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
//! - [`config`]: `TrainClipConfig` (serde defaults) and the model shapes.
//! - [`data`]: the scene pool (seed range 1000..; evaluation uses seeds < 1000), window
//!   sampling, crops and labels.
//! - [`train`]: initialisation, the loss, AdamW, checkpoints, export in the Hugging Face
//!   layout read by `clipgrasp_encoder::Clip::load`.
//! - [`eval`]: zero-shot top-1 accuracy on held-out windows.

pub mod config;
pub mod data;
pub mod error;
pub mod eval;
pub mod train;

pub use config::{ModelShape, TrainClipConfig};
pub use error::{Result, TrainError};
pub use eval::{eval_windows, EvalConfig, EvalReport, TaskScore};
pub use train::{export_model, Trainer};
