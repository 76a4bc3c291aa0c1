//! Feature-map files and the content-keyed cache of `clipgrasp encode`.
//!
//! One safetensors file per image: tensor `features`, f16, shape `[h, w, D]` (row-major grid,
//! cell `(i, j)` centred at pixel `((j + 0.5) * cell_w, (i + 0.5) * cell_h)`), metadata (all
//! strings): `model`, `mode`, `settings` (JSON), `image_sha256`, `image_width`, `image_height`,
//! `cell_w`, `cell_h`, `grid` ("centre(i,j) = ((j+0.5)*cell_w, (i+0.5)*cell_h) px"), `format`.
//! File name: `<first 16 hex of sha256(image bytes)>-<first 12 hex of sha256(model | mode |
//! settings)>.safetensors`, so the same image with the same encoder is found again and skipped.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use half::f16;
use safetensors::tensor::{Dtype, TensorView};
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

/// Cache file name for an image hash and an encoder identity.
pub fn cache_file_name(image_sha: &str, model: &str, mode: &str, settings: &str) -> String {
    let key = sha256_hex(format!("{model}|{mode}|{settings}").as_bytes());
    format!(
        "{}-{}.safetensors",
        &image_sha[..16.min(image_sha.len())],
        &key[..12]
    )
}

/// Write `path` atomically (`<name>.tmp` then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    {
        let mut f = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(bytes).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io_err(path))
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
    write_atomic(path, &out)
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
