//! Loading CLIP from a local folder in the Hugging Face layout (`config.json` +
//! `model.safetensors` or `pytorch_model.bin`, optional `tokenizer.json` / `vocab.json` +
//! `merges.txt`, optional `preprocessor_config.json`), or from the hub by id through `hf-hub`
//! (its cache, its progress bar), and the [`Clip`] facade used by the CLI.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use image::RgbImage;

use crate::config::ClipConfig;
use crate::error::{EncoderError, Result};
use crate::model::{l2_normalize, ClipModel, TensorStore};
use crate::preprocess::Preprocess;
use crate::tokenizer::ClipTokenizer;

/// A loaded CLIP: model, tokenizer, preprocessing, and where it came from.
#[derive(Debug, Clone)]
pub struct Clip {
    /// The network.
    pub model: ClipModel,
    /// The tokenizer.
    pub tokenizer: ClipTokenizer,
    /// Image preprocessing for whole-image embeddings.
    pub preprocess: Preprocess,
    /// The id or folder it was loaded from (recorded in caches).
    pub model_id: String,
    /// sha256 of the weights file (`None` for an in-memory model): with `model_id` it keys
    /// the feature cache, so that new weights in the same folder are not mistaken for the
    /// old ones.
    pub weights_sha256: Option<String>,
    /// Words of the training texts (`training_words.json`, models trained by
    /// `clipgrasp train-clip`); `None` for models without one (real CLIP). See
    /// [`crate::vocab::unknown_words_in`].
    pub training_words: Option<BTreeSet<String>>,
    /// The folder the files were read from (`None` for an in-memory model). Later stages
    /// read their own per-model settings from it (`clipgrasp_query::QueryDefaults`).
    pub dir: Option<PathBuf>,
}

/// Read every tensor of a checkpoint file (`.safetensors`, or a PyTorch zip `.bin`).
pub fn read_checkpoint(path: &Path) -> Result<TensorStore> {
    let is_st = path.extension().is_some_and(|e| e == "safetensors");
    let map: HashMap<String, Tensor> = if is_st {
        let bytes = std::fs::read(path).map_err(crate::error::io_err(path))?;
        candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| {
            EncoderError::BadFile {
                path: path.to_path_buf(),
                msg: format!("not a readable safetensors file: {e}"),
            }
        })?
    } else {
        candle_core::pickle::read_all(path)
            .map_err(|e| EncoderError::BadFile {
                path: path.to_path_buf(),
                msg: format!(
                    "cannot read this PyTorch checkpoint ({e}); convert it to model.safetensors"
                ),
            })?
            .into_iter()
            .collect()
    };
    TensorStore::new(map, path)
}

fn weights_in(dir: &Path) -> Result<PathBuf> {
    for n in ["model.safetensors", "pytorch_model.bin"] {
        let p = dir.join(n);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(EncoderError::NoWeights {
        dir: dir.to_path_buf(),
    })
}

impl Clip {
    /// Load from a folder, or from the hub when `spec` is not an existing folder and looks
    /// like an id (`owner/name`).
    pub fn load(spec: &str) -> Result<Self> {
        let p = Path::new(spec);
        if p.is_dir() {
            return Self::from_dir(p, spec);
        }
        if spec.contains('/') && !spec.starts_with('.') && !spec.starts_with('/') {
            let dir = hub_download(spec)?;
            return Self::from_dir(&dir, spec);
        }
        Err(EncoderError::Invalid(format!(
            "--model {spec}: no such folder (pass a folder with config.json and \
             model.safetensors, or a hub id like openai/clip-vit-base-patch32)"
        )))
    }

    /// Load from a local folder.
    pub fn from_dir(dir: &Path, model_id: &str) -> Result<Self> {
        let cfg_path = dir.join("config.json");
        if !cfg_path.is_file() {
            return Err(EncoderError::Invalid(format!(
                "{}: no config.json (need the Hugging Face CLIP layout: config.json + \
                 model.safetensors)",
                dir.display()
            )));
        }
        let cfg = ClipConfig::from_file(&cfg_path)?;
        let weights = weights_in(dir)?;
        let weights_sha256 = Some(crate::hash::sha256_hex(
            &std::fs::read(&weights).map_err(crate::error::io_err(&weights))?,
        ));
        let store = read_checkpoint(&weights)?;
        let model = ClipModel::from_store(cfg, &store)?;
        let tokenizer = ClipTokenizer::from_model_dir(dir)?;
        if tokenizer.vocab_size() > model.text.vocab_size {
            return Err(EncoderError::Config(format!(
                "tokenizer has {} ids but the token embedding only {} rows",
                tokenizer.vocab_size(),
                model.text.vocab_size
            )));
        }
        let preprocess = Preprocess::from_model_dir(dir, model.vision.image_size)?;
        let training_words = crate::vocab::read_training_words(dir)?;
        Ok(Self {
            model,
            tokenizer,
            preprocess,
            model_id: model_id.to_string(),
            weights_sha256,
            training_words,
            dir: Some(dir.to_path_buf()),
        })
    }

    /// Wrap an in-memory model (benchmarks, tests) with the bundled tokenizer.
    pub fn from_model(model: ClipModel, model_id: &str) -> Result<Self> {
        let preprocess = Preprocess::clip(model.vision.image_size);
        Ok(Self {
            model,
            tokenizer: ClipTokenizer::bundled()?,
            preprocess,
            model_id: model_id.to_string(),
            weights_sha256: None,
            training_words: None,
            dir: None,
        })
    }

    /// Words of `text` never seen in training (see [`crate::vocab::unknown_words_in`]).
    pub fn unknown_words(&self, text: &str) -> Vec<String> {
        match &self.training_words {
            Some(v) => crate::vocab::unknown_words_in(v, text),
            None => Vec::new(),
        }
    }

    /// Normalised text embedding and the token ids it came from.
    pub fn embed_text(&self, text: &str) -> Result<(Vec<u32>, Vec<f32>)> {
        let ids = self.tokenizer.encode(text)?;
        let ids: Vec<u32> = ids
            .into_iter()
            .take(self.model.text.max_positions)
            .collect();
        let e = l2_normalize(&self.model.text.forward_ids(&ids)?)?;
        Ok((ids, e.to_vec1()?))
    }

    /// Normalised whole-image embeddings (CLIP preprocessing), batched.
    pub fn embed_images(&self, imgs: &[RgbImage]) -> Result<Vec<Vec<f32>>> {
        if imgs.is_empty() {
            return Ok(Vec::new());
        }
        let c = self.preprocess.crop;
        let mut buf = Vec::with_capacity(imgs.len() * 3 * c * c);
        for im in imgs {
            if im.width() == 0 || im.height() == 0 {
                return Err(EncoderError::Invalid("empty image".into()));
            }
            self.preprocess.apply(im, &mut buf);
        }
        let x = Tensor::from_vec(buf, (imgs.len(), 3, c, c), &Device::Cpu)?;
        let e = l2_normalize(&self.model.vision.forward(&x)?)?;
        Ok(e.to_vec2()?)
    }
}

/// Fetch `config.json` and the weights of `id` through hf-hub (cache first).
#[cfg(feature = "hub")]
pub fn hub_download(id: &str) -> Result<PathBuf> {
    let hint = |why: String| {
        EncoderError::Hub(format!(
            "cannot download {id} (offline?): pass --model <DIR> with config.json and \
             model.safetensors ({why})"
        ))
    };
    let cache = hf_hub::Cache::from_env();
    let crepo = cache.model(id.to_string());
    if let Some(cfg) = crepo.get("config.json") {
        let has_w =
            crepo.get("model.safetensors").is_some() || crepo.get("pytorch_model.bin").is_some();
        if has_w {
            if let Some(dir) = cfg.parent() {
                return Ok(dir.to_path_buf());
            }
        }
    }
    let offline = std::env::var("HF_HUB_OFFLINE").is_ok_and(|v| v == "1" || v == "true");
    if offline {
        return Err(hint(
            "HF_HUB_OFFLINE is set and it is not in the cache".into(),
        ));
    }
    let api = hf_hub::api::sync::ApiBuilder::from_env()
        .with_progress(true)
        .build()
        .map_err(|e| hint(e.to_string()))?;
    let repo = api.model(id.to_string());
    let cfg = repo.get("config.json").map_err(|e| hint(e.to_string()))?;
    if repo.get("model.safetensors").is_err() {
        repo.get("pytorch_model.bin")
            .map_err(|e| hint(format!("no model.safetensors or pytorch_model.bin: {e}")))?;
    }
    for optional in [
        "tokenizer.json",
        "vocab.json",
        "merges.txt",
        "preprocessor_config.json",
    ] {
        let _ = repo.get(optional);
    }
    cfg.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| hint("bad cache path".into()))
}

/// Without the `hub` feature, ids cannot be resolved.
#[cfg(not(feature = "hub"))]
pub fn hub_download(id: &str) -> Result<PathBuf> {
    Err(EncoderError::Hub(format!(
        "cannot download {id}: built without the `hub` feature; pass --model <DIR> with \
         config.json and model.safetensors"
    )))
}
