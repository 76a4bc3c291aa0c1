//! clipgrasp-encoder: the "CLIP feature encoder" of the paper (a CLIP embedding for a window
//! around each pixel on a stride-8 grid), plus the dense MaskCLIP fast path, on the CPU with
//! candle.
//!
//! Modules (private; the crate root re-exports what other stages use):
//! - `load`: CLIP checkpoints in the Hugging Face layout from a folder or the hub ([`Clip`]).
//! - `tokenizer`: OpenAI CLIP BPE ([`ClipTokenizer`]).
//! - [`preprocess`] (public): `CLIPImageProcessor` resizing / cropping / normalisation,
//!   Pillow-exact, also used by the CLIP trainer.
//! - [`resample`] (public): the one image resampler, Pillow's `Image.resize` bit for bit
//!   (bicubic for CLIP, bilinear for SAM).
//! - `model`: the two towers and the MaskCLIP value path ([`ClipModel`]).
//! - `fused`: the block stack on flat buffers for inference (bias and residual fused into the
//!   matmuls, strided attention per head, buffers reused across layers).
//! - `features`: sliding-window and dense feature maps ([`FeatureMap`]).
//! - `cache`: f16 safetensors feature maps with metadata, keyed by content, and the feature
//!   folder's `index.json` ([`FeatureIndex`]).
//! - `vocab`: the training vocabulary of models trained here, and unknown query words.
//! - `heatmap`: the turbo colour map and 2D relevancy overlays.
//! - `regions`: region proposals behind one interface ([`RegionProposer`], levels fine to
//!   coarse), the weight-free graph segmentation ([`Felzenszwalb`]), painting and crops.
//! - `sam`: SAM's automatic masks as three region levels, subpart / part / whole ([`SamProposer`]).

mod cache;
mod config;
mod error;
mod features;
mod fused;
mod hash;
mod heatmap;
mod load;
mod model;
pub mod preprocess;
mod regions;
pub mod resample;
mod sam;
mod tokenizer;
mod vocab;

pub use cache::{
    cache_file_name, load_feature_levels, load_feature_map, save_feature_levels, save_feature_map,
    save_region_features, sha256_hex, FeatureIndex, IndexFrame, LoadedFeatureMap, LoadedLevels,
    FORMAT as FEATURE_FORMAT, GRID_DOC, INDEX_FILE,
};
pub use config::{Activation, ClipConfig, TextConfig, VisionConfig};
pub use error::{EncoderError, Result};
pub use features::{
    crop_clamped, window_crop, DenseParams, FeatureMap, RegionFeatures, RegionParams, WindowParams,
};
pub use heatmap::{heatmap_overlay, side_by_side, turbo};
pub use load::Clip;
pub use model::{l2_normalize, ClipModel, TensorStore};
pub use regions::{
    paint_level, region_crop, regions_of_labels, Felzenszwalb, FelzenszwalbParams, LevelInfo,
    Region, RegionLevel, RegionProposer, UNCOVERED,
};
pub use sam::{SamParams, SamProposer, SamVariant};
pub use tokenizer::ClipTokenizer;
pub use vocab::{text_words, unknown_words_in, TRAINING_WORDS_FILE};
