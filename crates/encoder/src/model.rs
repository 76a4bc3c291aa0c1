//! CLIP image and text towers (Radford et al. 2021, "Learning Transferable Visual Models From
//! Natural Language Supervision"), written against the tensor names and the forward pass of
//! transformers' `CLIPModel` (models/clip/modeling_clip.py), so Hugging Face checkpoints load
//! unchanged. The vision tower also exposes the MaskCLIP dense path (Zhou et al. 2022,
//! "Extract Free Dense Labels from CLIP"): in the last block the query-key attention is skipped
//! and every token goes through the value projection and the output projection, keeps the
//! residual and the MLP, then the final LayerNorm and the visual projection.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, D};

use crate::config::{Activation, ClipConfig};
use crate::error::{EncoderError, Result};
use crate::fused::{forward_blocks, BlockWeights, F32View, Scratch};

/// Tensors of a checkpoint, taken by name with their shapes checked.
pub struct TensorStore {
    map: HashMap<String, Tensor>,
    path: PathBuf,
    /// Build models whose forward pass supports autograd (see [`TensorStore::differentiable`]).
    differentiable: bool,
}

impl TensorStore {
    /// Wrap a name -> tensor map read from `path`; tensors are converted to f32.
    pub fn new(map: HashMap<String, Tensor>, path: &Path) -> Result<Self> {
        let mut out = HashMap::with_capacity(map.len());
        for (k, v) in map {
            let v = if v.dtype() == DType::F32 {
                v
            } else {
                v.to_dtype(DType::F32)?
            };
            out.insert(k, v);
        }
        Ok(Self {
            map: out,
            path: path.to_path_buf(),
            differentiable: false,
        })
    }

    /// Models built from this store use only autograd-capable ops (composed LayerNorm and
    /// softmax instead of candle's fused kernels, which have no backward pass), so gradients
    /// reach the store's tensors when they are `Var`s (training). Same results up to float
    /// rounding.
    pub fn differentiable(mut self, yes: bool) -> Self {
        self.differentiable = yes;
        self
    }

    fn check_present(&self, names: &[String]) -> Result<()> {
        let missing: Vec<&String> = names
            .iter()
            .filter(|n| !self.map.contains_key(*n))
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        let shown: Vec<&str> = missing.iter().take(20).map(|s| s.as_str()).collect();
        let mut names = shown.join(", ");
        if missing.len() > 20 {
            names.push_str(&format!(", ... ({} more)", missing.len() - 20));
        }
        Err(EncoderError::MissingTensors {
            path: self.path.clone(),
            count: missing.len(),
            names,
        })
    }

    fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let t = self
            .map
            .get(name)
            .ok_or_else(|| EncoderError::MissingTensors {
                path: self.path.clone(),
                count: 1,
                names: name.to_string(),
            })?;
        if t.dims() != shape {
            return Err(EncoderError::Shape {
                name: name.to_string(),
                expected: shape.to_vec(),
                found: t.dims().to_vec(),
            });
        }
        Ok(t.clone())
    }
}

/// `y = x W^T + b` on the last dimension.
#[derive(Debug, Clone)]
pub struct Linear {
    /// Transposed weight `[in, out]`, contiguous, so the matmul needs no copy.
    wt: Tensor,
    b: Option<Tensor>,
}

impl Linear {
    fn load(s: &TensorStore, name: &str, inp: usize, out: usize, bias: bool) -> Result<Self> {
        let w = s.get(&format!("{name}.weight"), &[out, inp])?;
        let b = if bias {
            Some(s.get(&format!("{name}.bias"), &[out])?)
        } else {
            None
        };
        Ok(Self {
            wt: w.t()?.contiguous()?,
            b,
        })
    }

    /// Apply to `[..., in]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let inp = dims[dims.len() - 1];
        let rows = x.elem_count() / inp;
        let y = x.reshape((rows, inp))?.matmul(&self.wt)?;
        let y = match &self.b {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        let mut od = dims;
        let last = od.len() - 1;
        od[last] = self.wt.dims()[1];
        Ok(y.reshape(od)?)
    }
}

/// LayerNorm over the last dimension.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    w: Tensor,
    b: Tensor,
    eps: f32,
    /// Use the composed (autograd-capable) formula instead of candle's fused kernel, which
    /// has no backward pass (training).
    differentiable: bool,
}

impl LayerNorm {
    fn load(s: &TensorStore, name: &str, dim: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            w: s.get(&format!("{name}.weight"), &[dim])?,
            b: s.get(&format!("{name}.bias"), &[dim])?,
            eps: eps as f32,
            differentiable: s.differentiable,
        })
    }
    /// Apply to `[..., dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if self.differentiable {
            return Ok(candle_nn::ops::layer_norm_slow(
                x, &self.w, &self.b, self.eps,
            )?);
        }
        Ok(candle_nn::ops::layer_norm(
            &x.contiguous()?,
            &self.w,
            &self.b,
            self.eps,
        )?)
    }
}

fn activate(x: &Tensor, act: Activation) -> Result<Tensor> {
    Ok(match act {
        Activation::QuickGelu => (x * candle_nn::ops::sigmoid(&(x * 1.702)?)?)?,
        Activation::Gelu => x.gelu_erf()?,
        Activation::GeluTanh => x.gelu()?,
    })
}

/// One pre-norm transformer block (`CLIPEncoderLayer`).
#[derive(Debug, Clone)]
struct Block {
    ln1: LayerNorm,
    /// q, k, v projections fused into one `[C, 3C]` matmul, the query part pre-scaled by
    /// `head_dim^-0.5` (as `CLIPAttention` scales the query).
    qkv: Linear,
    /// The value projection alone (MaskCLIP path).
    v: Linear,
    o: Linear,
    ln2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    heads: usize,
    act: Activation,
    /// Composed softmax (autograd) instead of the fused kernel.
    differentiable: bool,
}

impl Block {
    fn names(prefix: &str) -> Vec<String> {
        let mut v = Vec::new();
        for p in [
            "self_attn.q_proj",
            "self_attn.k_proj",
            "self_attn.v_proj",
            "self_attn.out_proj",
            "layer_norm1",
            "layer_norm2",
            "mlp.fc1",
            "mlp.fc2",
        ] {
            v.push(format!("{prefix}.{p}.weight"));
            v.push(format!("{prefix}.{p}.bias"));
        }
        v
    }

    fn load(
        s: &TensorStore,
        prefix: &str,
        hidden: usize,
        inter: usize,
        heads: usize,
        act: Activation,
        eps: f64,
    ) -> Result<Self> {
        let lin = |n: &str, i, o| Linear::load(s, &format!("{prefix}.{n}"), i, o, true);
        let scale = ((hidden / heads) as f64).powf(-0.5);
        let q = lin("self_attn.q_proj", hidden, hidden)?;
        let k = lin("self_attn.k_proj", hidden, hidden)?;
        let v = lin("self_attn.v_proj", hidden, hidden)?;
        let bias = |l: &Linear| {
            l.b.clone()
                .ok_or_else(|| EncoderError::Config("attention projection without bias".into()))
        };
        let qkv = Linear {
            wt: Tensor::cat(&[(&q.wt * scale)?, k.wt.clone(), v.wt.clone()], 1)?.contiguous()?,
            b: Some(Tensor::cat(
                &[(bias(&q)? * scale)?, bias(&k)?, bias(&v)?],
                0,
            )?),
        };
        Ok(Self {
            ln1: LayerNorm::load(s, &format!("{prefix}.layer_norm1"), hidden, eps)?,
            qkv,
            v,
            o: lin("self_attn.out_proj", hidden, hidden)?,
            ln2: LayerNorm::load(s, &format!("{prefix}.layer_norm2"), hidden, eps)?,
            fc1: lin("mlp.fc1", hidden, inter)?,
            fc2: lin("mlp.fc2", inter, hidden)?,
            heads,
            act,
            differentiable: s.differentiable,
        })
    }

    fn mlp(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.fc1.forward(&self.ln2.forward(x)?)?;
        self.fc2.forward(&activate(&h, self.act)?)
    }

    /// `x`: `[B, T, C]`; `mask`: additive `[T, T]` (causal) or none.
    fn forward(&self, x: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
        let (b, t, c) = x.dims3()?;
        let hd = c / self.heads;
        let h = self.ln1.forward(x)?;
        // [B, T, 3, H, d] -> [3, B, H, T, d]: one copy for q, k and v
        let qkv = self
            .qkv
            .forward(&h)?
            .reshape((b, t, 3, self.heads, hd))?
            .permute((2, 0, 3, 1, 4))?
            .contiguous()?;
        let q = qkv.get(0)?;
        let k = qkv.get(1)?;
        let v = qkv.get(2)?;
        let mut att = q.matmul(&k.t()?)?;
        if let Some(m) = mask {
            att = att.broadcast_add(m)?;
        }
        let att = if self.differentiable {
            candle_nn::ops::softmax(&att, D::Minus1)?
        } else {
            candle_nn::ops::softmax_last_dim(&att)?
        };
        let y = att.matmul(&v)?.transpose(1, 2)?.reshape((b, t, c))?;
        let x = (x + self.o.forward(&y)?)?;
        let m = self.mlp(&x)?;
        Ok((x + m)?)
    }

    /// MaskCLIP's value path: `x + out_proj(v_proj(ln1(x)))`, then the MLP with its residual.
    fn forward_value_path(&self, x: &Tensor) -> Result<Tensor> {
        let v = self.v.forward(&self.ln1.forward(x)?)?;
        let x = (x + self.o.forward(&v)?)?;
        let m = self.mlp(&x)?;
        Ok((x + m)?)
    }
}

/// Runs `blocks` on `x` (`[B, T, C]`): the fused path ([`crate::fused`]) unless a block is
/// built for autograd or a weight is not a contiguous f32 CPU tensor, else candle's ops.
/// `causal` masks later tokens (the text tower).
fn run_blocks(blocks: &[Block], x: Tensor, causal: bool) -> Result<Tensor> {
    if let Some(y) = run_blocks_fused(blocks, &x, causal)? {
        return Ok(y);
    }
    let mask = if causal {
        Some(causal_mask(x.dims3()?.1)?)
    } else {
        None
    };
    let mut x = x;
    for blk in blocks {
        x = blk.forward(&x, mask.as_ref())?;
    }
    Ok(x)
}

fn run_blocks_fused(blocks: &[Block], x: &Tensor, causal: bool) -> Result<Option<Tensor>> {
    if blocks.is_empty() || blocks.iter().any(|b| b.differentiable) {
        return Ok(None);
    }
    let (b, t, c) = x.dims3()?;
    let weights: Option<Vec<BlockWeights<'_>>> = blocks
        .iter()
        .map(|blk| {
            let v = F32View::of;
            Some(BlockWeights {
                ln1_w: v(&blk.ln1.w)?,
                ln1_b: v(&blk.ln1.b)?,
                qkv_wt: v(&blk.qkv.wt)?,
                qkv_b: v(blk.qkv.b.as_ref()?)?,
                o_wt: v(&blk.o.wt)?,
                o_b: v(blk.o.b.as_ref()?)?,
                ln2_w: v(&blk.ln2.w)?,
                ln2_b: v(&blk.ln2.b)?,
                fc1_wt: v(&blk.fc1.wt)?,
                fc1_b: v(blk.fc1.b.as_ref()?)?,
                fc2_wt: v(&blk.fc2.wt)?,
                fc2_b: v(blk.fc2.b.as_ref()?)?,
                eps: blk.ln1.eps,
                heads: blk.heads,
                act: blk.act,
            })
        })
        .collect();
    let Some(weights) = weights else {
        return Ok(None);
    };
    let mut buf = x.flatten_all()?.to_vec1::<f32>()?;
    let mut scratch = Scratch::default();
    if forward_blocks(&weights, &mut buf, b, t, causal, &mut scratch)?.is_none() {
        return Ok(None);
    }
    Ok(Some(Tensor::from_vec(buf, (b, t, c), &Device::Cpu)?))
}

/// The vision tower (`CLIPVisionTransformer`) and `visual_projection`.
#[derive(Debug, Clone)]
pub struct VisionTower {
    patch_w: Tensor, // [3*p*p, hidden]
    class_emb: Tensor,
    pos_emb: Tensor, // [1+n, hidden]
    pre_ln: LayerNorm,
    blocks: Vec<Block>,
    post_ln: LayerNorm,
    proj: Linear,
    /// Patch size in pixels.
    pub patch: usize,
    /// Training input size (square).
    pub image_size: usize,
    hidden: usize,
    channels: usize,
}

/// The text tower (`CLIPTextTransformer`) and `text_projection`.
#[derive(Debug, Clone)]
pub struct TextTower {
    tok_emb: Tensor,
    pos_emb: Tensor,
    blocks: Vec<Block>,
    final_ln: LayerNorm,
    proj: Linear,
    eos_token_id: u32,
    /// Context length.
    pub max_positions: usize,
    /// Rows of the token embedding table.
    pub vocab_size: usize,
}

/// A CLIP model: both towers.
#[derive(Debug, Clone)]
pub struct ClipModel {
    /// Configuration it was built from.
    pub config: ClipConfig,
    /// Image tower.
    pub vision: VisionTower,
    /// Text tower.
    pub text: TextTower,
}

/// Names of every tensor `ClipModel` needs for `cfg`.
pub fn expected_tensor_names(cfg: &ClipConfig) -> Vec<String> {
    let mut n = vec![
        "text_model.embeddings.token_embedding.weight".to_string(),
        "text_model.embeddings.position_embedding.weight".into(),
        "text_model.final_layer_norm.weight".into(),
        "text_model.final_layer_norm.bias".into(),
        "text_projection.weight".into(),
        "vision_model.embeddings.class_embedding".into(),
        "vision_model.embeddings.patch_embedding.weight".into(),
        "vision_model.embeddings.position_embedding.weight".into(),
        "vision_model.pre_layrnorm.weight".into(),
        "vision_model.pre_layrnorm.bias".into(),
        "vision_model.post_layernorm.weight".into(),
        "vision_model.post_layernorm.bias".into(),
        "visual_projection.weight".into(),
    ];
    for i in 0..cfg.text.num_hidden_layers {
        n.extend(Block::names(&format!("text_model.encoder.layers.{i}")));
    }
    for i in 0..cfg.vision.num_hidden_layers {
        n.extend(Block::names(&format!("vision_model.encoder.layers.{i}")));
    }
    n
}

impl ClipModel {
    /// Build the model from a checkpoint's tensors; every missing tensor is listed, every
    /// shape is checked against `cfg`.
    pub fn from_store(cfg: ClipConfig, s: &TensorStore) -> Result<Self> {
        s.check_present(&expected_tensor_names(&cfg))?;
        let v = &cfg.vision;
        let p = v.patch_size;
        let n = (v.image_size / p) * (v.image_size / p);
        let pw = s.get(
            "vision_model.embeddings.patch_embedding.weight",
            &[v.hidden_size, v.num_channels, p, p],
        )?;
        let vblocks = (0..v.num_hidden_layers)
            .map(|i| {
                Block::load(
                    s,
                    &format!("vision_model.encoder.layers.{i}"),
                    v.hidden_size,
                    v.intermediate_size,
                    v.num_attention_heads,
                    v.hidden_act,
                    v.layer_norm_eps,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let vision = VisionTower {
            patch_w: pw
                .reshape((v.hidden_size, v.num_channels * p * p))?
                .t()?
                .contiguous()?,
            class_emb: s.get("vision_model.embeddings.class_embedding", &[v.hidden_size])?,
            pos_emb: s.get(
                "vision_model.embeddings.position_embedding.weight",
                &[n + 1, v.hidden_size],
            )?,
            pre_ln: LayerNorm::load(
                s,
                "vision_model.pre_layrnorm",
                v.hidden_size,
                v.layer_norm_eps,
            )?,
            blocks: vblocks,
            post_ln: LayerNorm::load(
                s,
                "vision_model.post_layernorm",
                v.hidden_size,
                v.layer_norm_eps,
            )?,
            proj: Linear::load(
                s,
                "visual_projection",
                v.hidden_size,
                cfg.projection_dim,
                false,
            )?,
            patch: p,
            image_size: v.image_size,
            hidden: v.hidden_size,
            channels: v.num_channels,
        };
        let t = &cfg.text;
        let tblocks = (0..t.num_hidden_layers)
            .map(|i| {
                Block::load(
                    s,
                    &format!("text_model.encoder.layers.{i}"),
                    t.hidden_size,
                    t.intermediate_size,
                    t.num_attention_heads,
                    t.hidden_act,
                    t.layer_norm_eps,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let text = TextTower {
            tok_emb: s.get(
                "text_model.embeddings.token_embedding.weight",
                &[t.vocab_size, t.hidden_size],
            )?,
            pos_emb: s.get(
                "text_model.embeddings.position_embedding.weight",
                &[t.max_position_embeddings, t.hidden_size],
            )?,
            blocks: tblocks,
            final_ln: LayerNorm::load(
                s,
                "text_model.final_layer_norm",
                t.hidden_size,
                t.layer_norm_eps,
            )?,
            proj: Linear::load(
                s,
                "text_projection",
                t.hidden_size,
                cfg.projection_dim,
                false,
            )?,
            eos_token_id: t.eos_token_id,
            max_positions: t.max_position_embeddings,
            vocab_size: t.vocab_size,
        };
        Ok(Self {
            config: cfg,
            vision,
            text,
        })
    }

    /// Random weights with `cfg`'s shapes (benchmarks only; not a trained model).
    pub fn random(cfg: ClipConfig, seed: u64) -> Result<Self> {
        let map = Self::random_tensors(&cfg, seed)?;
        let store = TensorStore::new(map, Path::new("<random>"))?;
        Self::from_store(cfg, &store)
    }

    /// The tensors of [`ClipModel::random`], by their Hugging Face names.
    pub fn random_tensors(cfg: &ClipConfig, seed: u64) -> Result<HashMap<String, Tensor>> {
        let mut map = HashMap::new();
        let dev = Device::Cpu;
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let v = &cfg.vision;
        let t = &cfg.text;
        let mut shapes: Vec<(String, Vec<usize>)> = Vec::new();
        let blk = |pre: String, h: usize, i: usize, out: &mut Vec<(String, Vec<usize>)>| {
            for (n, s) in [
                ("self_attn.q_proj", vec![h, h]),
                ("self_attn.k_proj", vec![h, h]),
                ("self_attn.v_proj", vec![h, h]),
                ("self_attn.out_proj", vec![h, h]),
                ("mlp.fc1", vec![i, h]),
                ("mlp.fc2", vec![h, i]),
            ] {
                out.push((format!("{pre}.{n}.bias"), vec![s[0]]));
                out.push((format!("{pre}.{n}.weight"), s));
            }
            for n in ["layer_norm1", "layer_norm2"] {
                out.push((format!("{pre}.{n}.weight"), vec![h]));
                out.push((format!("{pre}.{n}.bias"), vec![h]));
            }
        };
        for i in 0..v.num_hidden_layers {
            blk(
                format!("vision_model.encoder.layers.{i}"),
                v.hidden_size,
                v.intermediate_size,
                &mut shapes,
            );
        }
        for i in 0..t.num_hidden_layers {
            blk(
                format!("text_model.encoder.layers.{i}"),
                t.hidden_size,
                t.intermediate_size,
                &mut shapes,
            );
        }
        let np = (v.image_size / v.patch_size).pow(2);
        let (vh, th) = (v.hidden_size, t.hidden_size);
        for (n, s) in [
            ("vision_model.embeddings.class_embedding", vec![vh]),
            (
                "vision_model.embeddings.patch_embedding.weight",
                vec![vh, v.num_channels, v.patch_size, v.patch_size],
            ),
            (
                "vision_model.embeddings.position_embedding.weight",
                vec![np + 1, vh],
            ),
            ("vision_model.pre_layrnorm.weight", vec![vh]),
            ("vision_model.pre_layrnorm.bias", vec![vh]),
            ("vision_model.post_layernorm.weight", vec![vh]),
            ("vision_model.post_layernorm.bias", vec![vh]),
            ("visual_projection.weight", vec![cfg.projection_dim, vh]),
            (
                "text_model.embeddings.token_embedding.weight",
                vec![t.vocab_size, th],
            ),
            (
                "text_model.embeddings.position_embedding.weight",
                vec![t.max_position_embeddings, th],
            ),
            ("text_model.final_layer_norm.weight", vec![th]),
            ("text_model.final_layer_norm.bias", vec![th]),
            ("text_projection.weight", vec![cfg.projection_dim, th]),
        ] {
            shapes.push((n.to_string(), s));
        }
        for (name, shape) in shapes {
            let len: usize = shape.iter().product();
            let is_norm_w = name.ends_with("norm1.weight")
                || name.ends_with("norm2.weight")
                || name.ends_with("layrnorm.weight")
                || name.ends_with("layernorm.weight")
                || name.ends_with("layer_norm.weight");
            let data: Vec<f32> = (0..len)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let u = ((state >> 40) as f32) / ((1u64 << 24) as f32) - 0.5;
                    if is_norm_w {
                        1.0 + 0.1 * u
                    } else {
                        0.04 * u
                    }
                })
                .collect();
            map.insert(name, Tensor::from_vec(data, shape, &dev)?);
        }
        Ok(map)
    }

    /// Projection width (feature dimension).
    pub fn dim(&self) -> usize {
        self.config.projection_dim
    }
}

/// Bicubic resampling of a `[gh, gw, C]` grid to `[oh, ow, C]`, as
/// `torch.nn.functional.interpolate(mode="bicubic", align_corners=False)` (A = -0.75, borders
/// clamped), used to interpolate the positional embedding for other input sizes.
pub fn bicubic_grid(src: &[f32], gh: usize, gw: usize, c: usize, oh: usize, ow: usize) -> Vec<f32> {
    fn cubic(x: f32) -> [f32; 4] {
        let a = -0.75f32;
        let w = |t: f32| {
            let t = t.abs();
            if t <= 1.0 {
                ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
            } else if t < 2.0 {
                ((a * t - 5.0 * a) * t + 8.0 * a) * t - 4.0 * a
            } else {
                0.0
            }
        };
        [w(x + 1.0), w(x), w(1.0 - x), w(2.0 - x)]
    }
    let mut out = vec![0f32; oh * ow * c];
    let sy = gh as f32 / oh as f32;
    let sx = gw as f32 / ow as f32;
    for oy in 0..oh {
        let fy = (oy as f32 + 0.5) * sy - 0.5;
        let y0 = fy.floor();
        let wy = cubic(fy - y0);
        for ox in 0..ow {
            let fx = (ox as f32 + 0.5) * sx - 0.5;
            let x0 = fx.floor();
            let wx = cubic(fx - x0);
            let o = &mut out[(oy * ow + ox) * c..(oy * ow + ox + 1) * c];
            for (ky, wyk) in wy.iter().enumerate() {
                let yy = (y0 as i64 - 1 + ky as i64).clamp(0, gh as i64 - 1) as usize;
                for (kx, wxk) in wx.iter().enumerate() {
                    let xx = (x0 as i64 - 1 + kx as i64).clamp(0, gw as i64 - 1) as usize;
                    let wgt = wyk * wxk;
                    let s = &src[(yy * gw + xx) * c..(yy * gw + xx + 1) * c];
                    for (oc, sc) in o.iter_mut().zip(s) {
                        *oc += wgt * sc;
                    }
                }
            }
        }
    }
    out
}

impl VisionTower {
    /// Positional embedding for a `gh x gw` patch grid: `[1 + gh*gw, hidden]` (the training
    /// table when the grid matches, else its patch part resampled bicubically).
    fn pos_for(&self, gh: usize, gw: usize) -> Result<Tensor> {
        let g = self.image_size / self.patch;
        if gh == g && gw == g {
            return Ok(self.pos_emb.clone());
        }
        let cls = self.pos_emb.narrow(0, 0, 1)?;
        let grid: Vec<f32> = self.pos_emb.narrow(0, 1, g * g)?.flatten_all()?.to_vec1()?;
        let r = bicubic_grid(&grid, g, g, self.hidden, gh, gw);
        let r = Tensor::from_vec(r, (gh * gw, self.hidden), &Device::Cpu)?;
        Ok(Tensor::cat(&[cls, r], 0)?)
    }

    /// Tokens after the patch embedding, class token, positional embedding and pre-LayerNorm.
    /// `pixels`: `[B, C, H, W]` normalised, H and W multiples of the patch size.
    fn embed(&self, pixels: &Tensor) -> Result<(Tensor, usize, usize)> {
        let (b, c, h, w) = pixels.dims4()?;
        let p = self.patch;
        if c != self.channels || !h.is_multiple_of(p) || !w.is_multiple_of(p) || h == 0 || w == 0 {
            return Err(EncoderError::Invalid(format!(
                "pixel batch {:?}: need {} channels and sides that are multiples of {p}",
                pixels.dims(),
                self.channels
            )));
        }
        let (gh, gw) = (h / p, w / p);
        let patches = pixels
            .reshape((b, c, gh, p, gw, p))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?
            .reshape((b * gh * gw, c * p * p))?;
        let x = patches
            .matmul(&self.patch_w)?
            .reshape((b, gh * gw, self.hidden))?;
        let cls = self
            .class_emb
            .reshape((1, 1, self.hidden))?
            .broadcast_as((b, 1, self.hidden))?;
        let x = Tensor::cat(&[cls, x], 1)?;
        let x = x.broadcast_add(&self.pos_for(gh, gw)?.unsqueeze(0)?)?;
        Ok((self.pre_ln.forward(&x)?, gh, gw))
    }

    /// Image embeddings `[B, D]` (not normalised), as `CLIPModel.get_image_features`.
    pub fn forward(&self, pixels: &Tensor) -> Result<Tensor> {
        let (x, _, _) = self.embed(pixels)?;
        let x = run_blocks(&self.blocks, x, false)?;
        let pooled = self.post_ln.forward(&x.narrow(1, 0, 1)?.squeeze(1)?)?;
        self.proj.forward(&pooled)
    }

    /// MaskCLIP dense features `[B, gh, gw, D]` (not normalised) for any input size that is a
    /// multiple of the patch size (positional embedding interpolated).
    pub fn forward_dense(&self, pixels: &Tensor) -> Result<Tensor> {
        let (x, gh, gw) = self.embed(pixels)?;
        let b = x.dims()[0];
        let n = self.blocks.len();
        if n == 0 {
            return Err(EncoderError::Config("vision tower has no blocks".into()));
        }
        let x = run_blocks(&self.blocks[..n - 1], x, false)?;
        let x = self.blocks[n - 1].forward_value_path(&x)?;
        let patches = x.narrow(1, 1, gh * gw)?;
        let y = self.proj.forward(&self.post_ln.forward(&patches)?)?;
        let d = y.dims()[2];
        Ok(y.reshape((b, gh, gw, d))?)
    }
}

impl TextTower {
    /// Text embeddings `[D]` (not normalised) of one id sequence (start and end included), as
    /// `CLIPModel.get_text_features`: pooled at the first end-of-text id (or at the largest id
    /// when the config's `eos_token_id` is the legacy 2).
    pub fn forward_ids(&self, ids: &[u32]) -> Result<Tensor> {
        let t = ids.len();
        if t == 0 || t > self.max_positions {
            return Err(EncoderError::Invalid(format!(
                "token sequence of length {t}: need 1..={}",
                self.max_positions
            )));
        }
        if let Some(bad) = ids.iter().find(|&&i| i as usize >= self.vocab_size) {
            return Err(EncoderError::Invalid(format!(
                "token id {bad} outside the model's vocabulary of {}",
                self.vocab_size
            )));
        }
        let dev = Device::Cpu;
        let idx = Tensor::from_slice(ids, t, &dev)?;
        let x = self.tok_emb.index_select(&idx, 0)?;
        let x = (x + self.pos_emb.narrow(0, 0, t)?)?.unsqueeze(0)?;
        let x = run_blocks(&self.blocks, x, true)?;
        let x = self.final_ln.forward(&x)?;
        let pos = if self.eos_token_id == 2 {
            ids.iter()
                .enumerate()
                .max_by_key(|(i, &v)| (v, std::cmp::Reverse(*i)))
                .map_or(t - 1, |(i, _)| i)
        } else {
            ids.iter()
                .position(|&v| v == self.eos_token_id)
                .unwrap_or(t - 1)
        };
        let pooled = x.narrow(1, pos, 1)?.squeeze(1)?;
        Ok(self.proj.forward(&pooled)?.squeeze(0)?)
    }
}

impl TextTower {
    /// Text embeddings `[B, D]` (not normalised) of several id sequences at once: padded to
    /// the longest with id 0 after the end; the causal mask keeps padding from reaching the
    /// pooled position, so each row equals [`TextTower::forward_ids`] of its sequence.
    pub fn forward_batch(&self, seqs: &[Vec<u32>]) -> Result<Tensor> {
        let b = seqs.len();
        let t = seqs.iter().map(Vec::len).max().unwrap_or(0);
        if b == 0 || seqs.iter().any(Vec::is_empty) || t > self.max_positions {
            return Err(EncoderError::Invalid(format!(
                "batch of {b} token sequences, longest {t}: need non-empty sequences of at \
                 most {} ids",
                self.max_positions
            )));
        }
        let mut ids = vec![0u32; b * t];
        let mut pooled_at = Vec::with_capacity(b);
        for (k, s) in seqs.iter().enumerate() {
            if let Some(bad) = s.iter().find(|&&i| i as usize >= self.vocab_size) {
                return Err(EncoderError::Invalid(format!(
                    "token id {bad} outside the model's vocabulary of {}",
                    self.vocab_size
                )));
            }
            ids[k * t..k * t + s.len()].copy_from_slice(s);
            pooled_at.push((k * t + self.pool_position(s)) as u32);
        }
        let dev = Device::Cpu;
        let c = self.tok_emb.dims()[1];
        let idx = Tensor::from_vec(ids, b * t, &dev)?;
        let x = self.tok_emb.index_select(&idx, 0)?.reshape((b, t, c))?;
        let x = x.broadcast_add(&self.pos_emb.narrow(0, 0, t)?.unsqueeze(0)?)?;
        let x = run_blocks(&self.blocks, x, true)?;
        let x = self.final_ln.forward(&x)?.reshape((b * t, c))?;
        let at = Tensor::from_vec(pooled_at, b, &dev)?;
        self.proj.forward(&x.index_select(&at, 0)?)
    }

    /// Where the pooled output is taken: the first end-of-text id, or the largest id for the
    /// legacy `eos_token_id = 2` (transformers' rule).
    fn pool_position(&self, ids: &[u32]) -> usize {
        let t = ids.len();
        if self.eos_token_id == 2 {
            ids.iter()
                .enumerate()
                .max_by_key(|(i, &v)| (v, std::cmp::Reverse(*i)))
                .map_or(t - 1, |(i, _)| i)
        } else {
            ids.iter()
                .position(|&v| v == self.eos_token_id)
                .unwrap_or(t - 1)
        }
    }
}

/// Additive causal mask `[t, t]`: 0 on and below the diagonal, -inf above.
fn causal_mask(t: usize) -> Result<Tensor> {
    let mask: Vec<f32> = (0..t * t)
        .map(|k| {
            if k % t > k / t {
                f32::NEG_INFINITY
            } else {
                0.0
            }
        })
        .collect();
    Ok(Tensor::from_vec(mask, (t, t), &Device::Cpu)?)
}

/// L2-normalise the last dimension.
pub fn l2_normalize(x: &Tensor) -> Result<Tensor> {
    let n = x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?;
    Ok(x.broadcast_div(&n.clamp(1e-12, f64::MAX)?)?)
}
