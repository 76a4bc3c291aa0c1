//! Per-pixel CLIP feature maps.
//!
//! **Sliding window** (the paper's "CLIP feature encoder"): for each cell of a stride-`s` grid,
//! the `w x w` window centred on the cell centre is cropped, resized to the model input with
//! the same Pillow-bicubic filter as whole images, normalised, encoded, L2-normalised.
//! Grid: `gh = H / s`, `gw = W / s` (integer division); the centre of cell `(i, j)` (row, column)
//! is pixel position `(x, y) = (s*j + s/2, s*i + s/2)` in the continuous convention where pixel
//! `(c, r)` covers `[c, c+1) x [r, r+1)`. The window covers pixels
//! `x0 = round(cx - w/2) .. x0 + w` (same for y). **Borders:** pixels outside the image are
//! replicated from the nearest edge pixel (clamp-to-edge padding), so every window is full size.
//! **Multi-scale**: one window size per scale, each scale a feature level of its own
//! ([`Clip::window_levels`]; LERF keeps every scale and picks the best per query), or, with
//! `average_scales`, the normalised per-scale features averaged and normalised again.
//!
//! **Regions** ([`Clip::region_features`]): each region of a proposer's level (see
//! `regions.rs`) is cropped once (outside pixels blanked, padded to a square), encoded once,
//! and every cell of the stride grid takes the embedding of the region painted on its centre
//! pixel; the result is a table of embeddings and index maps ([`RegionFeatures`]).
//!
//! **Dense** (MaskCLIP, Zhou et al. 2022): the image is resized so that its shortest side is
//! `size` and both sides are multiples of the patch size, one forward per image with the
//! positional embedding interpolated, patch tokens through the last block's value path;
//! grid = the patch grid, cell `(i, j)` centred at `((j + 0.5) * W / gw, (i + 0.5) * H / gh)`.

use candle_core::{Device, Tensor};
use clipgrasp_core::Progress;
use image::RgbImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{EncoderError, Result};
use crate::load::Clip;
use crate::model::l2_normalize;
use crate::preprocess::{normalize_into, normalize_to_slice};
use crate::regions::{paint_level, region_crop, RegionLevel, UNCOVERED};
use crate::resample::{resize, Filter};

fn d_window() -> usize {
    40
}
fn d_stride() -> usize {
    8
}
fn d_batch() -> usize {
    32
}
fn d_dense_size() -> usize {
    448
}

/// Settings of the sliding-window encoder.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct WindowParams {
    /// Window side in pixels (the paper: 30-50; default 40). Ignored when `scales` is set.
    #[serde(default = "d_window")]
    pub window: usize,
    /// Grid stride in pixels (default 8).
    #[serde(default = "d_stride")]
    pub stride: usize,
    /// Several window sides, one feature level each; empty = just `window`.
    #[serde(default)]
    pub scales: Vec<usize>,
    /// Average the scales into one level instead (the earlier multi-scale mode).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub average_scales: bool,
    /// Crops per forward pass.
    #[serde(default = "d_batch")]
    pub batch: usize,
    /// Model input side for each crop; `None` = the model's `image_size` (224 for CLIP B).
    /// Smaller sides are faster (positional embedding interpolated) but not what CLIP saw.
    #[serde(default)]
    pub input_size: Option<usize>,
}

impl Default for WindowParams {
    fn default() -> Self {
        Self {
            window: d_window(),
            stride: d_stride(),
            scales: Vec::new(),
            average_scales: false,
            batch: d_batch(),
            input_size: None,
        }
    }
}

impl WindowParams {
    /// The window sides actually used.
    pub fn windows(&self) -> Vec<usize> {
        if self.scales.is_empty() {
            vec![self.window]
        } else {
            self.scales.clone()
        }
    }

    /// Levels the encoder writes: one per scale, or one when averaged.
    pub fn level_count(&self) -> usize {
        if self.average_scales {
            1
        } else {
            self.windows().len()
        }
    }

    fn validate(&self) -> Result<()> {
        if self.stride == 0 || self.batch == 0 || self.windows().contains(&0) {
            return Err(EncoderError::Invalid(format!(
                "window sizes {:?}, stride {} and batch {} must all be > 0",
                self.windows(),
                self.stride,
                self.batch
            )));
        }
        Ok(())
    }
}

fn d_region_stride() -> usize {
    4
}
fn d_context() -> f32 {
    0.1
}
fn d_min_side() -> u32 {
    16
}
fn d_fill() -> [u8; 3] {
    [255, 255, 255]
}

/// Settings of region encoding (serde defaults).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RegionParams {
    /// Stride of the cell grid that samples the painted regions (pixels; default 4).
    #[serde(default = "d_region_stride")]
    pub stride: usize,
    /// Margin around a region's box, as a fraction of the box side on each side (default 0.1).
    #[serde(default = "d_context")]
    pub context: f32,
    /// Smallest crop side in pixels (default 16): tiny regions keep some context.
    #[serde(default = "d_min_side")]
    pub min_side: u32,
    /// Colour of the blanked pixels outside the region (default white, the scenes' background).
    #[serde(default = "d_fill")]
    pub fill: [u8; 3],
    /// Crops per forward pass.
    #[serde(default = "d_batch")]
    pub batch: usize,
    /// Model input side for each crop; `None` = the model's `image_size`.
    #[serde(default)]
    pub input_size: Option<usize>,
}

impl Default for RegionParams {
    fn default() -> Self {
        Self {
            stride: d_region_stride(),
            context: d_context(),
            min_side: d_min_side(),
            fill: d_fill(),
            batch: d_batch(),
            input_size: None,
        }
    }
}

/// Settings of the dense (MaskCLIP) encoder.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DenseParams {
    /// Shortest side of the network input in pixels (rounded to patch multiples; default 448).
    #[serde(default = "d_dense_size")]
    pub size: usize,
}

impl Default for DenseParams {
    fn default() -> Self {
        Self {
            size: d_dense_size(),
        }
    }
}

/// A feature map: `h x w` cells of `dim` L2-normalised features, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    /// Grid rows.
    pub h: usize,
    /// Grid columns.
    pub w: usize,
    /// Feature dimension.
    pub dim: usize,
    /// `h * w * dim` values, cell `(i, j)` at `(i * w + j) * dim`.
    pub data: Vec<f32>,
    /// Source image width in pixels.
    pub image_width: usize,
    /// Source image height in pixels.
    pub image_height: usize,
    /// Cell width in source pixels: cell `(i, j)` is centred at x = `(j + 0.5) * cell_w`.
    pub cell_w: f32,
    /// Cell height in source pixels: centred at y = `(i + 0.5) * cell_h`.
    pub cell_h: f32,
}

impl FeatureMap {
    /// Features of cell `(i, j)`.
    pub fn cell(&self, i: usize, j: usize) -> &[f32] {
        let o = (i * self.w + j) * self.dim;
        &self.data[o..o + self.dim]
    }

    /// Pixel centre `(x, y)` of cell `(i, j)`.
    pub fn centre(&self, i: usize, j: usize) -> (f32, f32) {
        (
            (j as f32 + 0.5) * self.cell_w,
            (i as f32 + 0.5) * self.cell_h,
        )
    }

    /// Cosine similarity of every cell with a normalised embedding, `h * w` row-major.
    pub fn similarity(&self, e: &[f32]) -> Vec<f32> {
        self.data
            .chunks_exact(self.dim)
            .map(|c| c.iter().zip(e).map(|(a, b)| a * b).sum())
            .collect()
    }
}

/// Copy the `win x win` window with top-left `(x0, y0)` (may be outside) with edge clamping.
pub fn crop_clamped(img: &RgbImage, x0: i64, y0: i64, win: usize) -> RgbImage {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let raw = img.as_raw();
    let mut out = Vec::with_capacity(win * win * 3);
    for dy in 0..win as i64 {
        let y = (y0 + dy).clamp(0, h - 1);
        for dx in 0..win as i64 {
            let x = (x0 + dx).clamp(0, w - 1);
            let o = ((y * w + x) * 3) as usize;
            out.extend_from_slice(&raw[o..o + 3]);
        }
    }
    RgbImage::from_raw(win as u32, win as u32, out).unwrap_or_default()
}

/// The window of side `win` around cell `(i, j)` of a stride-`s` grid, as an image.
pub fn window_crop(img: &RgbImage, i: usize, j: usize, s: usize, win: usize) -> RgbImage {
    let cx = (s * j) as f64 + s as f64 / 2.0;
    let cy = (s * i) as f64 + s as f64 / 2.0;
    let x0 = (cx - win as f64 / 2.0).round() as i64;
    let y0 = (cy - win as f64 / 2.0).round() as i64;
    crop_clamped(img, x0, y0, win)
}

impl Clip {
    /// Sliding-window feature map of `img` (see the module docs): one window side, or the
    /// average of `p.scales`.
    pub fn window_features(
        &self,
        img: &RgbImage,
        p: &WindowParams,
        progress: &dyn Progress,
    ) -> Result<FeatureMap> {
        let mut maps = self.window_levels(img, p, progress)?;
        if maps.len() == 1 {
            return Ok(maps.swap_remove(0));
        }
        let mut acc = maps.swap_remove(0);
        for m in &maps {
            for (a, v) in acc.data.iter_mut().zip(&m.data) {
                *a += v;
            }
        }
        let dim = acc.dim;
        for c in acc.data.chunks_exact_mut(dim) {
            let nrm = c.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
            c.iter_mut().for_each(|v| *v /= nrm);
        }
        Ok(acc)
    }

    /// One sliding-window feature map per window side of `p.windows()` (the levels of
    /// multi-scale windows; `average_scales` is ignored here).
    pub fn window_levels(
        &self,
        img: &RgbImage,
        p: &WindowParams,
        progress: &dyn Progress,
    ) -> Result<Vec<FeatureMap>> {
        p.validate()?;
        let (iw, ih) = (img.width() as usize, img.height() as usize);
        let (gh, gw) = (ih / p.stride, iw / p.stride);
        if gh == 0 || gw == 0 {
            return Err(EncoderError::Invalid(format!(
                "image {iw}x{ih} is smaller than the stride {}",
                p.stride
            )));
        }
        let input = self.crop_input(p.input_size)?;
        let n = gh * gw;
        let mut maps = Vec::new();
        for &win in &p.windows() {
            let data = self.encode_crops(n, p.batch, input, progress, |cell| {
                window_crop(img, cell / gw, cell % gw, p.stride, win)
            })?;
            maps.push(FeatureMap {
                h: gh,
                w: gw,
                dim: self.model.dim(),
                data,
                image_width: iw,
                image_height: ih,
                cell_w: p.stride as f32,
                cell_h: p.stride as f32,
            });
        }
        Ok(maps)
    }

    /// The crop input side: `input` or the model's, a positive multiple of the patch.
    fn crop_input(&self, input: Option<usize>) -> Result<usize> {
        let vis = &self.model.vision;
        let input = input.unwrap_or(vis.image_size);
        if input == 0 || !input.is_multiple_of(vis.patch) {
            return Err(EncoderError::Invalid(format!(
                "crop input size {input} must be a positive multiple of the patch size {}",
                vis.patch
            )));
        }
        Ok(input)
    }

    /// Encodes `n` crops made by `crop(k)` in batches: `n x dim` L2-normalised embeddings.
    fn encode_crops(
        &self,
        n: usize,
        batch: usize,
        input: usize,
        progress: &dyn Progress,
        crop: impl Fn(usize) -> RgbImage + Sync,
    ) -> Result<Vec<f32>> {
        let dim = self.model.dim();
        let per = 3 * input * input;
        let mean = self.preprocess.mean;
        let std = self.preprocess.std;
        let batch = batch.max(1);
        let mut out = Vec::with_capacity(n * dim);
        let mut buf = vec![0f32; batch.min(n.max(1)) * per];
        let mut start = 0;
        while start < n {
            let b = batch.min(n - start);
            buf[..b * per]
                .par_chunks_mut(per)
                .enumerate()
                .for_each(|(k, dst)| {
                    let c = crop(start + k);
                    let r = if c.width() as usize == input && c.height() as usize == input {
                        c
                    } else {
                        resize(&c, input, input, Filter::Bicubic)
                    };
                    normalize_to_slice(&r, 0, 0, input, input, &mean, &std, dst);
                });
            let x = Tensor::from_slice(&buf[..b * per], (b, 3, input, input), &Device::Cpu)?;
            let e: Vec<f32> = l2_normalize(&self.model.vision.forward(&x)?)?
                .flatten_all()?
                .to_vec1()?;
            out.extend_from_slice(&e);
            progress.advance(b as u64);
            start += b;
        }
        Ok(out)
    }

    /// Region features of `img` (see the module docs): the regions of every level that the
    /// centre pixel of some cell of the stride-`p.stride` grid shows are encoded once each.
    pub fn region_features(
        &self,
        img: &RgbImage,
        levels: &[RegionLevel],
        p: &RegionParams,
        progress: &dyn Progress,
    ) -> Result<RegionFeatures> {
        let (iw, ih) = (img.width() as usize, img.height() as usize);
        if p.stride == 0 || p.batch == 0 {
            return Err(EncoderError::Invalid(format!(
                "region stride {} and batch {} must be > 0",
                p.stride, p.batch
            )));
        }
        let (gh, gw) = (ih / p.stride, iw / p.stride);
        if gh == 0 || gw == 0 || levels.is_empty() {
            return Err(EncoderError::Invalid(format!(
                "image {iw}x{ih} with stride {} and {} region levels: nothing to encode",
                p.stride,
                levels.len()
            )));
        }
        let input = self.crop_input(p.input_size)?;
        let cells = gh * gw;
        let mut index = vec![0u32; levels.len() * cells];
        // (level, region) of every table row.
        let mut rows: Vec<(usize, usize)> = Vec::new();
        for (k, level) in levels.iter().enumerate() {
            if (level.width as usize, level.height as usize) != (iw, ih) {
                return Err(EncoderError::Invalid(format!(
                    "region level {k} is {}x{} for a {iw}x{ih} image",
                    level.width, level.height
                )));
            }
            let labels = paint_level(level)?;
            let mut row_of: std::collections::HashMap<u32, u32> = Default::default();
            for i in 0..gh {
                for j in 0..gw {
                    let x = (j * p.stride + p.stride / 2).min(iw - 1);
                    let y = (i * p.stride + p.stride / 2).min(ih - 1);
                    let l = labels[y * iw + x];
                    if l == UNCOVERED {
                        return Err(EncoderError::Invalid(format!(
                            "region level {k} of a {iw}x{ih} image has no region"
                        )));
                    }
                    let r = *row_of.entry(l).or_insert_with(|| {
                        rows.push((k, l as usize));
                        (rows.len() - 1) as u32
                    });
                    index[k * cells + i * gw + j] = r;
                }
            }
        }
        let table = self.encode_crops(rows.len(), p.batch, input, progress, |r| {
            let (k, l) = rows[r];
            region_crop(img, &levels[k].regions[l], p.context, p.min_side, p.fill)
        })?;
        Ok(RegionFeatures {
            table,
            dim: self.model.dim(),
            index,
            levels: levels.len(),
            grid: FeatureMap {
                h: gh,
                w: gw,
                dim: self.model.dim(),
                data: Vec::new(),
                image_width: iw,
                image_height: ih,
                cell_w: p.stride as f32,
                cell_h: p.stride as f32,
            },
        })
    }

    /// Input size `(width, height)` of the dense path for an `iw x ih` image.
    pub fn dense_input_size(&self, iw: usize, ih: usize, p: &DenseParams) -> (usize, usize) {
        let patch = self.model.vision.patch;
        let short = iw.min(ih).max(1) as f64;
        let scale = p.size as f64 / short;
        let r = |v: usize| (((v as f64 * scale) / patch as f64).round() as usize).max(1) * patch;
        (r(iw), r(ih))
    }

    /// Dense MaskCLIP feature map of `img` (see the module docs).
    pub fn dense_features(&self, img: &RgbImage, p: &DenseParams) -> Result<FeatureMap> {
        let (iw, ih) = (img.width() as usize, img.height() as usize);
        if iw == 0 || ih == 0 || p.size == 0 {
            return Err(EncoderError::Invalid(format!(
                "dense encoding of a {iw}x{ih} image at size {}",
                p.size
            )));
        }
        let (tw, th) = self.dense_input_size(iw, ih, p);
        let r = if (tw, th) == (iw, ih) {
            img.clone()
        } else {
            resize(img, tw, th, Filter::Bicubic)
        };
        let mut v = Vec::with_capacity(3 * tw * th);
        normalize_into(
            &r,
            0,
            0,
            tw,
            th,
            &self.preprocess.mean,
            &self.preprocess.std,
            &mut v,
        );
        let x = Tensor::from_vec(v, (1, 3, th, tw), &Device::Cpu)?;
        self.dense_from_pixels(&x, iw, ih)
    }

    /// Dense features of an already normalised `[1, 3, H, W]` input, mapped onto an
    /// `iw x ih` source image.
    pub fn dense_from_pixels(&self, x: &Tensor, iw: usize, ih: usize) -> Result<FeatureMap> {
        let f = l2_normalize(&self.model.vision.forward_dense(x)?)?;
        let (_, gh, gw, dim) = f.dims4()?;
        Ok(FeatureMap {
            h: gh,
            w: gw,
            dim,
            data: f.flatten_all()?.to_vec1()?,
            image_width: iw,
            image_height: ih,
            cell_w: iw as f32 / gw as f32,
            cell_h: ih as f32 / gh as f32,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn crop_clamps_at_borders() {
        let img = RgbImage::from_fn(16, 16, |x, y| image::Rgb([x as u8, y as u8, 0]));
        // cell (0, 0), stride 8: centre (4, 4), window 12 -> x0 = y0 = -2
        let c = window_crop(&img, 0, 0, 8, 12);
        assert_eq!(c.get_pixel(0, 0).0, [0, 0, 0]);
        assert_eq!(c.get_pixel(2, 3).0, [0, 1, 0]);
        assert_eq!(c.get_pixel(11, 11).0, [9, 9, 0]);
        // last cell (1, 1): centre (12, 12), x0 = 6, clamped at 15
        let c = window_crop(&img, 1, 1, 8, 12);
        assert_eq!(c.get_pixel(0, 0).0, [6, 6, 0]);
        assert_eq!(c.get_pixel(11, 11).0, [15, 15, 0]);
    }
}

/// Region features of one image: a table of embeddings and, per level, the table row of
/// every grid cell (see the module header).
#[derive(Debug, Clone, PartialEq)]
pub struct RegionFeatures {
    /// `rows x dim` L2-normalised embeddings.
    pub table: Vec<f32>,
    pub dim: usize,
    /// `levels x h x w` table rows.
    pub index: Vec<u32>,
    pub levels: usize,
    /// The grid geometry (its `data` is empty).
    pub grid: FeatureMap,
}

impl RegionFeatures {
    /// Table rows.
    pub fn rows(&self) -> usize {
        self.table.len() / self.dim.max(1)
    }

    /// The dense map of one level.
    pub fn level(&self, k: usize) -> Result<FeatureMap> {
        let cells = self.grid.h * self.grid.w;
        if k >= self.levels {
            return Err(EncoderError::Invalid(format!(
                "level {k} requested of a file with {} levels",
                self.levels
            )));
        }
        let rows = self.rows();
        let mut data = Vec::with_capacity(cells * self.dim);
        for &r in &self.index[k * cells..(k + 1) * cells] {
            let r = r as usize;
            if r >= rows {
                return Err(EncoderError::Invalid(format!(
                    "index row {r} outside the table of {rows} rows"
                )));
            }
            data.extend_from_slice(&self.table[r * self.dim..(r + 1) * self.dim]);
        }
        Ok(FeatureMap {
            data,
            dim: self.dim,
            ..self.grid.clone()
        })
    }
}
