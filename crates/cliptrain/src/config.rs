//! Training configuration (`train_config.json` in the output folder) and model shapes.

use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};

/// Shapes of the compact CLIP (written as the Hugging Face `config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelShape {
    /// Vision input side in pixels (windows are resized to it).
    #[serde(default = "d_image_size")]
    pub image_size: usize,
    /// Vision patch side in pixels.
    #[serde(default = "d_patch")]
    pub patch_size: usize,
    /// Vision transformer width.
    #[serde(default = "d_vision_width")]
    pub vision_width: usize,
    /// Vision transformer blocks.
    #[serde(default = "d_vision_layers")]
    pub vision_layers: usize,
    /// Vision attention heads.
    #[serde(default = "d_heads")]
    pub vision_heads: usize,
    /// Text transformer width (the 49408 x width token table dominates the file size).
    #[serde(default = "d_text_width")]
    pub text_width: usize,
    /// Text transformer blocks.
    #[serde(default = "d_text_layers")]
    pub text_layers: usize,
    /// Text attention heads.
    #[serde(default = "d_heads")]
    pub text_heads: usize,
    /// Text context length (descriptions are at most ~12 tokens).
    #[serde(default = "d_context")]
    pub context_length: usize,
    /// Joint embedding width.
    #[serde(default = "d_proj")]
    pub projection_dim: usize,
}

fn d_image_size() -> usize {
    64
}
fn d_patch() -> usize {
    16
}
fn d_vision_width() -> usize {
    128
}
fn d_vision_layers() -> usize {
    4
}
fn d_heads() -> usize {
    4
}
fn d_text_width() -> usize {
    64
}
fn d_text_layers() -> usize {
    3
}
fn d_context() -> usize {
    32
}
fn d_proj() -> usize {
    64
}

impl Default for ModelShape {
    fn default() -> Self {
        serde_json::from_str("{}").unwrap_or_else(|_| unreachable!("all fields have defaults"))
    }
}

impl ModelShape {
    /// The Hugging Face `config.json` of this shape (`CLIPModel`, quick_gelu, OpenAI BPE).
    pub fn hf_config(&self) -> serde_json::Value {
        serde_json::json!({
            "architectures": ["CLIPModel"],
            "model_type": "clip",
            "projection_dim": self.projection_dim,
            "logit_scale_init_value": 2.6592,
            "torch_dtype": "float16",
            "text_config": {
                "vocab_size": 49408,
                "hidden_size": self.text_width,
                "intermediate_size": 4 * self.text_width,
                "num_hidden_layers": self.text_layers,
                "num_attention_heads": self.text_heads,
                "max_position_embeddings": self.context_length,
                "hidden_act": "quick_gelu",
                "layer_norm_eps": 1e-5,
                "bos_token_id": 49406,
                "eos_token_id": 49407,
                "pad_token_id": 1,
                "projection_dim": self.projection_dim
            },
            "vision_config": {
                "hidden_size": self.vision_width,
                "intermediate_size": 4 * self.vision_width,
                "num_hidden_layers": self.vision_layers,
                "num_attention_heads": self.vision_heads,
                "num_channels": 3,
                "image_size": self.image_size,
                "patch_size": self.patch_size,
                "hidden_act": "quick_gelu",
                "layer_norm_eps": 1e-5,
                "projection_dim": self.projection_dim
            }
        })
    }

    /// The encoder's parsed config for this shape.
    pub fn clip_config(&self) -> Result<clipgrasp_encoder::ClipConfig> {
        Ok(clipgrasp_encoder::ClipConfig::from_json_str(
            &self.hf_config().to_string(),
            std::path::Path::new("<train-clip shape>"),
        )?)
    }
}

/// Everything `clipgrasp train-clip` does. Every field has a serde default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainClipConfig {
    /// Seed of the initialisation and of the window sampling.
    #[serde(default)]
    pub seed: u64,
    /// First scene seed of the training range. Training scenes are seeds
    /// `scene_seed_start .. scene_seed_start + scenes`, which must stay within 1000..=1999;
    /// evaluation uses seeds below 1000.
    #[serde(default = "d_scene_start")]
    pub scene_seed_start: u64,
    /// Number of training scenes (rendered in memory at start).
    #[serde(default = "d_scenes")]
    pub scenes: usize,
    /// Views rendered per scene (the synth camera spiral).
    #[serde(default = "d_views")]
    pub views_per_scene: u32,
    /// Fewest objects per scene (the count cycles from min to max over the scenes).
    #[serde(default = "d_obj_min")]
    pub objects_min: usize,
    /// Most objects per scene.
    #[serde(default = "d_obj_max")]
    pub objects_max: usize,
    /// View side in pixels (the encoder's views are 256).
    #[serde(default = "d_view_px")]
    pub view_px: u32,
    /// Anti-aliasing rays per pixel of the training renders.
    #[serde(default = "d_spp")]
    pub spp: u32,
    /// Smallest window side sampled (pixels of the view).
    #[serde(default = "d_win_min")]
    pub window_min: u32,
    /// Largest window side sampled.
    #[serde(default = "d_win_max")]
    pub window_max: u32,
    /// Share of windows centred on a random object pixel.
    #[serde(default = "d_p_object")]
    pub p_object_centred: f32,
    /// Share of windows centred on a random pixel of a non-main part (handle, cap, ...),
    /// 16 to 32 px wide so that the part can cover half of the window.
    #[serde(default = "d_p_part")]
    pub p_part_centred: f32,
    /// Windows whose dominant thing covers less than this share are re-drawn.
    #[serde(default = "d_min_fraction")]
    pub min_fraction: f32,
    /// Centre labelling: a window whose centre pixel lies on a non-main part (a tail, a
    /// stem, a handle) that covers at least this share of the window is labelled with that
    /// part (`data::centre_part`), and kept even when the part covers less than
    /// `min_fraction`. The encoder paints a window's embedding at its centre, so this
    /// teaches the feature there to be the part's. 0 (the default, and what models trained
    /// before this setting existed did): the dominant thing only (`describe_window`).
    #[serde(default)]
    pub part_centre_fraction: f32,
    /// Share of samples that are region crops (a ground-truth object, part or table mask cut
    /// as `encode --mode regions` cuts a proposal: outside pixels white; `data::Crop`). The
    /// two shares above split the remaining windows. 0 trains on windows only (the model
    /// bundled before issue 15).
    #[serde(default = "d_p_region")]
    pub p_region: f32,
    /// Start from this exported model folder (`config.json` + `model.safetensors` of the same
    /// shape, e.g. `models/clipgrasp-tiny`) instead of random weights: fine-tuning. The
    /// AdamW moments start at zero. `None`: random initialisation from `seed`.
    #[serde(default)]
    pub init: Option<std::path::PathBuf>,
    /// Weight of the anchor cross-entropy (`train::anchor_cross_entropy`): every batch also
    /// holds the anchor texts (`eval::anchor_texts`: 10 classes, 8 parts, table,
    /// background), and each window is classified among them alone. Without it (0) the
    /// multi-positive InfoNCE is met by the colour ("a red object") and shape classes stay
    /// weak (the first bundled model: class alone 18.8 %).
    #[serde(default = "d_anchor_weight")]
    pub anchor_weight: f32,
    /// Windows per batch.
    #[serde(default = "d_batch")]
    pub batch: usize,
    /// Optimiser steps.
    #[serde(default = "d_steps")]
    pub steps: usize,
    /// Peak learning rate (AdamW).
    #[serde(default = "d_lr")]
    pub lr: f64,
    /// Linear warm-up steps, then cosine decay to `lr * min_lr_ratio`.
    #[serde(default = "d_warmup")]
    pub warmup_steps: usize,
    /// Final learning rate as a share of `lr`.
    #[serde(default = "d_min_lr_ratio")]
    pub min_lr_ratio: f64,
    /// Decoupled weight decay of the weight matrices (not of gains, biases, embeddings or
    /// the logit scale).
    #[serde(default = "d_wd")]
    pub weight_decay: f64,
    /// Gradients are scaled down to this global L2 norm when larger.
    #[serde(default = "d_clip")]
    pub grad_clip: f64,
    /// Write a checkpoint and export the model every this many steps.
    #[serde(default = "d_ckpt")]
    pub checkpoint_every: usize,
    /// Store the exported weights as f16 (half the size; the loader converts to f32).
    #[serde(default = "d_true")]
    pub export_f16: bool,
    /// Model shapes.
    #[serde(default)]
    pub model: ModelShape,
}

fn d_scene_start() -> u64 {
    1000
}
fn d_scenes() -> usize {
    300
}
fn d_views() -> u32 {
    4
}
fn d_obj_min() -> usize {
    3
}
fn d_obj_max() -> usize {
    7
}
fn d_view_px() -> u32 {
    256
}
fn d_spp() -> u32 {
    2
}
fn d_win_min() -> u32 {
    24
}
fn d_win_max() -> u32 {
    64
}
fn d_p_object() -> f32 {
    0.45
}
fn d_p_part() -> f32 {
    0.25
}
fn d_min_fraction() -> f32 {
    0.35
}
fn d_p_region() -> f32 {
    0.3
}
fn d_anchor_weight() -> f32 {
    1.0
}
fn d_batch() -> usize {
    128
}
fn d_steps() -> usize {
    1500
}
fn d_lr() -> f64 {
    1e-3
}
fn d_warmup() -> usize {
    100
}
fn d_min_lr_ratio() -> f64 {
    0.05
}
fn d_wd() -> f64 {
    0.1
}
fn d_clip() -> f64 {
    1.0
}
fn d_ckpt() -> usize {
    100
}
fn d_true() -> bool {
    true
}

impl Default for TrainClipConfig {
    fn default() -> Self {
        serde_json::from_str("{}").unwrap_or_else(|_| unreachable!("all fields have defaults"))
    }
}

/// The seed range reserved for training scenes; evaluation scenes are seeds below 1000.
pub const TRAIN_SEEDS: std::ops::RangeInclusive<u64> = 1000..=1999;

impl TrainClipConfig {
    /// Check ranges before anything is rendered or written.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(TrainError::Config(m));
        let last = self.scene_seed_start + self.scenes as u64;
        if self.scenes == 0
            || !TRAIN_SEEDS.contains(&self.scene_seed_start)
            || last - 1 > *TRAIN_SEEDS.end()
        {
            return bad(format!(
                "training scenes {}..{last} must be a non-empty range inside 1000..=1999 \
                 (seeds below 1000 are for evaluation)",
                self.scene_seed_start
            ));
        }
        if self.views_per_scene == 0 || self.view_px < 64 || self.spp == 0 {
            return bad(format!(
                "views_per_scene {} must be > 0, view_px {} >= 64, spp {} > 0",
                self.views_per_scene, self.view_px, self.spp
            ));
        }
        if self.objects_min == 0 || self.objects_min > self.objects_max || self.objects_max > 12 {
            return bad(format!(
                "objects {}..={} must satisfy 1 <= min <= max <= 12",
                self.objects_min, self.objects_max
            ));
        }
        if self.window_min < 8
            || self.window_min > self.window_max
            || self.window_max > self.view_px
        {
            return bad(format!(
                "windows {}..={} px must satisfy 8 <= min <= max <= view_px {}",
                self.window_min, self.window_max, self.view_px
            ));
        }
        let p = self.p_object_centred + self.p_part_centred;
        if !(0.0..=1.0).contains(&self.p_object_centred)
            || !(0.0..=1.0).contains(&self.p_part_centred)
            || p > 1.0
            || !(0.0..1.0).contains(&self.min_fraction)
        {
            return bad(format!(
                "p_object_centred {} + p_part_centred {} must be in [0, 1], min_fraction {} in [0, 1)",
                self.p_object_centred, self.p_part_centred, self.min_fraction
            ));
        }
        if !(0.0..=1.0).contains(&self.part_centre_fraction) {
            return bad(format!(
                "part_centre_fraction {} must be in [0, 1]",
                self.part_centre_fraction
            ));
        }
        if !(0.0..=1.0).contains(&self.p_region) {
            return bad(format!("p_region {} must be in [0, 1]", self.p_region));
        }
        if self.batch < 2 || self.steps == 0 || self.checkpoint_every == 0 {
            return bad(format!(
                "batch {} must be >= 2, steps {} and checkpoint_every {} > 0",
                self.batch, self.steps, self.checkpoint_every
            ));
        }
        let ok = self.lr > 0.0
            && self.lr.is_finite()
            && (0.0..=1.0).contains(&self.min_lr_ratio)
            && self.weight_decay >= 0.0
            && self.grad_clip > 0.0
            && self.anchor_weight >= 0.0
            && self.anchor_weight.is_finite();
        if !ok {
            return bad(format!(
                "lr {} must be > 0, min_lr_ratio {} in [0, 1], weight_decay {} >= 0, grad_clip {} > 0, \
                 anchor_weight {} >= 0",
                self.lr, self.min_lr_ratio, self.weight_decay, self.grad_clip, self.anchor_weight
            ));
        }
        let m = &self.model;
        if m.patch_size == 0 || !m.image_size.is_multiple_of(m.patch_size) {
            return bad(format!(
                "image_size {} must be a multiple of patch_size {}",
                m.image_size, m.patch_size
            ));
        }
        if m.context_length < 16 || m.context_length > 77 {
            return bad(format!(
                "context_length {} must be in 16..=77",
                m.context_length
            ));
        }
        m.clip_config()?;
        Ok(())
    }

    /// Learning rate at `step` when a share `progress` in `[0, 1]` of the run is done (used
    /// for time-limited runs, where progress is the larger of the step share and the time
    /// share): linear warm-up over `warmup_steps`, then cosine over `progress`.
    pub fn lr_at_progress(&self, step: usize, progress: f64) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let t = progress.clamp(0.0, 1.0);
        let lo = self.lr * self.min_lr_ratio;
        lo + (self.lr - lo) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }

    /// Learning rate at `step` (0-based): linear warm-up, then cosine to `lr * min_lr_ratio`.
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        let lo = self.lr * self.min_lr_ratio;
        lo + (self.lr - lo) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_schedule() {
        let c = TrainClipConfig::default();
        c.validate().unwrap();
        assert!((c.lr_at(0) - c.lr / 100.0).abs() < 1e-12);
        assert!((c.lr_at(99) - c.lr).abs() < 1e-12);
        assert!((c.lr_at(c.steps) - c.lr * c.min_lr_ratio).abs() < 1e-12);
        let mid = c.warmup_steps + (c.steps - c.warmup_steps) / 2;
        let want = c.lr * (c.min_lr_ratio + (1.0 - c.min_lr_ratio) * 0.5);
        assert!((c.lr_at(mid) - want).abs() < 1e-9);
    }

    #[test]
    fn rejects_evaluation_seeds() {
        let c = TrainClipConfig {
            scene_seed_start: 10,
            ..Default::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("1000..=1999"));
        let c = TrainClipConfig {
            scene_seed_start: 1900,
            scenes: 200,
            ..Default::default()
        };
        assert!(c.validate().is_err());
    }
}
