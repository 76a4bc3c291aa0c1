//! Feature-map files and the content-keyed cache of `clipgrasp encode`.
//!
//! One safetensors file per image: tensor `features`, f16, shape `[h, w, D]` (row-major grid,
//! cell `(i, j)` centred at pixel `((j + 0.5) * cell_w, (i + 0.5) * cell_h)`), metadata (all
//! strings): `model`, `mode`, `settings` (JSON), `image_sha256`, `image_width`, `image_height`,
//! `cell_w`, `cell_h`, `grid` ("centre(i,j) = ((j+0.5)*cell_w, (i+0.5)*cell_h) px"), `format`.
//! File name: `<first 16 hex of sha256(image bytes)>-<first 12 hex of sha256(model | mode |
//! settings)>.safetensors`, so the same image with the same encoder is found again and skipped.
//!
//! **Levels** (multi-scale windows, region proposals): a window file with levels holds
//! `features` of shape `[L, h, w, D]`; a region file holds the feature table `table` `[R, D]`
//! (one row per encoded region, f16) and the index maps `index` `[L, h, w]` (u32: the table row
//! of each cell at each level), with `levels` = L in the metadata: a region's embedding is
//! stored once, not once per cell. [`load_feature_levels`] reads all three layouts as one
//! [`FeatureMap`] per level.
//!
//! `index.json` ([`FeatureIndex`]) lists a folder's files: the encoder identity, the feature
//! dimension, and per frame the image, its sha256 and its feature file. `clipgrasp train
//! feature` matches frames to feature maps by the sha256.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use half::f16;
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};

use crate::error::{io_err, EncoderError, Result};
use crate::features::{FeatureMap, RegionFeatures};

/// Format tag written in the metadata.
pub const FORMAT: &str = "clipgrasp-features-v1";

pub use crate::hash::sha256_hex;

/// Name of a feature folder's index.
pub const INDEX_FILE: &str = "index.json";

/// `index.json` of a feature folder, written by every encoder mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureIndex {
    /// Always [`FORMAT`].
    pub format: String,
    /// The encoder's model id (a folder's canonical path or a hub id).
    pub model: String,
    /// sha256 of its weights file (see `Clip::weights_sha256`; absent in older indexes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_sha256: Option<String>,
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
    /// The feature levels every file holds, finest first (empty: one level).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub levels: Vec<crate::regions::LevelInfo>,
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
            cause: std::io::Error::new(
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

    /// Number of feature levels of the folder's files (at least 1).
    pub fn level_count(&self) -> usize {
        self.levels.len().max(1)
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

fn f16_bytes(v: &[f32]) -> Vec<u8> {
    v.iter()
        .flat_map(|&x| f16::from_f32(x).to_le_bytes())
        .collect()
}

fn geometry_meta(fm: &FeatureMap, meta: &HashMap<String, String>) -> HashMap<String, String> {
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
    m
}

fn write_tensors(
    path: &Path,
    tensors: Vec<(&str, TensorView<'_>)>,
    meta: HashMap<String, String>,
) -> Result<()> {
    let out = safetensors::serialize(tensors, Some(meta))
        .map_err(|e| EncoderError::Invalid(format!("serialise {}: {e}", path.display())))?;
    Ok(clipgrasp_core::write_atomic(path, &out)?)
}

/// Save a feature map (f16) with metadata; `meta` adds to the geometry fields.
pub fn save_feature_map(
    path: &Path,
    fm: &FeatureMap,
    meta: &HashMap<String, String>,
) -> Result<()> {
    let bytes = f16_bytes(&fm.data);
    let view = TensorView::new(Dtype::F16, vec![fm.h, fm.w, fm.dim], &bytes)
        .map_err(|e| EncoderError::Invalid(format!("feature tensor: {e}")))?;
    write_tensors(path, vec![("features", view)], geometry_meta(fm, meta))
}

/// Save one feature map per level (same grid and dimension), `features` `[L, h, w, D]`.
pub fn save_feature_levels(
    path: &Path,
    levels: &[FeatureMap],
    meta: &HashMap<String, String>,
) -> Result<()> {
    let Some(first) = levels.first() else {
        return Err(EncoderError::Invalid("no feature level to save".into()));
    };
    if let Some(l) = levels
        .iter()
        .find(|l| (l.h, l.w, l.dim) != (first.h, first.w, first.dim))
    {
        return Err(EncoderError::Invalid(format!(
            "feature levels of different shapes: {:?} and {:?}",
            (first.h, first.w, first.dim),
            (l.h, l.w, l.dim)
        )));
    }
    let data: Vec<f32> = levels.iter().flat_map(|l| l.data.iter().copied()).collect();
    let bytes = f16_bytes(&data);
    let view = TensorView::new(
        Dtype::F16,
        vec![levels.len(), first.h, first.w, first.dim],
        &bytes,
    )
    .map_err(|e| EncoderError::Invalid(format!("feature tensor: {e}")))?;
    let mut m = geometry_meta(first, meta);
    m.insert("levels".into(), levels.len().to_string());
    write_tensors(path, vec![("features", view)], m)
}

/// Save region features: `table` `[R, D]` f16 and `index` `[L, h, w]` u32.
pub fn save_region_features(
    path: &Path,
    rf: &RegionFeatures,
    meta: &HashMap<String, String>,
) -> Result<()> {
    let cells = rf.grid.h * rf.grid.w;
    if rf.index.len() != rf.levels * cells || !rf.table.len().is_multiple_of(rf.dim.max(1)) {
        return Err(EncoderError::Invalid(format!(
            "region features: index of {} values for {} levels of {}x{} cells, table of {} values of dimension {}",
            rf.index.len(),
            rf.levels,
            rf.grid.h,
            rf.grid.w,
            rf.table.len(),
            rf.dim
        )));
    }
    let tb = f16_bytes(&rf.table);
    let ib: Vec<u8> = rf.index.iter().flat_map(|v| v.to_le_bytes()).collect();
    let table = TensorView::new(Dtype::F16, vec![rf.rows(), rf.dim], &tb)
        .map_err(|e| EncoderError::Invalid(format!("table tensor: {e}")))?;
    let index = TensorView::new(Dtype::U32, vec![rf.levels, rf.grid.h, rf.grid.w], &ib)
        .map_err(|e| EncoderError::Invalid(format!("index tensor: {e}")))?;
    let mut m = geometry_meta(&rf.grid, meta);
    m.insert("levels".into(), rf.levels.to_string());
    write_tensors(path, vec![("table", table), ("index", index)], m)
}

/// A feature map read back, with its metadata.
#[derive(Debug, Clone)]
pub struct LoadedFeatureMap {
    /// The map (f32).
    pub map: FeatureMap,
    /// All metadata strings.
    pub meta: HashMap<String, String>,
}

/// Feature levels read back: one map per level, and the metadata.
#[derive(Debug, Clone)]
pub struct LoadedLevels {
    pub levels: Vec<FeatureMap>,
    pub meta: HashMap<String, String>,
}

/// Read the first (or only) level of a feature file (see [`load_feature_levels`]).
pub fn load_feature_map(path: &Path) -> Result<LoadedFeatureMap> {
    let mut l = load_feature_levels(path)?;
    let map = l.levels.swap_remove(0);
    Ok(LoadedFeatureMap { map, meta: l.meta })
}

fn floats(t: &TensorView<'_>, what: &str) -> std::result::Result<Vec<f32>, String> {
    match t.dtype() {
        Dtype::F16 => Ok(t
            .data()
            .chunks_exact(2)
            .map(|c| f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect()),
        Dtype::F32 => Ok(t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()),
        d => Err(format!("`{what}` has dtype {d:?}, expected F16 or F32")),
    }
}

/// Read a feature file in any of its layouts (a map, levels of maps, or a region table with
/// index maps): one [`FeatureMap`] per level.
pub fn load_feature_levels(path: &Path) -> Result<LoadedLevels> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let bad = |m: String| EncoderError::BadFile {
        path: path.to_path_buf(),
        msg: format!("not a feature file: {m}"),
    };
    let (_, md) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = md.metadata().clone().unwrap_or_default();
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let num = |k: &str| -> Result<f32> {
        meta.get(k)
            .and_then(|v| v.parse::<f32>().ok())
            .ok_or_else(|| bad(format!("metadata `{k}` missing or not a number")))
    };
    let grid = |h: usize, w: usize, dim: usize, data: Vec<f32>| -> Result<FeatureMap> {
        Ok(FeatureMap {
            h,
            w,
            dim,
            data,
            image_width: num("image_width")? as usize,
            image_height: num("image_height")? as usize,
            cell_w: num("cell_w")?,
            cell_h: num("cell_h")?,
        })
    };
    if let Ok(t) = st.tensor("table") {
        let ix = st
            .tensor("index")
            .map_err(|_| bad("a `table` but no `index` tensor".into()))?;
        let (ts, is) = (t.shape().to_vec(), ix.shape().to_vec());
        if ts.len() != 2 || is.len() != 3 || ix.dtype() != Dtype::U32 {
            return Err(bad(format!(
                "`table` {ts:?} and `index` {is:?} ({:?}): expected [R, D] and [L, h, w] u32",
                ix.dtype()
            )));
        }
        let rf = RegionFeatures {
            table: floats(&t, "table").map_err(bad)?,
            dim: ts[1],
            index: ix
                .data()
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            levels: is[0],
            grid: grid(is[1], is[2], ts[1], Vec::new())?,
        };
        if rf.levels == 0 {
            return Err(bad("`index` has no level".into()));
        }
        let levels = (0..rf.levels)
            .map(|k| rf.level(k).map_err(|e| bad(e.to_string())))
            .collect::<Result<Vec<_>>>()?;
        return Ok(LoadedLevels { levels, meta });
    }
    let t = st
        .tensor("features")
        .map_err(|_| bad("no tensor `features` (nor `table` + `index`)".into()))?;
    let shape = t.shape().to_vec();
    if shape.contains(&0) {
        return Err(bad(format!(
            "`features` has shape {shape:?}: a map without cells or channels"
        )));
    }
    let data = floats(&t, "features").map_err(bad)?;
    let levels = match shape.len() {
        3 => vec![grid(shape[0], shape[1], shape[2], data)?],
        4 if shape[0] > 0 => {
            let per = shape[1] * shape[2] * shape[3];
            data.chunks_exact(per.max(1))
                .map(|c| grid(shape[1], shape[2], shape[3], c.to_vec()))
                .collect::<Result<Vec<_>>>()?
        }
        _ => {
            return Err(bad(format!(
                "`features` has shape {shape:?}, expected [h, w, D] or [L, h, w, D]"
            )))
        }
    };
    Ok(LoadedLevels { levels, meta })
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
            model_sha256: None,
            mode: "window".into(),
            settings: serde_json::json!({"window": 40}),
            dim: 4,
            grid: GRID_DOC.into(),
            data: dir.path().join("transforms.json"),
            descriptions: None,
            levels: vec![],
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
    fn a_map_without_cells_is_an_error() {
        // Found by clipgrasp-fuzz: `features` [2, 0, 3, 4] read as zero levels, and
        // `load_feature_map` panicked taking the first.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.safetensors");
        let view = TensorView::new(Dtype::F16, vec![2, 0, 3, 4], &[]).unwrap();
        let meta: HashMap<String, String> = [
            ("image_width", "24"),
            ("image_height", "16"),
            ("cell_w", "8"),
            ("cell_h", "8"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        std::fs::write(
            &p,
            safetensors::serialize([("features", view)], Some(meta)).unwrap(),
        )
        .unwrap();
        let e = load_feature_map(&p).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "{}: not a feature file: `features` has shape [2, 0, 3, 4]: a map without cells or channels",
                p.display()
            )
        );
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

    fn grid(dim: usize, data: Vec<f32>) -> FeatureMap {
        FeatureMap {
            h: 1,
            w: 2,
            dim,
            data,
            image_width: 16,
            image_height: 8,
            cell_w: 8.0,
            cell_h: 8.0,
        }
    }

    #[test]
    fn levels_and_region_tables_roundtrip() {
        let dir = tempfile::tempdir().unwrap();
        let meta = HashMap::new();
        // Two window levels.
        let a = grid(2, vec![1.0, 0.0, 0.0, 1.0]);
        let b = grid(2, vec![0.5, 0.5, -0.5, 0.25]);
        let p = dir.path().join("w.safetensors");
        save_feature_levels(&p, &[a.clone(), b.clone()], &meta).unwrap();
        let l = load_feature_levels(&p).unwrap();
        assert_eq!(l.levels, vec![a.clone(), b.clone()]);
        assert_eq!(l.meta["levels"], "2");
        assert_eq!(load_feature_map(&p).unwrap().map, a);
        // A table of 3 rows; level 0 uses rows 2 and 0, level 1 row 1 twice.
        let rf = RegionFeatures {
            table: vec![1.0, 0.0, 0.0, 1.0, 0.5, -0.5],
            dim: 2,
            index: vec![2, 0, 1, 1],
            levels: 2,
            grid: grid(2, vec![]),
        };
        let p = dir.path().join("r.safetensors");
        save_region_features(&p, &rf, &meta).unwrap();
        let l = load_feature_levels(&p).unwrap();
        assert_eq!(l.levels.len(), 2);
        assert_eq!(l.levels[0].data, vec![0.5, -0.5, 1.0, 0.0]);
        assert_eq!(l.levels[1].data, vec![0.0, 1.0, 0.0, 1.0]);
        assert!(rf.level(2).is_err());
        // An index past the table is refused with the file's name.
        let bad = RegionFeatures {
            index: vec![3, 0, 0, 0],
            ..rf
        };
        save_region_features(&p, &bad, &meta).unwrap();
        let e = load_feature_levels(&p).unwrap_err().to_string();
        assert!(e.contains("r.safetensors") && e.contains("row 3"), "{e}");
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
