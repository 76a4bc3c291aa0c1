//! clipgrasp-encoder: the "CLIP feature encoder" of the paper (a CLIP embedding for a window
//! around each pixel on a stride-8 grid), plus the dense MaskCLIP fast path, on the CPU with
//! candle.
//!
//! - [`load`]: CLIP checkpoints in the Hugging Face layout from a folder or the hub.
//! - [`tokenizer`]: OpenAI CLIP BPE.
//! - [`preprocess`]: `CLIPImageProcessor` resizing / cropping / normalisation.
//! - [`model`]: the two towers and the MaskCLIP value path.
//! - [`features`]: sliding-window and dense feature maps.
//! - [`cache`]: f16 safetensors feature maps with metadata, keyed by content.
//! - [`vocab`]: the training vocabulary of models trained here, and unknown query words.

pub mod cache;
pub mod config;
pub mod error;
pub mod features;
pub mod heatmap;
pub mod load;
pub mod model;
pub mod preprocess;
pub mod tokenizer;
pub mod vocab;

pub use cache::{load_feature_map, save_feature_map};
pub use config::ClipConfig;
pub use error::{EncoderError, Result};
pub use features::{FeatureMap, WindowParams};
pub use load::Clip;
pub use model::ClipModel;
pub use tokenizer::ClipTokenizer;
pub use vocab::{text_words, unknown_words, unknown_words_in, TRAINING_WORDS_FILE};
