//! CLIP configuration in the Hugging Face `transformers` layout (`config.json` with
//! `text_config` / `vision_config`), with the same defaults as `CLIPTextConfig`,
//! `CLIPVisionConfig` and `CLIPConfig` (transformers, models/clip/configuration_clip.py).

use std::path::Path;

use serde::Deserialize;

use crate::error::{io_err, EncoderError, Result};

/// The activation of the transformer MLPs (`hidden_act`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Activation {
    /// `x * sigmoid(1.702 x)`, OpenAI CLIP.
    #[serde(rename = "quick_gelu")]
    QuickGelu,
    /// Exact (erf) GELU, as `nn.GELU()` / transformers `"gelu"`.
    #[serde(rename = "gelu")]
    Gelu,
    /// Tanh-approximated GELU (`"gelu_new"`, `"gelu_pytorch_tanh"`).
    #[serde(rename = "gelu_new", alias = "gelu_pytorch_tanh")]
    GeluTanh,
}

fn d_text_vocab() -> usize {
    49408
}
fn d_text_hidden() -> usize {
    512
}
fn d_text_inter() -> usize {
    2048
}
fn d_layers() -> usize {
    12
}
fn d_text_heads() -> usize {
    8
}
fn d_max_pos() -> usize {
    77
}
fn d_act() -> Activation {
    Activation::QuickGelu
}
fn d_eps() -> f64 {
    1e-5
}
fn d_eos() -> u32 {
    49407
}
fn d_proj() -> usize {
    512
}
fn d_vis_hidden() -> usize {
    768
}
fn d_vis_inter() -> usize {
    3072
}
fn d_vis_heads() -> usize {
    12
}
fn d_channels() -> usize {
    3
}
fn d_image_size() -> usize {
    224
}
fn d_patch() -> usize {
    32
}
fn d_logit_scale() -> f64 {
    2.6592
}

/// `text_config` of a CLIP checkpoint.
#[derive(Debug, Clone, Deserialize)]
pub struct TextConfig {
    /// Token embedding rows (49408 for the OpenAI BPE).
    #[serde(default = "d_text_vocab")]
    pub vocab_size: usize,
    /// Width of the text transformer.
    #[serde(default = "d_text_hidden")]
    pub hidden_size: usize,
    /// Width of the MLP.
    #[serde(default = "d_text_inter")]
    pub intermediate_size: usize,
    /// Number of transformer blocks.
    #[serde(default = "d_layers")]
    pub num_hidden_layers: usize,
    /// Attention heads.
    #[serde(default = "d_text_heads")]
    pub num_attention_heads: usize,
    /// Context length (77).
    #[serde(default = "d_max_pos")]
    pub max_position_embeddings: usize,
    /// MLP activation.
    #[serde(default = "d_act")]
    pub hidden_act: Activation,
    /// LayerNorm epsilon.
    #[serde(default = "d_eps")]
    pub layer_norm_eps: f64,
    /// End-of-text id; the pooled output is taken there. The legacy value 2 means
    /// "position of the largest id" (transformers' backward-compatible path).
    #[serde(default = "d_eos")]
    pub eos_token_id: u32,
}

/// `vision_config` of a CLIP checkpoint.
#[derive(Debug, Clone, Deserialize)]
pub struct VisionConfig {
    /// Width of the vision transformer.
    #[serde(default = "d_vis_hidden")]
    pub hidden_size: usize,
    /// Width of the MLP.
    #[serde(default = "d_vis_inter")]
    pub intermediate_size: usize,
    /// Number of transformer blocks.
    #[serde(default = "d_layers")]
    pub num_hidden_layers: usize,
    /// Attention heads.
    #[serde(default = "d_vis_heads")]
    pub num_attention_heads: usize,
    /// Input channels (3).
    #[serde(default = "d_channels")]
    pub num_channels: usize,
    /// Training input size (square).
    #[serde(default = "d_image_size")]
    pub image_size: usize,
    /// Patch size of the patch embedding.
    #[serde(default = "d_patch")]
    pub patch_size: usize,
    /// MLP activation.
    #[serde(default = "d_act")]
    pub hidden_act: Activation,
    /// LayerNorm epsilon.
    #[serde(default = "d_eps")]
    pub layer_norm_eps: f64,
}

#[derive(Debug, Deserialize)]
struct RawConfig {
    #[serde(default)]
    text_config: Option<TextConfig>,
    #[serde(default)]
    vision_config: Option<VisionConfig>,
    #[serde(default = "d_proj")]
    projection_dim: usize,
    #[serde(default = "d_logit_scale")]
    logit_scale_init_value: f64,
}

/// Most layers a tower may have (the largest CLIP, ViT-bigG, has 48).
const MAX_LAYERS: usize = 1000;

/// A whole CLIP model's configuration.
#[derive(Debug, Clone)]
pub struct ClipConfig {
    /// Text tower.
    pub text: TextConfig,
    /// Vision tower.
    pub vision: VisionConfig,
    /// Width of the joint embedding space.
    pub projection_dim: usize,
    /// Initial logit scale (unused for embeddings; kept for completeness).
    pub logit_scale_init_value: f64,
}

impl ClipConfig {
    /// Parse a `config.json` string. `path` is only used in error messages.
    pub fn from_json_str(s: &str, path: &Path) -> Result<Self> {
        let raw: RawConfig = serde_json::from_str(s).map_err(|e| EncoderError::Json {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
        let empty = || serde_json::from_str::<TextConfig>("{}");
        let text = match raw.text_config {
            Some(t) => t,
            None => empty().map_err(|e| EncoderError::Config(e.to_string()))?,
        };
        let vision = match raw.vision_config {
            Some(v) => v,
            None => serde_json::from_str("{}").map_err(|e| EncoderError::Config(e.to_string()))?,
        };
        let cfg = Self {
            text,
            vision,
            projection_dim: raw.projection_dim,
            logit_scale_init_value: raw.logit_scale_init_value,
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read and parse `config.json`.
    pub fn from_file(path: &Path) -> Result<Self> {
        let s = std::fs::read_to_string(path).map_err(io_err(path))?;
        Self::from_json_str(&s, path)
    }

    fn validate(&self) -> Result<()> {
        let t = &self.text;
        let v = &self.vision;
        let bad = |m: String| Err(EncoderError::Config(m));
        if t.num_attention_heads == 0 || !t.hidden_size.is_multiple_of(t.num_attention_heads) {
            return bad(format!(
                "text hidden_size {} not divisible by num_attention_heads {}",
                t.hidden_size, t.num_attention_heads
            ));
        }
        if v.num_attention_heads == 0 || !v.hidden_size.is_multiple_of(v.num_attention_heads) {
            return bad(format!(
                "vision hidden_size {} not divisible by num_attention_heads {}",
                v.hidden_size, v.num_attention_heads
            ));
        }
        if v.patch_size == 0 || !v.image_size.is_multiple_of(v.patch_size) {
            return bad(format!(
                "vision image_size {} not a multiple of patch_size {}",
                v.image_size, v.patch_size
            ));
        }
        if t.max_position_embeddings < 3 {
            return bad(format!(
                "text max_position_embeddings {} < 3",
                t.max_position_embeddings
            ));
        }
        if self.projection_dim == 0 {
            return bad("projection_dim is 0".into());
        }
        // A layer count is only checked against the checkpoint once every layer's tensor
        // names are listed: a corrupt count must not list billions.
        for (tower, n) in [
            ("text", t.num_hidden_layers),
            ("vision", v.num_hidden_layers),
        ] {
            if n > MAX_LAYERS {
                return bad(format!(
                    "{tower} num_hidden_layers {n} is more than {MAX_LAYERS} (not a CLIP config?)"
                ));
            }
        }
        Ok(())
    }

    /// ViT-B/32 shapes (openai/clip-vit-base-patch32), for benchmarks with random weights.
    pub fn vit_b32() -> Self {
        Self::from_json_str("{}", Path::new("<builtin ViT-B/32>")).expect("builtin config")
    }

    /// ViT-B/16 shapes (openai/clip-vit-base-patch16).
    pub fn vit_b16() -> Self {
        let mut c = Self::vit_b32();
        c.vision.patch_size = 16;
        c
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_overrides() {
        let c = ClipConfig::from_json_str(
            r#"{"projection_dim": 64, "text_config": {"hidden_size": 32, "num_attention_heads": 4,
                "hidden_act": "gelu"}, "vision_config": {"image_size": 32, "patch_size": 8,
                "hidden_size": 48, "num_attention_heads": 6, "layer_norm_eps": 1e-6}}"#,
            Path::new("x"),
        )
        .unwrap();
        assert_eq!(c.projection_dim, 64);
        assert_eq!(c.text.hidden_act, Activation::Gelu);
        assert_eq!(c.text.vocab_size, 49408);
        assert_eq!(c.vision.hidden_act, Activation::QuickGelu);
        assert_eq!(c.vision.layer_norm_eps, 1e-6);
        assert_eq!(c.vision.image_size / c.vision.patch_size, 4);
    }

    #[test]
    fn rejects_bad_heads() {
        let e = ClipConfig::from_json_str(
            r#"{"text_config": {"hidden_size": 30, "num_attention_heads": 4}}"#,
            Path::new("x"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("divisible"), "{e}");
    }

    #[test]
    fn rejects_a_layer_count_too_large_to_list() {
        // Found by clipgrasp-fuzz: listing the tensor names of 2^32 layers ran out of time
        // and memory before the checkpoint was even looked at.
        let e = ClipConfig::from_json_str(
            r#"{"text_config": {"num_hidden_layers": 4294967296}}"#,
            Path::new("x"),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "config: text num_hidden_layers 4294967296 is more than 1000 (not a CLIP config?)"
        );
    }
}
