//! Checkpoints of the radiance field as safetensors, written atomically (temp file + rename).
//!
//! `rgb.safetensors`: tensors `density [nx, ny, nz]` and `sh [nx, ny, nz, 3 * (deg+1)^2]` (f32),
//! metadata `format = clipgrasp-rgb-v1`, the grid box and voxel, SH degree, density shift and
//! reference length, and the training state (`step`, `train_seconds`, `stage`).
//! `rgb_optim.safetensors`: the Adam moments of the same grid, for `--resume` only.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use clipgrasp_core::{write_atomic_with, Aabb, CoreError};
use glam::Vec3;
use safetensors::{tensor::TensorView, Dtype, SafeTensors};

use crate::error::FieldError;
use crate::grid::GridGeom;
use crate::rgb::RadianceField;

pub const FORMAT: &str = "clipgrasp-rgb-v1";

/// Training progress stored with the parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrainState {
    pub step: u64,
    pub train_seconds: f64,
    pub stage: usize,
}

fn f32_bytes(v: &[f32]) -> &[u8] {
    bytemuck::cast_slice(v)
}

/// Writes f32 `tensors` + `meta` to `path` as safetensors, atomically
/// ([`clipgrasp_core::write_atomic_with`]).
pub fn write_tensors(
    path: &Path,
    tensors: &[(&str, Vec<usize>, &[f32])],
    meta: HashMap<String, String>,
) -> Result<(), CoreError> {
    write_atomic_with(path, |tmp| {
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .map(|(name, shape, data)| {
                let view = TensorView::new(Dtype::F32, shape.clone(), f32_bytes(data))
                    .map_err(|e| std::io::Error::other(format!("tensor {name}: {e}")))?;
                Ok((name.to_string(), view))
            })
            .collect::<std::io::Result<_>>()?;
        safetensors::serialize_to_file(views, Some(meta), tmp).map_err(|e| match e {
            safetensors::SafeTensorError::IoError(io) => io,
            e => std::io::Error::other(e.to_string()),
        })
    })
}

/// Saves the field and its training state.
pub fn save_field(path: &Path, f: &RadianceField, state: TrainState) -> Result<(), CoreError> {
    let r = f.geom.res;
    let m = f.geom.aabb.min;
    let meta: HashMap<String, String> = [
        ("format", FORMAT.to_string()),
        ("aabb_min", format!("{} {} {}", m.x, m.y, m.z)),
        ("voxel", f.geom.voxel.to_string()),
        ("sh_degree", f.sh_degree.to_string()),
        ("density_shift", f.density_shift.to_string()),
        ("ref_len", f.ref_len.to_string()),
        ("step", state.step.to_string()),
        ("train_seconds", state.train_seconds.to_string()),
        ("stage", state.stage.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    write_tensors(
        path,
        &[
            ("density", vec![r[0], r[1], r[2]], &f.density),
            ("sh", vec![r[0], r[1], r[2], f.channels()], &f.sh),
        ],
        meta,
    )
}

/// A memory-mapped safetensors file.
pub struct Mapped {
    path: PathBuf,
    map: memmap2::Mmap,
}

impl Mapped {
    pub fn open(path: &Path) -> Result<Self, FieldError> {
        let file = std::fs::File::open(path).map_err(|cause| FieldError::CheckpointIo {
            path: path.to_path_buf(),
            cause,
        })?;
        // SAFETY: the file is opened read-only; clipgrasp replaces checkpoints by rename, never
        // in place, so the mapped bytes do not change underneath us.
        let map =
            unsafe { memmap2::Mmap::map(&file) }.map_err(|cause| FieldError::CheckpointIo {
                path: path.to_path_buf(),
                cause,
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            map,
        })
    }

    fn invalid(&self, message: impl Into<String>) -> FieldError {
        FieldError::CheckpointInvalid {
            path: self.path.clone(),
            message: message.into(),
        }
    }

    pub fn parse(&self) -> Result<(SafeTensors<'_>, HashMap<String, String>), FieldError> {
        let (_, meta) =
            SafeTensors::read_metadata(&self.map).map_err(|e| self.invalid(e.to_string()))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let st = SafeTensors::deserialize(&self.map).map_err(|e| self.invalid(e.to_string()))?;
        Ok((st, meta))
    }

    /// Tensor `name` as f32 with the expected shape.
    pub fn tensor(
        &self,
        st: &SafeTensors<'_>,
        name: &str,
        shape: &[usize],
    ) -> Result<Vec<f32>, FieldError> {
        let t = st
            .tensor(name)
            .map_err(|_| self.invalid(format!("missing tensor `{name}`")))?;
        if t.dtype() != Dtype::F32 || t.shape() != shape {
            return Err(self.invalid(format!(
                "tensor `{name}` is {:?} {:?}, expected F32 {shape:?}",
                t.dtype(),
                t.shape()
            )));
        }
        let mut out = crate::mem::zeroed(t.data().len() / 4);
        for (o, b) in out.iter_mut().zip(t.data().chunks_exact(4)) {
            *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        Ok(out)
    }
}

fn meta_get<T: std::str::FromStr>(
    m: &Mapped,
    meta: &HashMap<String, String>,
    key: &str,
) -> Result<T, FieldError> {
    meta.get(key)
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| m.invalid(format!("metadata `{key}` missing or malformed")))
}

/// The grid geometry stored with a field: metadata `aabb_min` ("x y z") and `voxel`, and the
/// resolution `res` (from the shape of its main tensor).
pub fn geom_from_meta(
    meta: &HashMap<String, String>,
    res: [usize; 3],
    path: &Path,
) -> Result<GridGeom, FieldError> {
    let bad = |message: &str| FieldError::CheckpointInvalid {
        path: path.to_path_buf(),
        message: message.to_string(),
    };
    let min: Vec<f32> = meta
        .get("aabb_min")
        .map(|s| s.split(' ').filter_map(|v| v.parse().ok()).collect())
        .unwrap_or_default();
    if min.len() != 3 || !min.iter().all(|v| v.is_finite()) {
        return Err(bad(
            "metadata `aabb_min` malformed (three finite numbers expected)",
        ));
    }
    let voxel: f32 = meta
        .get("voxel")
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| bad("metadata `voxel` missing or malformed"))?;
    if !(voxel.is_finite() && voxel > 0.0) {
        return Err(bad(&format!(
            "metadata `voxel` = {voxel}: a positive, finite grid spacing expected"
        )));
    }
    let minv = Vec3::new(min[0], min[1], min[2]);
    let max = minv
        + Vec3::new(
            res[0] as f32 - 1.0,
            res[1] as f32 - 1.0,
            res[2] as f32 - 1.0,
        ) * voxel;
    Ok(GridGeom {
        aabb: Aabb::new(minv, max),
        res,
        voxel,
    })
}

/// Loads a field saved by [`save_field`].
pub fn load_field(path: &Path) -> Result<(RadianceField, TrainState), FieldError> {
    let m = Mapped::open(path)?;
    let (st, meta) = m.parse()?;
    if meta.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(m.invalid(format!(
            "metadata `format` is {:?}, expected {FORMAT:?}",
            meta.get("format")
        )));
    }
    let sh_degree: u32 = meta_get(&m, &meta, "sh_degree")?;
    if sh_degree > 2 {
        return Err(m.invalid(format!("sh_degree {sh_degree} > 2 is not supported")));
    }
    let dshape = st
        .tensor("density")
        .map_err(|_| m.invalid("missing tensor `density`"))?
        .shape()
        .to_vec();
    if dshape.len() != 3 || dshape.iter().any(|&d| d < 2) {
        return Err(m.invalid(format!(
            "tensor `density` has shape {dshape:?}, expected [nx, ny, nz] with each >= 2"
        )));
    }
    let res = [dshape[0], dshape[1], dshape[2]];
    let geom = geom_from_meta(&meta, res, path)?;
    let mut f = RadianceField::new(
        geom,
        sh_degree,
        meta_get(&m, &meta, "density_shift")?,
        meta_get(&m, &meta, "ref_len")?,
    );
    f.density = m.tensor(&st, "density", &dshape)?;
    f.sh = m.tensor(&st, "sh", &[res[0], res[1], res[2], f.channels()])?;
    let state = TrainState {
        step: meta_get(&m, &meta, "step")?,
        train_seconds: meta_get(&m, &meta, "train_seconds")?,
        stage: meta_get(&m, &meta, "stage")?,
    };
    Ok((f, state))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_garbage_rejected() {
        let dir = tempfile::tempdir().expect("tempdir");
        let geom = GridGeom::with_voxel(Aabb::cube(0.5), 0.25);
        let mut f = RadianceField::new(geom, 1, -2.5, 0.1);
        f.density
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = i as f32);
        f.sh.iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = -(i as f32));
        let p = dir.path().join("rgb.safetensors");
        let st = TrainState {
            step: 7,
            train_seconds: 1.5,
            stage: 2,
        };
        save_field(&p, &f, st).expect("save");
        let (g, s) = load_field(&p).expect("load");
        assert_eq!(s, st);
        assert_eq!(g.geom, f.geom);
        assert_eq!(g.density, f.density);
        assert_eq!(g.sh, f.sh);
        assert_eq!((g.sh_degree, g.density_shift, g.ref_len), (1, -2.5, 0.1));
        let bad = dir.path().join("bad.safetensors");
        std::fs::write(&bad, b"garbage").expect("write");
        let e = match load_field(&bad) {
            Ok(_) => panic!("garbage must fail"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains("bad.safetensors"), "{e}");
    }

    #[test]
    fn grid_spacing_must_be_positive_and_finite() {
        let meta = |voxel: &str, min: &str| -> HashMap<String, String> {
            [("voxel", voxel), ("aabb_min", min)]
                .into_iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        };
        let p = Path::new("rgb.safetensors");
        let g = geom_from_meta(&meta("0.25", "-0.5 -0.5 -0.5"), [5, 5, 5], p).expect("good");
        assert_eq!(g.aabb.max, Vec3::splat(0.5));
        for (v, min, needle) in [
            ("0", "0 0 0", "`voxel` = 0"),
            ("-0.1", "0 0 0", "`voxel` = -0.1"),
            ("NaN", "0 0 0", "`voxel` = NaN"),
            ("inf", "0 0 0", "`voxel` = inf"),
            ("0.1", "0 NaN 0", "`aabb_min` malformed"),
        ] {
            let e = geom_from_meta(&meta(v, min), [5, 5, 5], p)
                .map(|_| ())
                .expect_err(needle)
                .to_string();
            assert!(e.contains(needle) && e.contains("rgb.safetensors"), "{e}");
        }
    }
}
