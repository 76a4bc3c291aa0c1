//! Feature-map files and the content-keyed cache of `clipgrasp encode`.
//!
//! One safetensors file per image: tensor `features`, f16, shape `[h, w, D]` (row-major grid,
//! cell `(i, j)` centred at pixel `((j + 0.5) * cell_w, (i + 0.5) * cell_h)`), metadata (all
//! strings): `model`, `mode`, `settings` (JSON), `image_sha256`, `image_width`, `image_height`,
//! `cell_w`, `cell_h`, `grid` ("centre(i,j) = ((j+0.5)*cell_w, (i+0.5)*cell_h) px"), `format`.
//! File name: `<first 16 hex of sha256(image bytes)>-<first 12 hex of sha256(model | mode |
//! settings)>.safetensors`, so the same image with the same encoder is found again and skipped.
//!
//! `index.json` ([`FeatureIndex`]) lists a folder's files: the encoder identity, the feature
//! dimension, and per frame the image, its sha256 and its feature file. `clipgrasp train
//! feature` matches frames to feature maps by the sha256.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use half::f16;
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{io_err, EncoderError, Result};
use crate::features::FeatureMap;

/// Format tag written in the metadata.
pub const FORMAT: &str = "clipgrasp-features-v1";

/// Hex sha256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Name of a feature folder's index.
pub const INDEX_FILE: &str = "index.json";

/// `index.json` of a feature folder, written by every encoder mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureIndex {
    /// Always [`FORMAT`].
    pub format: String,
    /// The encoder's model id (a folder's canonical path or a hub id).
    pub model: String,
    /// `window`, `dense` or `oracle`.
    pub mode: String,
    /// The mode's settings ([`crate::WindowParams`], [`crate::DenseParams`] or the oracle's
    /// stride), part of each file's cache key.
    pub settings: serde_json::Value,
    /// Feature dimension (the model's joint embedding width).
    pub dim: usize,
    /// How a cell maps to pixels (documentation for readers of the files).
    #[serde(default)]
    pub grid: String,
    /// The dataset that was encoded.
    pub data: PathBuf,
    /// Oracle mode: distinct descriptions embedded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub descriptions: Option<usize>,
    pub frames: Vec<IndexFrame>,
}

/// One frame of a [`FeatureIndex`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IndexFrame {
    /// `file_path` as the transforms file gives it.
    pub file_path: String,
    /// The image file encoded.
    pub image: PathBuf,
    /// Its feature file, relative to the folder.
    pub features: String,
    /// sha256 of the image file's bytes.
    pub sha256: String,
}

/// What the grid of a feature file means, as `index.json` documents it.
pub const GRID_DOC: &str = "feature cell (i, j) (row, column) of a file is centred at pixel \
     ((j + 0.5) * cell_w, (i + 0.5) * cell_h); cell_w, cell_h in each file's metadata \
     (window mode and oracle: cell = stride)";

impl FeatureIndex {
    /// Reads `<dir>/index.json`.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(INDEX_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| EncoderError::Io {
            path: path.clone(),
            source: std::io::Error::new(
                e.kind(),
                format!("{e} (is it a folder written by `clipgrasp encode`?)"),
            ),
        })?;
        let index: FeatureIndex = serde_json::from_str(&text).map_err(|e| EncoderError::Json {
            path: path.clone(),
            msg: e.to_string(),
        })?;
        if index.format != FORMAT {
            return Err(EncoderError::Json {
                path,
                msg: format!("format {:?}, expected {FORMAT:?}", index.format),
            });
        }
        Ok(index)
    }

    /// Writes `<dir>/index.json` atomically and returns its path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf> {
        let path = dir.join(INDEX_FILE);
        clipgrasp_core::write_json_atomic(&path, self)?;
        Ok(path)
    }

    /// The feature file of each image, by the image's sha256.
    pub fn by_sha(&self) -> HashMap<&str, PathBuf> {
        self.frames
            .iter()
            .map(|f| (f.sha256.as_str(), PathBuf::from(&f.features)))
            .collect()
    }
}

/// Cache file name for an image hash and an encoder identity.
pub fn cache_file_name(image_sha: &str, model: &str, mode: &str, settings: &str) -> String {
    let key = sha256_hex(format!("{model}|{mode}|{settings}").as_bytes());
    format!(
        "{}-{}.safetensors",
        &image_sha[..16.min(image_sha.len())],
        &key[..12]
    )
}

/// Save a feature map (f16) with metadata; `meta` adds to the geometry fields.
pub fn save_feature_map(
    path: &Path,
    fm: &FeatureMap,
    meta: &HashMap<String, String>,
) -> Result<()> {
    let bytes: Vec<u8> = fm
        .data
        .iter()
        .flat_map(|&v| f16::from_f32(v).to_le_bytes())
        .collect();
    let view = TensorView::new(Dtype::F16, vec![fm.h, fm.w, fm.dim], &bytes)
        .map_err(|e| EncoderError::Invalid(format!("feature tensor: {e}")))?;
    let mut m = meta.clone();
    m.insert("format".into(), FORMAT.into());
    m.insert("image_width".into(), fm.image_width.to_string());
    m.insert("image_height".into(), fm.image_height.to_string());
    m.insert("cell_w".into(), fm.cell_w.to_string());
    m.insert("cell_h".into(), fm.cell_h.to_string());
    m.insert(
        "grid".into(),
        "centre(i,j) = ((j+0.5)*cell_w, (i+0.5)*cell_h) px, row i, column j".into(),
    );
    let out = safetensors::serialize([("features", view)], Some(m))
        .map_err(|e| EncoderError::Invalid(format!("serialise {}: {e}", path.display())))?;
    Ok(clipgrasp_core::write_atomic(path, &out)?)
}

/// A feature map read back, with its metadata.
#[derive(Debug, Clone)]
pub struct LoadedFeatureMap {
    /// The map (f32).
    pub map: FeatureMap,
    /// All metadata strings.
    pub meta: HashMap<String, String>,
}

/// Read a feature-map file written by [`save_feature_map`].
pub fn load_feature_map(path: &Path) -> Result<LoadedFeatureMap> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let bad = |m: String| EncoderError::Json {
        path: path.to_path_buf(),
        msg: m,
    };
    let (_, md) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = md.metadata().clone().unwrap_or_default();
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let t = st
        .tensor("features")
        .map_err(|_| bad("no tensor `features`".into()))?;
    let shape = t.shape().to_vec();
    if shape.len() != 3 {
        return Err(bad(format!(
            "`features` has shape {shape:?}, expected [h, w, D]"
        )));
    }
    let data: Vec<f32> = match t.dtype() {
        Dtype::F16 => t
            .data()
            .chunks_exact(2)
            .map(|c| f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        Dtype::F32 => t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        d => {
            return Err(bad(format!(
                "`features` has dtype {d:?}, expected F16 or F32"
            )))
        }
    };
    let num = |k: &str| -> Result<f32> {
        meta.get(k)
            .and_then(|v| v.parse::<f32>().ok())
            .ok_or_else(|| bad(format!("metadata `{k}` missing or not a number")))
    };
    let map = FeatureMap {
        h: shape[0],
        w: shape[1],
        dim: shape[2],
        data,
        image_width: num("image_width")? as usize,
        image_height: num("image_height")? as usize,
        cell_w: num("cell_w")?,
        cell_h: num("cell_h")?,
    };
    Ok(LoadedFeatureMap { map, meta })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn index_roundtrip_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let index = FeatureIndex {
            format: FORMAT.into(),
            model: "m".into(),
            mode: "window".into(),
            settings: serde_json::json!({"window": 40}),
            dim: 4,
            grid: GRID_DOC.into(),
            data: dir.path().join("transforms.json"),
            descriptions: None,
            frames: vec![IndexFrame {
                file_path: "r_0".into(),
                image: dir.path().join("r_0.png"),
                features: "abc-def.safetensors".into(),
                sha256: "abc".into(),
            }],
        };
        let p = index.write(dir.path()).unwrap();
        assert_eq!(p, dir.path().join(INDEX_FILE));
        let back = FeatureIndex::read(dir.path()).unwrap();
        assert_eq!(back, index);
        assert_eq!(back.by_sha()["abc"], PathBuf::from("abc-def.safetensors"));
        // Not an index: the error names the file.
        std::fs::write(&p, r#"{"format": "other"}"#).unwrap();
        let e = FeatureIndex::read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("index.json"), "{e}");
        let none = tempfile::tempdir().unwrap();
        let e = FeatureIndex::read(none.path()).unwrap_err().to_string();
        assert!(e.contains("clipgrasp encode"), "{e}");
    }

    #[test]
    fn roundtrip_f16() {
        let dir = tempfile::tempdir().unwrap();
        let fm = FeatureMap {
            h: 2,
            w: 3,
            dim: 4,
            data: (0..24).map(|v| v as f32 / 7.0 - 1.0).collect(),
            image_width: 24,
            image_height: 16,
            cell_w: 8.0,
            cell_h: 8.0,
        };
        let p = dir.path().join("a.safetensors");
        let mut meta = HashMap::new();
        meta.insert("model".to_string(), "m".to_string());
        save_feature_map(&p, &fm, &meta).unwrap();
        assert!(!dir.path().join("a.safetensors.tmp").exists());
        let l = load_feature_map(&p).unwrap();
        assert_eq!((l.map.h, l.map.w, l.map.dim), (2, 3, 4));
        assert_eq!(l.meta["model"], "m");
        assert_eq!(l.map.centre(1, 2), (20.0, 12.0));
        for (a, b) in l.map.data.iter().zip(&fm.data) {
            assert!((a - b).abs() < 1e-3);
        }
    }

    #[test]
    fn names_depend_on_settings() {
        let s = sha256_hex(b"img");
        assert_ne!(
            cache_file_name(&s, "m", "window", "{\"w\":40}"),
            cache_file_name(&s, "m", "window", "{\"w\":30}")
        );
        assert!(cache_file_name(&s, "m", "dense", "{}").starts_with(&s[..16]));
    }
}
