//! A hand-built CLIP for tests: a "bag-of-words" text tower in the Hugging Face CLIP layout,
//! loaded by the ordinary loader. Its single text layer has zero query/key weights (uniform
//! causal attention), identity value/output projections and a zero MLP, position embeddings
//! are zero and the projection is the identity, so the pooled (end-of-text) embedding is the
//! normalised mean of the layer-normed token embeddings of the text: every different word
//! moves it, shared words keep texts close (the test below bounds "a red mug" vs "a yellow mug"
//! to a cosine in (0.3, 0.9)).
//! With random token embeddings, distinct words are nearly orthogonal. The vision tower is
//! random (oracle feature maps do not use it). No trained model is needed, so tests of the
//! 3D part run without downloads; the randomly initialised `fixtures/tiny-clip` is not fit for
//! this, its text embeddings of different descriptions agree to 0.9999.
//!
//! Also [`fresh_fixture_dir`], the folder of a test fixture shared through a `static`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use clipgrasp_encoder::{ClipConfig, ClipModel};

use crate::error::QueryError;

/// Writes the model (config.json + model.safetensors) into `dir`; `dim` is the text width and
/// the embedding dimension.
pub fn write_bag_of_words_clip(dir: &Path, dim: usize, seed: u64) -> Result<(), QueryError> {
    std::fs::create_dir_all(dir).map_err(|cause| QueryError::CreateDir {
        path: dir.to_path_buf(),
        cause,
    })?;
    let config = serde_json::json!({
        "architectures": ["CLIPModel"],
        "model_type": "clip",
        "projection_dim": dim,
        "logit_scale_init_value": 2.6592,
        "text_config": {
            "hidden_size": dim, "intermediate_size": 4, "num_attention_heads": 1,
            "num_hidden_layers": 1, "max_position_embeddings": 77, "vocab_size": 49408,
            "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5,
            "bos_token_id": 49406, "eos_token_id": 49407, "pad_token_id": 1
        },
        "vision_config": {
            "hidden_size": 16, "intermediate_size": 32, "num_attention_heads": 2,
            "num_hidden_layers": 1, "image_size": 32, "patch_size": 8, "num_channels": 3,
            "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5
        }
    });
    let cfg_path = dir.join("config.json");
    clipgrasp_core::write_atomic(&cfg_path, config.to_string().as_bytes())?;
    let cfg = ClipConfig::from_file(&cfg_path)?;
    let mut map: HashMap<String, Tensor> = ClipModel::random_tensors(&cfg, seed)?;
    let dev = Device::Cpu;
    let zeros = |shape: &[usize]| Tensor::zeros(shape, candle_core::DType::F32, &dev);
    let eye = || Tensor::eye(dim, candle_core::DType::F32, &dev);
    let ones = || Tensor::ones(dim, candle_core::DType::F32, &dev);
    let l = "text_model.encoder.layers.0";
    for n in ["q_proj", "k_proj"] {
        map.insert(format!("{l}.self_attn.{n}.weight"), zeros(&[dim, dim])?);
        map.insert(format!("{l}.self_attn.{n}.bias"), zeros(&[dim])?);
    }
    for n in ["v_proj", "out_proj"] {
        map.insert(format!("{l}.self_attn.{n}.weight"), eye()?);
        map.insert(format!("{l}.self_attn.{n}.bias"), zeros(&[dim])?);
    }
    map.insert(format!("{l}.mlp.fc2.weight"), zeros(&[dim, 4])?);
    map.insert(format!("{l}.mlp.fc2.bias"), zeros(&[dim])?);
    for n in ["layer_norm1", "layer_norm2"] {
        map.insert(format!("{l}.{n}.weight"), ones()?);
        map.insert(format!("{l}.{n}.bias"), zeros(&[dim])?);
    }
    map.insert(
        "text_model.embeddings.position_embedding.weight".into(),
        zeros(&[77, dim])?,
    );
    map.insert("text_model.final_layer_norm.weight".into(), ones()?);
    map.insert("text_model.final_layer_norm.bias".into(), zeros(&[dim])?);
    map.insert("text_projection.weight".into(), eye()?);
    clipgrasp_core::write_atomic_with(&dir.join("model.safetensors"), |tmp| {
        candle_core::safetensors::save(&map, tmp).map_err(std::io::Error::other)
    })?;
    Ok(())
}

/// An empty folder at `dir`, emptied first when an earlier run left it there. For test
/// fixtures held in a `static`: a static is never dropped, so a `TempDir` in one leaves its
/// folder (close to 1 GB for a trained scene) behind on every run. Put `dir` under the
/// target's `CARGO_TARGET_TMPDIR`, so that one copy at most is kept and `cargo clean` removes it.
pub fn fresh_fixture_dir(dir: &Path) -> std::io::Result<std::path::PathBuf> {
    if dir.exists() {
        std::fs::remove_dir_all(dir)?;
    }
    std::fs::create_dir_all(dir)?;
    Ok(dir.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cos(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    #[test]
    fn words_move_the_embedding() {
        let dir = tempfile::tempdir().expect("tempdir");
        write_bag_of_words_clip(dir.path(), 64, 1).expect("write");
        let clip = clipgrasp_encoder::Clip::load(&dir.path().display().to_string()).expect("load");
        let e = |t: &str| clip.embed_text(t).expect("embed").1;
        let (red, yellow, cup) = (e("a red mug"), e("a yellow mug"), e("a red cup"));
        let same = cos(&red, &e("a red mug"));
        assert!((same - 1.0).abs() < 1e-5);
        let c1 = cos(&red, &yellow);
        let c2 = cos(&red, &cup);
        assert!(c1 < 0.9 && c1 > 0.3, "red mug vs yellow mug: {c1}");
        assert!(c2 < 0.9 && c2 > 0.3, "red mug vs red cup: {c2}");
        assert!(cos(&red, &e("the table")) < c1);
    }
}
