//! SAM as a region proposer: the Segment Anything Model (Kirillov et al., "Segment Anything",
//! ICCV 2023) prompted with a grid of points, its three multimask outputs kept as three levels.
//!
//! LangSplat (Qin et al., "LangSplat: 3D Language Gaussian Splatting", CVPR 2024, Sec. 3.2)
//! takes SAM's three outputs per point prompt as the semantic levels subpart, part and whole,
//! filters and de-duplicates each level on its own and paints each level separately; so does
//! [`SamProposer`]: output 0 is level "subpart", 1 "part", 2 "whole" (finest first).
//!
//! The network is candle-transformers' `segment_anything` (ViT-B image encoder, or MobileSAM's
//! TinyViT; prompt encoder; two-way transformer) with a mask decoder of ours on candle's
//! `TwoWayTransformer` (`FastMaskDecoder`: the same tensors and the reference's arithmetic,
//! several times faster on a CPU than candle's `MaskDecoder`; both are checked against the
//! reference by the fixture of `fixtures/sam/make_decoder_fixture.py`). The automatic mask
//! generator is ours, following the reference `SamAutomaticMaskGenerator` of the `segment-anything` package
//! (candle's `generate_masks` is unfinished):
//! 1. the image's longest side is resized to 1024 (Pillow's bilinear filter, as torchvision's
//!    `resize` on a PIL image; sides `int(side * 1024 / longest + 0.5)`), normalised with SAM's
//!    pixel mean and std and zero-padded to 1024x1024 at the bottom and right; the image
//!    embedding is computed once per image;
//! 2. a grid of `points_per_side`^2 foreground points (cell centres, rows outer) goes through
//!    the prompt encoder and the mask decoder in batches of `points_per_batch`, with multimask
//!    output: three mask logits (256x256) and three predicted IoUs per point;
//! 3. a mask is kept if its predicted IoU is `> pred_iou_thresh` (the filter is off at 0); its
//!    logits are upsampled bilinearly (half-pixel centres, as `F.interpolate(...,
//!    align_corners=False)`) to 1024x1024, cropped to the resized image and upsampled again to
//!    the image size; its stability score, the IoU of the mask thresholded at `mask_threshold +
//!    stability_score_offset` with the mask thresholded at `mask_threshold -
//!    stability_score_offset`, must be `>= stability_score_thresh` (off at 0);
//! 4. the binary mask is `logit > mask_threshold`; empty masks and masks smaller than
//!    `min_region_fraction` of the image are dropped (the reference instead removes small
//!    islands and holes, with OpenCV, when `min_mask_region_area > 0`);
//! 5. within each level, greedy box non-maximum suppression by predicted IoU: a mask whose
//!    box overlaps a kept higher-scored box with IoU `> box_nms_thresh` is dropped (the
//!    reference runs one NMS over the three outputs together; boxes here are `[x0, y0, x1,
//!    y1)`, the reference's `x1`/`y1` are inclusive).
//!
//! Not done: the reference's crop layers (`crop_n_layers`, default 0 there too).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, IndexOp, Module, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{VarBuilder, VarMap};
use candle_transformers::models::segment_anything::prompt_encoder::PromptEncoder;
use candle_transformers::models::segment_anything::sam::Sam;
use candle_transformers::models::segment_anything::transformer::TwoWayTransformer;
use image::RgbImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cache::sha256_hex;
use crate::error::{io_err, EncoderError, Result};
use crate::regions::{LevelInfo, Region, RegionLevel, RegionProposer};
use crate::resample::{resize, Filter};

/// SAM's input side (the longest image side is resized to it, the rest padded).
const IMAGE_SIZE: usize = 1024;
/// Side of the image embedding grid (1024 / 16).
const EMBED_GRID: usize = 64;
/// Channels of the prompt and image embeddings.
const PROMPT_DIM: usize = 256;
/// Side of the mask decoder's low-resolution masks.
const LOW_RES: usize = 256;
/// SAM's multimask outputs per point prompt, one level each.
const LEVELS: usize = 3;

/// Which SAM image encoder the weights are for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SamVariant {
    /// SAM ViT-B (embed dim 768, depth 12, 12 heads, global attention in blocks 2, 5, 8, 11).
    #[serde(rename = "vit_b")]
    VitB,
    /// MobileSAM's TinyViT-5M encoder (much faster on a CPU) with SAM's prompt encoder and
    /// mask decoder.
    #[serde(rename = "tiny")]
    Tiny,
}

impl SamVariant {
    /// The name used in settings and messages ("vit_b", "tiny").
    pub fn name(self) -> &'static str {
        match self {
            Self::VitB => "vit_b",
            Self::Tiny => "tiny",
        }
    }

    fn build(self, vb: VarBuilder) -> candle_core::Result<Sam> {
        match self {
            Self::VitB => Sam::new(768, 12, 12, &[2, 5, 8, 11], vb),
            Self::Tiny => Sam::new_tiny(vb),
        }
    }

    /// Every tensor this variant reads, with its shape, in the order the model asks for them.
    pub fn expected_tensors(self) -> Result<Vec<(String, Vec<usize>)>> {
        let asked = Arc::new(Mutex::new(Vec::new()));
        let vb =
            VarBuilder::from_backend(Box::new(Recorder(asked.clone())), DType::F32, Device::Cpu);
        self.build(vb)?;
        let mut seen = std::collections::HashSet::new();
        let list = asked
            .lock()
            .map_err(|_| EncoderError::Invalid("tensor recorder poisoned".into()))?
            .iter()
            .filter(|(n, _)| seen.insert(n.clone()))
            .cloned()
            .collect();
        Ok(list)
    }

    /// Writes random weights of this variant to a safetensors file (for tests and timings),
    /// the same for the same `seed`: candle's initialisers through a `VarMap` give each
    /// tensor's shape and scale; every tensor is then redrawn from a seeded normal with the
    /// standard deviation of its initialiser's draw, and the tensors they leave all zero
    /// (embeddings of positions, relative positions, ...) except biases and running means from
    /// N(0, 0.02^2) (N(0, 1) for the prompt encoder's Gaussian matrix); constant non-zero
    /// tensors (norm weights, running variances) are kept.
    pub fn write_random_weights(self, path: &Path) -> Result<()> {
        self.write_seeded_weights(path, 0)
    }

    /// [`SamVariant::write_random_weights`] with another seed.
    pub fn write_seeded_weights(self, path: &Path, seed: u64) -> Result<()> {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        self.build(VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
        {
            let data = varmap
                .data()
                .lock()
                .map_err(|_| EncoderError::Invalid("var map poisoned".into()))?;
            let mut names: Vec<&String> = data.keys().collect();
            names.sort();
            let mut state = seed ^ 0x5EED_5A11;
            let mut normal = move || {
                // SplitMix64 -> two uniforms -> Box-Muller.
                let mut next = || {
                    state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
                    let mut z = state;
                    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
                };
                let (u, v) = (next().max(1e-300), next());
                ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
            };
            for name in names {
                let var = &data[name];
                let t = var.as_tensor();
                let vals: Vec<f32> = t.flatten_all()?.to_vec1()?;
                let n = vals.len().max(1) as f64;
                let mean = vals.iter().map(|&v| v as f64).sum::<f64>() / n;
                let sd = (vals.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
                let zero = vals.iter().all(|&v| v == 0.0);
                let std = if !zero && sd > 0.0 {
                    sd as f32
                } else if zero && !(name.ends_with("bias") || name.ends_with("running_mean")) {
                    if name.ends_with("positional_encoding_gaussian_matrix") {
                        1.0
                    } else {
                        0.02
                    }
                } else {
                    continue;
                };
                let drawn: Vec<f32> = (0..vals.len()).map(|_| std * normal()).collect();
                var.set(&Tensor::from_vec(drawn, t.shape(), &dev)?)?;
            }
        }
        varmap.save(path).map_err(|e| EncoderError::Weights {
            path: path.to_path_buf(),
            msg: format!("cannot write random SAM weights: {e}"),
        })
    }
}

/// A `VarBuilder` backend that hands out zero-stride zeros and notes what was asked for.
/// Tensor names and shapes, in the order asked for.
type Asked = Arc<Mutex<Vec<(String, Vec<usize>)>>>;

struct Recorder(Asked);

impl SimpleBackend for Recorder {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _h: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        if let Ok(mut v) = self.0.lock() {
            v.push((name.to_string(), s.dims().to_vec()));
        }
        // Small tensors contiguous (some constructors index into them), large ones zero-stride
        // (ViT-B's would otherwise take 375 MB just to be counted).
        if s.elem_count() <= 1 << 16 {
            Tensor::zeros(s, dtype, dev)
        } else {
            Tensor::zeros((), dtype, dev)?.broadcast_as(s)
        }
    }

    fn get_unchecked(
        &self,
        name: &str,
        _dtype: DType,
        _dev: &Device,
    ) -> candle_core::Result<Tensor> {
        candle_core::bail!("tensor {name} requested without a shape")
    }

    fn contains_tensor(&self, _name: &str) -> bool {
        true
    }
}

/// Settings of the SAM region proposer (serde defaults; the reference generator's defaults
/// except `points_per_side`, 32 there, 16 here for the CPU).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamParams {
    /// The safetensors file of SAM's weights, in the layout of the PyTorch checkpoints
    /// (`image_encoder.*`, `prompt_encoder.*`, `mask_decoder.*`), e.g. candle's conversions
    /// `sam_vit_b_01ec64.safetensors` or `mobile_sam-tiny-vitt.safetensors`.
    pub weights: PathBuf,
    /// Which image encoder the weights are for.
    pub variant: SamVariant,
    /// Point prompts per image side (points_per_side^2 prompts per image).
    pub points_per_side: usize,
    /// Point prompts run through the mask decoder at once (memory: about 30 MB each).
    pub points_per_batch: usize,
    /// Keep masks whose predicted IoU is above this (0: no filter).
    pub pred_iou_thresh: f32,
    /// Keep masks whose stability score is at least this (0: no filter).
    pub stability_score_thresh: f32,
    /// The shift of the logit cut-off for the stability score.
    pub stability_score_offset: f32,
    /// Logit cut-off of the binary masks.
    pub mask_threshold: f32,
    /// Box IoU above which the lower-scored of two masks of a level is dropped.
    pub box_nms_thresh: f32,
    /// Masks covering less than this fraction of the image are dropped.
    pub min_region_fraction: f32,
}

impl Default for SamParams {
    fn default() -> Self {
        Self {
            weights: PathBuf::new(),
            variant: SamVariant::VitB,
            points_per_side: 16,
            points_per_batch: 64,
            pred_iou_thresh: 0.88,
            stability_score_thresh: 0.95,
            stability_score_offset: 1.0,
            mask_threshold: 0.0,
            box_nms_thresh: 0.7,
            min_region_fraction: 0.0005,
        }
    }
}

impl SamParams {
    fn validate(&self) -> Result<()> {
        let bad =
            |what: &str, v: String| Err(EncoderError::Invalid(format!("SAM setting {what} = {v}")));
        if self.points_per_side == 0 || self.points_per_side > 256 {
            return bad(
                "points_per_side",
                format!("{} (must be 1..=256)", self.points_per_side),
            );
        }
        if self.points_per_batch == 0 {
            return bad("points_per_batch", "0 (must be >= 1)".into());
        }
        for (what, v) in [
            ("pred_iou_thresh", self.pred_iou_thresh),
            ("stability_score_thresh", self.stability_score_thresh),
            ("mask_threshold", self.mask_threshold),
            ("box_nms_thresh", self.box_nms_thresh),
        ] {
            if !v.is_finite() {
                return bad(what, format!("{v} (must be finite)"));
            }
        }
        if !self.stability_score_offset.is_finite() || self.stability_score_offset < 0.0 {
            return bad(
                "stability_score_offset",
                format!("{} (must be >= 0)", self.stability_score_offset),
            );
        }
        if !(0.0..=1.0).contains(&self.min_region_fraction) {
            return bad(
                "min_region_fraction",
                format!("{} (must be in [0, 1])", self.min_region_fraction),
            );
        }
        Ok(())
    }
}

/// SAM's mask decoder, computed as the reference `MaskDecoder` does (candle's
/// `TwoWayTransformer`; the same tensors as candle's `MaskDecoder`), with two differences from
/// candle's: the stride-2 transposed convolutions of the output upscaling are matrix products
/// (candle 0.11's CPU `conv_transpose2d` is a direct loop and made the decoder several times
/// slower), and the upscaling's GELU is the exact (erf) one of the reference, where candle's
/// `Tensor::gelu` is the tanh approximation.
#[derive(Debug)]
pub(crate) struct FastMaskDecoder {
    /// iou token then the 4 mask tokens, (5, dim).
    output_tokens: Tensor,
    iou_head: Vec<candle_nn::Linear>,
    /// (dim, 4 * dim/4): columns (i, j, out) of the first 2x2 stride-2 transposed conv.
    up1: Tensor,
    up1_bias: Tensor,
    up_norm: candle_nn::LayerNorm,
    /// (dim/4, 4 * dim/8), as `up1`.
    up2: Tensor,
    up2_bias: Tensor,
    hypernetworks: Vec<Vec<candle_nn::Linear>>,
    transformer: TwoWayTransformer,
}

fn mlp(
    vb: VarBuilder,
    input: usize,
    hidden: usize,
    out: usize,
    depth: usize,
) -> candle_core::Result<Vec<candle_nn::Linear>> {
    (0..depth)
        .map(|i| {
            let a = if i == 0 { input } else { hidden };
            let b = if i + 1 == depth { out } else { hidden };
            candle_nn::linear(a, b, vb.pp("layers").pp(i))
        })
        .collect()
}

fn run_mlp(layers: &[candle_nn::Linear], x: &Tensor) -> candle_core::Result<Tensor> {
    let mut x = x.clone();
    for (i, l) in layers.iter().enumerate() {
        x = l.forward(&x)?;
        if i + 1 < layers.len() {
            x = x.relu()?;
        }
    }
    Ok(x)
}

/// A 2x2 stride-2 transposed-conv weight (in, out, 2, 2) as a matrix (in, 4 * out), columns
/// ordered (i, j, out).
fn up_matrix(w: Tensor) -> candle_core::Result<Tensor> {
    let (cin, cout, _, _) = w.dims4()?;
    w.permute((0, 2, 3, 1))?.reshape((cin, 4 * cout))
}

impl FastMaskDecoder {
    /// `dim`: the transformer's width (256 in SAM); `iou_hidden`: the IoU head's width.
    pub(crate) fn new(dim: usize, iou_hidden: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let (d4, d8) = (dim / 4, dim / 8);
        let iou_token = vb.get((1, dim), "iou_token.weight")?;
        let mask_tokens = vb.get((LEVELS + 1, dim), "mask_tokens.weight")?;
        let output_tokens = Tensor::cat(&[&iou_token, &mask_tokens], 0)?;
        let iou_head = mlp(vb.pp("iou_prediction_head"), dim, iou_hidden, LEVELS + 1, 3)?;
        let up1 = up_matrix(vb.get((dim, d4, 2, 2), "output_upscaling.0.weight")?)?;
        let up1_bias = vb.get(d4, "output_upscaling.0.bias")?;
        let up_norm = candle_nn::LayerNorm::new(
            vb.get(d4, "output_upscaling.1.weight")?,
            vb.get(d4, "output_upscaling.1.bias")?,
            1e-6,
        );
        let up2 = up_matrix(vb.get((d4, d8, 2, 2), "output_upscaling.3.weight")?)?;
        let up2_bias = vb.get(d8, "output_upscaling.3.bias")?;
        let hypernetworks = (0..=LEVELS)
            .map(|i| mlp(vb.pp("output_hypernetworks_mlps").pp(i), dim, dim, d8, 3))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let transformer = TwoWayTransformer::new(2, dim, 8, 2048, vb.pp("transformer"))?;
        Ok(Self {
            output_tokens,
            iou_head,
            up1,
            up1_bias,
            up_norm,
            up2,
            up2_bias,
            hypernetworks,
            transformer,
        })
    }

    /// The multimask outputs for a batch of prompts: mask logits `(b, 3, 4h, 4w)` row-major
    /// and predicted IoUs `(b, 3)`, from the image embedding `(1, dim, h, w)`, its positional
    /// encoding `(1, dim, h, w)`, sparse prompt embeddings `(b, n, dim)` and the dense one
    /// `(1, dim, h, w)`.
    pub(crate) fn forward_multimask(
        &self,
        image: &Tensor,
        image_pe: &Tensor,
        sparse: &Tensor,
        dense: &Tensor,
    ) -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
        let (b, _, _) = sparse.dims3()?;
        let (_, dim, h, w) = image.dims4()?;
        let (t, _) = self.output_tokens.dims2()?;
        let tokens = self.output_tokens.unsqueeze(0)?.broadcast_as((b, t, dim))?;
        let tokens = Tensor::cat(&[&tokens.contiguous()?, sparse], 1)?;
        let src = image
            .broadcast_as((b, dim, h, w))?
            .broadcast_add(dense)?
            .contiguous()?;
        let pos = image_pe.broadcast_as((b, dim, h, w))?.contiguous()?;
        let (hs, keys) = self.transformer.forward(&src, &pos, &tokens)?;
        // keys: (b, h*w, dim), pixels row-major: the upscaling as two matrix products.
        let (d4, d8) = (self.up1_bias.dim(0)?, self.up2_bias.dim(0)?);
        let x = keys.reshape((b * h * w, dim))?.matmul(&self.up1)?;
        let x = x
            .reshape((b * h * w * 4, d4))?
            .broadcast_add(&self.up1_bias)?;
        let x = self.up_norm.forward(&x)?.gelu_erf()?;
        let x = x.matmul(&self.up2)?;
        let x = x
            .reshape((b * h * w * 16, d8))?
            .broadcast_add(&self.up2_bias)?
            .gelu_erf()?
            .reshape((b, h * w * 16, d8))?;
        let hyper = (1..=LEVELS)
            .map(|i| run_mlp(&self.hypernetworks[i], &hs.i((.., i + 1))?))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let hyper = Tensor::stack(&hyper, 2)?; // (b, d8, 3)
                                               // (b, h*w*16, 3); rows (y, x, i1, j1, i2, j2) for pixel (4y + 2 i1 + i2, 4x + 2 j1 + j2).
        let m = x.matmul(&hyper)?.flatten_all()?.to_vec1::<f32>()?;
        let (oh, ow) = (4 * h, 4 * w);
        let mut masks = vec![0f32; b * LEVELS * oh * ow];
        let mut r = 0;
        for bi in 0..b {
            for y in 0..h {
                for x in 0..w {
                    for i1 in 0..2 {
                        for j1 in 0..2 {
                            for i2 in 0..2 {
                                for j2 in 0..2 {
                                    let (py, px) = (4 * y + 2 * i1 + i2, 4 * x + 2 * j1 + j2);
                                    for k in 0..LEVELS {
                                        masks[((bi * LEVELS + k) * oh + py) * ow + px] = m[r + k];
                                    }
                                    r += LEVELS;
                                }
                            }
                        }
                    }
                }
            }
        }
        let iou = run_mlp(&self.iou_head, &hs.i((.., 0))?)?
            .narrow(1, 1, LEVELS)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        Ok((masks, iou))
    }
}

/// The loaded network.
#[derive(Debug)]
struct Model {
    sam: Sam,
    prompt: PromptEncoder,
    decoder: FastMaskDecoder,
    /// The prompt encoder's positional encoding of the embedding grid, (1, 256, 64, 64).
    dense_pe: Tensor,
}

/// The image embedding of the last image (key: size and SHA-256 of the pixels).
type LastEmbedding = Arc<Mutex<Option<(String, Tensor)>>>;

/// SAM's automatic masks as three levels of regions (see the module header).
#[derive(Debug)]
pub struct SamProposer {
    params: SamParams,
    model: Arc<Model>,
    weights_sha256: String,
    last: LastEmbedding,
}

/// What a checkpoint lacks for a variant: missing names, and the first tensor of another shape
/// (name, expected, found).
struct Mismatch {
    missing: Vec<String>,
    shape: Option<(String, Vec<usize>, Vec<usize>)>,
}

impl Mismatch {
    fn of(
        variant: SamVariant,
        tensors: &std::collections::HashMap<String, Tensor>,
    ) -> Result<Self> {
        let mut m = Self {
            missing: Vec::new(),
            shape: None,
        };
        for (name, dims) in variant.expected_tensors()? {
            match tensors.get(&name) {
                None => m.missing.push(name),
                Some(t) if t.dims() != dims.as_slice() => {
                    if m.shape.is_none() {
                        m.shape = Some((name, dims, t.dims().to_vec()));
                    }
                }
                Some(_) => {}
            }
        }
        Ok(m)
    }

    fn none(&self) -> bool {
        self.missing.is_empty() && self.shape.is_none()
    }
}

/// Compares a checkpoint's tensors with what `variant` reads: one error naming the file.
fn check_tensors(
    path: &Path,
    variant: SamVariant,
    tensors: &std::collections::HashMap<String, Tensor>,
) -> Result<()> {
    let m = Mismatch::of(variant, tensors)?;
    if m.none() {
        return Ok(());
    }
    for other in [SamVariant::VitB, SamVariant::Tiny] {
        if other != variant && Mismatch::of(other, tensors)?.none() {
            return Err(EncoderError::Weights {
                path: path.to_path_buf(),
                msg: format!(
                    "holds SAM {} weights, but the settings name variant {}",
                    other.name(),
                    variant.name()
                ),
            });
        }
    }
    if !m.missing.is_empty() {
        return Err(EncoderError::MissingTensors {
            path: path.to_path_buf(),
            count: m.missing.len(),
            names: format!(
                "{} (SAM {} weights expected)",
                m.missing
                    .iter()
                    .take(20)
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", "),
                variant.name()
            ),
        });
    }
    match m.shape {
        Some((name, expected, found)) => Err(EncoderError::WeightShape {
            path: path.to_path_buf(),
            name,
            expected,
            found,
        }),
        None => Ok(()),
    }
}

impl SamProposer {
    /// Loads the weights file of `params` (read whole, checked against the variant's tensors
    /// before the model is built).
    pub fn load(params: &SamParams) -> Result<Self> {
        params.validate()?;
        let path = &params.weights;
        if path.as_os_str().is_empty() {
            return Err(EncoderError::Invalid(
                "SAM needs a weights file (setting `weights`, a .safetensors file)".into(),
            ));
        }
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| {
            EncoderError::Weights {
                path: path.clone(),
                msg: format!("not a readable safetensors file: {e}"),
            }
        })?;
        let weights_sha256 = sha256_hex(&bytes);
        drop(bytes);
        let variant = params.variant;
        check_tensors(path, variant, &tensors)?;
        let wrap = |e: candle_core::Error| EncoderError::Weights {
            path: path.clone(),
            msg: format!("cannot build SAM {}: {e}", variant.name()),
        };
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let sam = variant.build(vb.clone()).map_err(wrap)?;
        let prompt = PromptEncoder::new(
            PROMPT_DIM,
            (EMBED_GRID, EMBED_GRID),
            (IMAGE_SIZE, IMAGE_SIZE),
            16,
            vb.pp("prompt_encoder"),
        )
        .map_err(wrap)?;
        let decoder = FastMaskDecoder::new(PROMPT_DIM, 256, vb.pp("mask_decoder")).map_err(wrap)?;
        let dense_pe = prompt.get_dense_pe().map_err(wrap)?;
        Ok(Self {
            params: params.clone(),
            model: Arc::new(Model {
                sam,
                prompt,
                decoder,
                dense_pe,
            }),
            weights_sha256,
            last: LastEmbedding::default(),
        })
    }

    /// The same network with other filter settings (no reload; the embedding of the last
    /// image is shared too, so trying settings on one image costs only the mask decoding).
    /// `weights` and `variant` must be those loaded.
    pub fn with_params(&self, params: &SamParams) -> Result<Self> {
        params.validate()?;
        if params.weights != self.params.weights || params.variant != self.params.variant {
            return Err(EncoderError::Invalid(format!(
                "SAM with_params keeps the loaded weights ({}, {}); load {} ({}) instead",
                self.params.weights.display(),
                self.params.variant.name(),
                params.weights.display(),
                params.variant.name()
            )));
        }
        Ok(Self {
            params: params.clone(),
            model: self.model.clone(),
            weights_sha256: self.weights_sha256.clone(),
            last: self.last.clone(),
        })
    }

    /// The image embedding of `img` (resized and padded as SAM), (1, 256, 64, 64); reused
    /// when `img` is the last image embedded.
    fn embedding(&self, img: &RgbImage, rh: usize, rw: usize) -> Result<Tensor> {
        let key = format!(
            "{}x{}:{}",
            img.width(),
            img.height(),
            sha256_hex(img.as_raw())
        );
        if let Ok(last) = self.last.lock() {
            if let Some((k, t)) = last.as_ref() {
                if *k == key {
                    return Ok(t.clone());
                }
            }
        }
        let resized = if (rh, rw) == (img.height() as usize, img.width() as usize) {
            img.clone()
        } else {
            resize(img, rw, rh, Filter::Bilinear)
        };
        let pixels =
            Tensor::from_vec(resized.into_raw(), (rh, rw, 3), &Device::Cpu)?.permute((2, 0, 1))?;
        let t = self.model.sam.embeddings(&pixels)?;
        if let Ok(mut last) = self.last.lock() {
            *last = Some((key, t.clone()));
        }
        Ok(t)
    }

    /// The settings.
    pub fn params(&self) -> &SamParams {
        &self.params
    }

    /// The candidate of one low-resolution mask, if it passes the filters (module header,
    /// steps 3 and 4).
    fn candidate(&self, low: &[f32], iou: f32, g: &Geometry) -> Option<Candidate> {
        let p = &self.params;
        if p.pred_iou_thresh > 0.0 && (iou.is_nan() || iou <= p.pred_iou_thresh) {
            return None;
        }
        let logits = g.upsample(low);
        let stability = stability_score(&logits, p.mask_threshold, p.stability_score_offset);
        if p.stability_score_thresh > 0.0 && stability < p.stability_score_thresh {
            return None;
        }
        let w = g.w;
        let mut bits = vec![0u64; logits.len().div_ceil(64)];
        let mut bbox = [u32::MAX, u32::MAX, 0, 0];
        let mut area = 0usize;
        for (i, &v) in logits.iter().enumerate() {
            if v > p.mask_threshold {
                bits[i / 64] |= 1 << (i % 64);
                area += 1;
                let (x, y) = ((i % w) as u32, (i / w) as u32);
                bbox[0] = bbox[0].min(x);
                bbox[1] = bbox[1].min(y);
                bbox[2] = bbox[2].max(x + 1);
                bbox[3] = bbox[3].max(y + 1);
            }
        }
        if area == 0 || (area as f64) < p.min_region_fraction as f64 * logits.len() as f64 {
            return None;
        }
        Some(Candidate {
            score: iou,
            bbox,
            bits,
        })
    }
}

/// A mask that passed the filters, before NMS.
struct Candidate {
    score: f32,
    bbox: [u32; 4],
    bits: Vec<u64>,
}

impl Candidate {
    fn into_region(self) -> Region {
        let mut pixels = Vec::new();
        for (wi, &word) in self.bits.iter().enumerate() {
            let mut word = word;
            while word != 0 {
                let b = word.trailing_zeros();
                pixels.push((wi * 64) as u32 + b);
                word &= word - 1;
            }
        }
        Region {
            pixels,
            bbox: self.bbox,
            score: self.score,
        }
    }
}

/// The stability score of mask logits: the count of logits `> threshold + offset` over the
/// count of logits `> threshold - offset` (0 when the latter is 0).
pub(crate) fn stability_score(logits: &[f32], threshold: f32, offset: f32) -> f32 {
    let (hi, lo) = (threshold + offset, threshold - offset);
    let (mut inter, mut union) = (0u64, 0u64);
    for &v in logits {
        inter += (v > hi) as u64;
        union += (v > lo) as u64;
    }
    if union == 0 {
        0.0
    } else {
        inter as f32 / union as f32
    }
}

/// IoU of two boxes `[x0, y0, x1, y1)`.
pub(crate) fn box_iou(a: [u32; 4], b: [u32; 4]) -> f32 {
    let area = |r: [u32; 4]| r[2].saturating_sub(r[0]) as f64 * r[3].saturating_sub(r[1]) as f64;
    let iw = a[2].min(b[2]).saturating_sub(a[0].max(b[0])) as f64;
    let ih = a[3].min(b[3]).saturating_sub(a[1].max(b[1])) as f64;
    let inter = iw * ih;
    let union = area(a) + area(b) - inter;
    if union <= 0.0 {
        0.0
    } else {
        (inter / union) as f32
    }
}

/// Greedy non-maximum suppression: indices of the kept boxes, highest score first (ties: the
/// lower index first); a box is dropped when its IoU with a kept box is `> thresh`.
pub(crate) fn box_nms(boxes: &[[u32; 4]], scores: &[f32], thresh: f32) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len().min(scores.len())).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if keep.iter().all(|&k| box_iou(boxes[i], boxes[k]) <= thresh) {
            keep.push(i);
        }
    }
    keep
}

/// The resized size `(h, w)` of an image: longest side 1024, `int(side * scale + 0.5)`.
fn preprocess_shape(h: usize, w: usize) -> (usize, usize) {
    let scale = IMAGE_SIZE as f64 / h.max(w) as f64;
    let side = |s: usize| ((s as f64 * scale + 0.5) as usize).clamp(1, IMAGE_SIZE);
    (side(h), side(w))
}

/// The point prompts in the resized frame: cell centres of an `n` x `n` grid, rows outer.
fn point_grid(n: usize, rw: usize, rh: usize) -> Vec<[f32; 2]> {
    let offset = 1.0 / (2 * n) as f64;
    let mut pts = Vec::with_capacity(n * n);
    for iy in 0..n {
        for ix in 0..n {
            let x = offset + ix as f64 / n as f64;
            let y = offset + iy as f64 / n as f64;
            pts.push([(x * rw as f64) as f32, (y * rh as f64) as f32]);
        }
    }
    pts
}

/// Per output index: the two source indices and the weight of the second, as torch's
/// `upsample_bilinear2d` (align_corners = False) from `in_len` to `out_len`, for the first
/// `count` outputs.
fn lerp_table(in_len: usize, out_len: usize, count: usize) -> Vec<(usize, usize, f32)> {
    let scale = in_len as f32 / out_len as f32;
    (0..count)
        .map(|o| {
            let src = (scale * (o as f32 + 0.5) - 0.5).max(0.0);
            let i0 = (src as usize).min(in_len - 1);
            let i1 = (i0 + 1).min(in_len - 1);
            (i0, i1, src - i0 as f32)
        })
        .collect()
}

/// Separable bilinear resampling of a `sh` x `sw` plane with the given tables.
fn resample(
    src: &[f32],
    sh: usize,
    sw: usize,
    xt: &[(usize, usize, f32)],
    yt: &[(usize, usize, f32)],
) -> Vec<f32> {
    let ow = xt.len();
    let mut tmp = vec![0f32; sh * ow];
    for y in 0..sh {
        let row = &src[y * sw..(y + 1) * sw];
        let out = &mut tmp[y * ow..(y + 1) * ow];
        for (o, &(i0, i1, l)) in out.iter_mut().zip(xt) {
            *o = (1.0 - l) * row[i0] + l * row[i1];
        }
    }
    let mut out = vec![0f32; yt.len() * ow];
    for (oy, &(i0, i1, l)) in yt.iter().enumerate() {
        let (r0, r1) = (&tmp[i0 * ow..(i0 + 1) * ow], &tmp[i1 * ow..(i1 + 1) * ow]);
        for ((o, &a), &b) in out[oy * ow..(oy + 1) * ow].iter_mut().zip(r0).zip(r1) {
            *o = (1.0 - l) * a + l * b;
        }
    }
    out
}

/// Per output index of one axis: two source indices and the second's weight.
type Table = Vec<(usize, usize, f32)>;

/// How low-resolution masks map to the image: 256 -> 1024 (cropped to the resized image),
/// then resized image -> image.
struct Geometry {
    w: usize,
    rh: usize,
    rw: usize,
    x1: Vec<(usize, usize, f32)>,
    y1: Vec<(usize, usize, f32)>,
    /// None when the resized image is the image.
    second: Option<(Table, Table)>,
}

impl Geometry {
    fn new(h: usize, w: usize, rh: usize, rw: usize) -> Self {
        let second = ((rh, rw) != (h, w)).then(|| (lerp_table(rw, w, w), lerp_table(rh, h, h)));
        Self {
            w,
            rh,
            rw,
            x1: lerp_table(LOW_RES, IMAGE_SIZE, rw),
            y1: lerp_table(LOW_RES, IMAGE_SIZE, rh),
            second,
        }
    }

    /// Mask logits at the image size, row-major.
    fn upsample(&self, low: &[f32]) -> Vec<f32> {
        let mid = resample(low, LOW_RES, LOW_RES, &self.x1, &self.y1);
        match &self.second {
            None => mid,
            Some((xt, yt)) => resample(&mid, self.rh, self.rw, xt, yt),
        }
    }
}

impl RegionProposer for SamProposer {
    fn id(&self) -> String {
        let mut settings = serde_json::to_value(&self.params).unwrap_or_default();
        if let Some(o) = settings.as_object_mut() {
            o.remove("weights");
        }
        format!(
            "sam:{}:weights-sha256-{}:{}",
            self.params.variant.name(),
            &self.weights_sha256[..self.weights_sha256.len().min(16)],
            settings
        )
    }

    fn levels(&self) -> Vec<LevelInfo> {
        ["subpart", "part", "whole"]
            .iter()
            .enumerate()
            .map(|(i, name)| LevelInfo {
                name: (*name).to_string(),
                description: format!(
                    "SAM {} multimask output {i} of a {n}x{n} point grid (LangSplat: {name})",
                    self.params.variant.name(),
                    n = self.params.points_per_side
                ),
            })
            .collect()
    }

    fn propose(&self, img: &RgbImage) -> Result<Vec<RegionLevel>> {
        let (w, h) = (img.width() as usize, img.height() as usize);
        if w == 0 || h == 0 {
            return Err(EncoderError::Invalid(format!("image is {w}x{h}")));
        }
        let dev = Device::Cpu;
        let (rh, rw) = preprocess_shape(h, w);
        let t0 = std::time::Instant::now();
        let embedding = self.embedding(img, rh, rw)?;
        let embed_s = t0.elapsed().as_secs_f64();
        let geometry = Geometry::new(h, w, rh, rw);
        let points = point_grid(self.params.points_per_side, rw, rh);
        let mut levels: Vec<Vec<Candidate>> = (0..LEVELS).map(|_| Vec::new()).collect();
        let plane = LOW_RES * LOW_RES;
        for batch in points.chunks(self.params.points_per_batch) {
            let b = batch.len();
            let coords: Vec<f32> = batch.iter().flatten().copied().collect();
            let coords = Tensor::from_vec(coords, (b, 1, 2), &dev)?;
            let labels = Tensor::ones((b, 1), DType::F32, &dev)?;
            let m = &self.model;
            let (sparse, dense) = m.prompt.forward(Some((&coords, &labels)), None, None)?;
            let (masks, iou) =
                m.decoder
                    .forward_multimask(&embedding, &m.dense_pe, &sparse, &dense)?;
            if masks.len() != b * LEVELS * plane || iou.len() != b * LEVELS {
                return Err(EncoderError::Invalid(format!(
                    "SAM mask decoder gave {} mask values and {} IoUs for {b} points",
                    masks.len(),
                    iou.len()
                )));
            }
            let found: Vec<(usize, Candidate)> = (0..b * LEVELS)
                .into_par_iter()
                .filter_map(|i| {
                    self.candidate(&masks[i * plane..(i + 1) * plane], iou[i], &geometry)
                        .map(|c| (i % LEVELS, c))
                })
                .collect();
            for (level, c) in found {
                levels[level].push(c);
            }
        }
        tracing::debug!(
            embed_s,
            masks_s = t0.elapsed().as_secs_f64() - embed_s,
            "SAM image embedding and masks"
        );
        Ok(levels
            .into_iter()
            .map(|cands| {
                let boxes: Vec<[u32; 4]> = cands.iter().map(|c| c.bbox).collect();
                let scores: Vec<f32> = cands.iter().map(|c| c.score).collect();
                let keep = box_nms(&boxes, &scores, self.params.box_nms_thresh);
                let mut slots: Vec<Option<Candidate>> = cands.into_iter().map(Some).collect();
                RegionLevel {
                    width: w as u32,
                    height: h as u32,
                    regions: keep
                        .into_iter()
                        .filter_map(|k| slots[k].take().map(Candidate::into_region))
                        .collect(),
                }
            })
            .collect())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn stability_score_by_hand() {
        // threshold 0, offset 1: > 1 is {2.0, 1.5}, > -1 is {2.0, 1.5, 0.5, -0.5}.
        let l = [2.0, 1.5, 0.5, -0.5, -1.0, -3.0];
        assert_eq!(stability_score(&l, 0.0, 1.0), 0.5);
        // offset 0: both sets are > 0: {2, 1.5, 0.5} -> 1.
        assert_eq!(stability_score(&l, 0.0, 0.0), 1.0);
        // threshold 1, offset 0.5: > 1.5 is {2}, > 0.5 is {2, 1.5} -> 0.5.
        assert_eq!(stability_score(&l, 1.0, 0.5), 0.5);
        // nothing above the lower cut-off: 0.
        assert_eq!(stability_score(&[-5.0; 4], 0.0, 1.0), 0.0);
    }

    #[test]
    fn box_iou_and_nms_by_hand() {
        let a = [0, 0, 10, 10];
        let b = [5, 0, 15, 10]; // overlap 5x10 = 50, union 150
        assert!((box_iou(a, b) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(box_iou(a, [20, 20, 30, 30]), 0.0);
        assert_eq!(box_iou(a, a), 1.0);
        let c = [1, 0, 11, 10]; // with a: 90 / 110 = 0.818
        let boxes = [a, b, c, [20, 20, 30, 30]];
        // c scores highest: a (IoU 0.818 with c) goes, b (IoU with c 60/140 = 0.43) stays.
        let scores = [0.8, 0.7, 0.9, 0.1];
        assert_eq!(box_nms(&boxes, &scores, 0.7), vec![2, 1, 3]);
        // threshold 0.4: b goes too (0.43 > 0.4).
        assert_eq!(box_nms(&boxes, &scores, 0.4), vec![2, 3]);
        // IoU exactly at the threshold is kept (the reference drops only > thresh).
        assert_eq!(box_nms(&[a, b], &[1.0, 0.5], 1.0 / 3.0), vec![0, 1]);
    }

    #[test]
    fn bilinear_tables_match_torch() {
        // torch: F.interpolate(x[1, 1, 1, 2], size=4, mode="bilinear", align_corners=False)
        // on [0, 1] gives [0, 0.25, 0.75, 1].
        let t = lerp_table(2, 4, 4);
        let v: Vec<f32> = t
            .iter()
            .map(|&(i0, i1, l)| (1.0 - l) * [0.0, 1.0][i0] + l * [0.0, 1.0][i1])
            .collect();
        assert_eq!(v, vec![0.0, 0.25, 0.75, 1.0]);
        assert_eq!(preprocess_shape(800, 800), (1024, 1024));
        assert_eq!(preprocess_shape(480, 640), (768, 1024));
        assert_eq!(preprocess_shape(3, 1000), (3, 1024)); // 3.072 + 0.5 -> 3
        let g = point_grid(2, 100, 50);
        assert_eq!(
            g,
            vec![[25.0, 12.5], [75.0, 12.5], [25.0, 37.5], [75.0, 37.5]]
        );
    }

    #[test]
    fn fast_mask_decoder_matches_the_reference() {
        // Fixture and sizes: fixtures/sam/make_decoder_fixture.py (dim 64, grid 16, input 256).
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/sam/decoder_fixture.safetensors");
        let fx = candle_core::safetensors::load(&path, &Device::Cpu).unwrap();
        let vb = VarBuilder::from_tensors(fx.clone(), DType::F32, &Device::Cpu);
        let prompt =
            PromptEncoder::new(64, (16, 16), (256, 256), 16, vb.pp("prompt_encoder")).unwrap();
        let decoder = FastMaskDecoder::new(64, 64, vb.pp("mask_decoder")).unwrap();
        let (sparse, dense) = prompt
            .forward(Some((&fx["in.points"], &fx["in.labels"])), None, None)
            .unwrap();
        let pe = prompt.get_dense_pe().unwrap();
        let (masks, iou) = decoder
            .forward_multimask(&fx["in.image_embeddings"], &pe, &sparse, &dense)
            .unwrap();
        let cmp = |ours: &[f32], key: &str| {
            let theirs = fx[key].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert_eq!(ours.len(), theirs.len(), "{key}");
            let d = ours
                .iter()
                .zip(&theirs)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            let scale = theirs.iter().map(|v| v.abs()).fold(0f32, f32::max);
            println!("fast decoder {key}: max |diff| {d:.3e} (max |ref| {scale:.3})");
            d <= 1e-4 * scale.max(1.0)
        };
        // The reference as shipped (exact GELU): tight.
        assert!(cmp(&masks, "out.masks_multi"));
        assert!(cmp(&iou, "out.iou_multi"));
    }
}
