//! The training loop: parameters as candle `Var`s under their Hugging Face names, the
//! encoder's own towers built from them each step (`TensorStore::differentiable`, so the
//! forward pass is the one `Clip::load` runs, with autograd-capable LayerNorm and softmax),
//! multi-positive symmetric InfoNCE with the learned logit scale (CLIP, Radford et al. 2021;
//! the multi-positive form as in SupCon, Khosla et al. 2020, "log of summed probability"),
//! AdamW (Loshchilov & Hutter 2019) with global-norm gradient clipping, checkpoints and
//! export.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};
use clipgrasp_encoder::{l2_normalize, TensorStore};
use clipgrasp_encoder::{text_words, Clip, ClipConfig, ClipModel, ClipTokenizer};
use clipgrasp_synth::{hash_words, Rng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::TrainClipConfig;
use crate::data::{Crop, Sampling, ScenePool};
use crate::error::{io_err, save_tensors, write_atomic, Result, TrainError};
use crate::eval::anchor_texts;

/// Name of the learned temperature (as in transformers' `CLIPModel`, a 0-d tensor).
pub const LOGIT_SCALE: &str = "logit_scale";
/// CLIP clamps the logit scale at ln(100).
const MAX_LOGIT_SCALE: f32 = 4.605_170_2;
/// The token table's Hugging Face name.
const TOKEN_TABLE: &str = "text_model.embeddings.token_embedding.weight";
/// Rows of the trainable token table: only tokens that occur in training texts are trained
/// (the generated world has ~100); the other rows of the 49408-row table keep their initial
/// values, and updating them every step would cost more than the text tower itself.
pub const TOKEN_ROWS: usize = 1024;
const BETA1: f64 = 0.9;
const BETA2: f64 = 0.98;
const ADAM_EPS: f64 = 1e-6;

/// Statistics of one optimiser step.
#[derive(Clone, Debug, Serialize)]
pub struct StepStats {
    /// Step index (0-based) that was taken.
    pub step: usize,
    /// Loss of the batch before the update.
    pub loss: f32,
    /// Share of windows whose best text in the batch is a true description.
    pub acc: f32,
    /// Distinct texts in the batch.
    pub texts: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f32,
    /// exp(logit_scale) after the update.
    pub temperature_inv: f32,
}

/// A batch: normalised pixels, the distinct texts, and which (window, text) pairs are true.
pub struct Batch {
    /// `[B, 3, S, S]`.
    pub pixels: Tensor,
    /// Distinct texts, in order of first appearance.
    pub texts: Vec<String>,
    /// `[B * U]` row-major: 1 where text `u` is one of window `b`'s phrasings.
    pub positive: Vec<f32>,
    /// The crops of the batch (windows and region crops).
    pub windows: Vec<Crop>,
    /// Columns of `texts` that are anchor texts ([`anchor_texts`]; empty when
    /// `anchor_weight` is 0).
    pub anchors: Vec<usize>,
}

/// The trainer: parameters, AdamW moments, step counter, vocabulary seen so far.
pub struct Trainer {
    /// Its configuration.
    pub cfg: TrainClipConfig,
    /// The encoder's view of the model shape.
    pub clip_cfg: ClipConfig,
    names: Vec<String>,
    vars: Vec<Var>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken so far.
    pub step: usize,
    /// Seconds spent in training steps so far (over all resumed runs).
    pub train_seconds: f64,
    tokenizer: ClipTokenizer,
    /// Words of every text the text tower was trained on.
    pub words: BTreeSet<String>,
    /// The initial full token table `[vocab, width]`; rows of trained tokens are replaced by
    /// their trained values in [`Trainer::tensors`].
    token_init: Tensor,
    /// Token id of each trained row (row `k` of the compact table is token `token_rows[k]`).
    token_rows: Vec<u32>,
    token_row_of: HashMap<u32, u32>,
}

fn gaussian(rng: &mut Rng, n: usize, std: f64) -> Vec<f32> {
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let u1 = (rng.f32() as f64).max(1e-12);
        let u2 = rng.f32() as f64;
        let r = (-2.0 * u1.ln()).sqrt() * std;
        let t = 2.0 * std::f64::consts::PI * u2;
        out.push((r * t.cos()) as f32);
        if out.len() < n {
            out.push((r * t.sin()) as f32);
        }
    }
    out
}

/// CLIP-style initial values of the tensor `name` with `shape`.
fn init_values(name: &str, shape: &[usize], cfg: &ClipConfig, rng: &mut Rng) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let is_gain = name.ends_with("norm1.weight")
        || name.ends_with("norm2.weight")
        || name.ends_with("layrnorm.weight")
        || name.ends_with("layernorm.weight")
        || name.ends_with("layer_norm.weight");
    if is_gain {
        return vec![1.0; n];
    }
    if name.ends_with(".bias") {
        return vec![0.0; n];
    }
    let text = name.starts_with("text_model");
    let (width, layers) = if text {
        (cfg.text.hidden_size, cfg.text.num_hidden_layers)
    } else {
        (cfg.vision.hidden_size, cfg.vision.num_hidden_layers)
    };
    let std = if name.contains("token_embedding") {
        0.02
    } else if name.contains("position_embedding") {
        if text {
            0.01
        } else {
            (width as f64).powf(-0.5)
        }
    } else if name.contains("class_embedding") {
        (width as f64).powf(-0.5)
    } else {
        // [out, in] (or [out, c, p, p]): fan-in scaling; residual outputs scaled down
        let fan_in: usize = shape[1..].iter().product();
        let base = (fan_in as f64).powf(-0.5);
        if name.contains("out_proj") || name.contains("fc2") {
            base / ((2 * layers) as f64).sqrt()
        } else {
            base
        }
    };
    gaussian(rng, n, std)
}

fn decays(name: &str, rank: usize) -> bool {
    rank >= 2 && !name.contains("embedding")
}

fn lse(x: &Tensor, dim: usize) -> Result<Tensor> {
    let m = x.max_keepdim(dim)?.detach();
    Ok((x.broadcast_sub(&m)?.exp()?.sum_keepdim(dim)?.log()? + m)?)
}

/// `sum(w * x) / sum(w)` of a `[N]` tensor `x` with weights `w` (0 when every weight is 0).
fn weighted_mean(x: &Tensor, w: &[f32]) -> Result<Tensor> {
    let total: f32 = w.iter().sum();
    let wt = Tensor::from_vec(w.to_vec(), x.dims(), x.device())?;
    Ok(((x * wt)?.sum_all()? / f64::from(total.max(1.0)))?)
}

/// Multi-positive symmetric InfoNCE of `logits` `[B, U]` with the 0/1 `positive` mask:
/// the mean over windows of `-log sum_{true u} softmax_u`, and over texts of
/// `-log sum_{true b} softmax_b`, averaged. With one positive per row and column it is
/// CLIP's loss. Rows and columns without a positive (an anchor text no window of the batch
/// shows) are left out of their mean; they still act as negatives.
pub fn multi_positive_infonce(logits: &Tensor, positive: &[f32]) -> Result<Tensor> {
    let (b, u) = logits.dims2()?;
    let neg: Vec<f32> = positive
        .iter()
        .map(|&p| if p > 0.0 { 0.0 } else { -1e4 })
        .collect();
    let neg = Tensor::from_vec(neg, (b, u), logits.device())?;
    let masked = (logits + neg)?;
    let row_has: Vec<f32> = (0..b)
        .map(|i| positive[i * u..(i + 1) * u].iter().any(|&p| p > 0.0) as u8 as f32)
        .collect();
    let col_has: Vec<f32> = (0..u)
        .map(|k| (0..b).any(|i| positive[i * u + k] > 0.0) as u8 as f32)
        .collect();
    let i2t = (lse(logits, 1)? - lse(&masked, 1)?)?.flatten_all()?;
    let t2i = (lse(logits, 0)? - lse(&masked, 0)?)?.flatten_all()?;
    let i2t = weighted_mean(&i2t, &row_has)?;
    let t2i = weighted_mean(&t2i, &col_has)?;
    Ok(((i2t + t2i)? * 0.5)?)
}

/// Cross-entropy of each window over the anchor texts alone (columns `anchors` of `logits`
/// `[B, U]`): `-log sum_{true a} softmax_a` over the anchors, averaged over the windows that
/// have a true anchor. This is zero-shot classification ("a mug" against "a cup", "a can",
/// ..., "the table") trained directly: the multi-positive InfoNCE alone can be satisfied by
/// the easiest true text ("a red object"), so shape would never have to be learned apart
/// from colour.
pub fn anchor_cross_entropy(
    logits: &Tensor,
    positive: &[f32],
    anchors: &[usize],
) -> Result<Tensor> {
    let (b, u) = logits.dims2()?;
    let a = anchors.len();
    if a == 0 {
        return Ok(Tensor::new(0f32, logits.device())?);
    }
    let idx = Tensor::from_vec(
        anchors.iter().map(|&k| k as u32).collect::<Vec<u32>>(),
        a,
        logits.device(),
    )?;
    let sub = logits.index_select(&idx, 1)?;
    let mut neg = vec![-1e4f32; b * a];
    let mut row_has = vec![0f32; b];
    for i in 0..b {
        for (j, &k) in anchors.iter().enumerate() {
            if positive[i * u + k] > 0.0 {
                neg[i * a + j] = 0.0;
                row_has[i] = 1.0;
            }
        }
    }
    let neg = Tensor::from_vec(neg, (b, a), logits.device())?;
    let masked = (&sub + neg)?;
    let ce = (lse(&sub, 1)? - lse(&masked, 1)?)?.flatten_all()?;
    weighted_mean(&ce, &row_has)
}

/// The tensors of a safetensors file (an error names the file).
fn read_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| TrainError::Format {
        path: path.to_path_buf(),
        msg: format!("not a readable safetensors file: {e}"),
    })
}

#[derive(Serialize, Deserialize)]
struct State {
    format: String,
    step: usize,
    #[serde(default)]
    train_seconds: f64,
    weights: String,
    words: Vec<String>,
    token_rows: Vec<u32>,
    config: TrainClipConfig,
}

const STATE_FORMAT: &str = "clipgrasp-train-clip-state-v1";

impl Trainer {
    /// Fresh parameters from `cfg.seed`.
    pub fn new(cfg: TrainClipConfig) -> Result<Self> {
        cfg.validate()?;
        let clip_cfg = cfg.model.clip_config()?;
        let shapes = ClipModel::random_tensors(&clip_cfg, 0)?;
        let mut names: Vec<String> = shapes.keys().cloned().collect();
        names.sort();
        let mut rng = Rng::new(hash_words(&[cfg.seed, 0x1417]));
        let dev = Device::Cpu;
        let mut vars = Vec::with_capacity(names.len() + 1);
        let mut token_init = None;
        for n in &names {
            let shape = shapes[n].dims().to_vec();
            let vals = init_values(n, &shape, &clip_cfg, &mut rng);
            let x = Tensor::from_vec(vals, shape.clone(), &dev)?;
            if n == TOKEN_TABLE {
                token_init = Some(x);
                let compact = Tensor::zeros((TOKEN_ROWS, shape[1]), DType::F32, &dev)?;
                vars.push(Var::from_tensor(&compact)?);
            } else {
                vars.push(Var::from_tensor(&x)?);
            }
        }
        let token_init =
            token_init.ok_or_else(|| TrainError::Config(format!("no tensor {TOKEN_TABLE}")))?;
        names.push(LOGIT_SCALE.into());
        vars.push(Var::from_tensor(&Tensor::new(
            clip_cfg.logit_scale_init_value as f32,
            &dev,
        )?)?);
        let m = vars
            .iter()
            .map(|v| v.as_tensor().zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let v = m.clone();
        let init = cfg.init.clone();
        let mut t = Self {
            cfg,
            clip_cfg,
            names,
            vars,
            m,
            v,
            step: 0,
            train_seconds: 0.0,
            tokenizer: ClipTokenizer::bundled()?,
            words: BTreeSet::new(),
            token_init,
            token_rows: Vec::new(),
            token_row_of: HashMap::new(),
        };
        if let Some(dir) = init {
            t.init_from(&dir)?;
        }
        Ok(t)
    }

    /// Replace the random parameters by those of the exported model in `dir` (same shapes;
    /// f16 or f32): every tensor, the full token table (rows are taken from it as texts need
    /// them) and the logit scale; its training words are kept.
    fn init_from(&mut self, dir: &Path) -> Result<()> {
        let wp = dir.join("model.safetensors");
        let map = read_tensors(&wp)?;
        for k in 0..self.names.len() {
            let n = self.names[k].clone();
            let want: Vec<usize> = if n == TOKEN_TABLE {
                self.token_init.dims().to_vec()
            } else {
                self.vars[k].dims().to_vec()
            };
            let x = map.get(&n).ok_or_else(|| TrainError::Format {
                path: wp.clone(),
                msg: format!("tensor {n} missing (is it a model of this shape?)"),
            })?;
            if x.dims() != want.as_slice() {
                return Err(TrainError::Format {
                    path: wp.clone(),
                    msg: format!(
                        "tensor {n}: shape {:?}, the configured model needs {want:?}",
                        x.dims()
                    ),
                });
            }
            let x = x.to_dtype(DType::F32)?;
            if n == TOKEN_TABLE {
                self.token_init = x;
            } else {
                self.vars[k].set(&x)?;
            }
        }
        let words = dir.join(clipgrasp_encoder::TRAINING_WORDS_FILE);
        if let Ok(s) = std::fs::read_to_string(&words) {
            let w: Vec<String> = serde_json::from_str(&s).map_err(|e| TrainError::Format {
                path: words.clone(),
                msg: e.to_string(),
            })?;
            self.words.extend(w);
        }
        Ok(())
    }

    fn index_of(&self, name: &str) -> usize {
        self.names.iter().position(|n| n == name).unwrap_or(0)
    }

    /// Give every token of `texts` a trainable row (initialised to its initial value).
    fn assign_rows(&mut self, texts: &[String]) -> Result<()> {
        let mut new = Vec::new();
        for t in texts {
            for id in self.ids(t)? {
                if !self.token_row_of.contains_key(&id) && !new.contains(&id) {
                    new.push(id);
                }
            }
        }
        if new.is_empty() {
            return Ok(());
        }
        if self.token_rows.len() + new.len() > TOKEN_ROWS {
            return Err(TrainError::Config(format!(
                "more than {TOKEN_ROWS} distinct tokens in the training texts"
            )));
        }
        let k = self.index_of(TOKEN_TABLE);
        let width = self.token_init.dims()[1];
        let mut compact: Vec<f32> = self.vars[k].as_tensor().flatten_all()?.to_vec1()?;
        for id in new {
            let row: Vec<f32> = self.token_init.get(id as usize)?.to_vec1()?;
            let r = self.token_rows.len();
            compact[r * width..(r + 1) * width].copy_from_slice(&row);
            self.token_row_of.insert(id, r as u32);
            self.token_rows.push(id);
        }
        self.vars[k].set(&Tensor::from_vec(
            compact,
            (TOKEN_ROWS, width),
            &Device::Cpu,
        )?)?;
        Ok(())
    }

    /// The full token table: initial rows, trained rows replaced.
    fn token_table(&self) -> Result<Tensor> {
        if self.token_rows.is_empty() {
            return Ok(self.token_init.clone());
        }
        let k = self.index_of(TOKEN_TABLE);
        let width = self.token_init.dims()[1];
        let mut full: Vec<f32> = self.token_init.flatten_all()?.to_vec1()?;
        let compact: Vec<f32> = self.vars[k].as_tensor().flatten_all()?.to_vec1()?;
        for (r, &id) in self.token_rows.iter().enumerate() {
            let id = id as usize;
            full[id * width..(id + 1) * width]
                .copy_from_slice(&compact[r * width..(r + 1) * width]);
        }
        Ok(Tensor::from_vec(
            full,
            self.token_init.dims(),
            &Device::Cpu,
        )?)
    }

    /// The training model: the token table is the compact trainable one (ids remapped).
    fn train_model(&self) -> Result<ClipModel> {
        let map: HashMap<String, Tensor> = self
            .names
            .iter()
            .zip(&self.vars)
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect();
        let mut cfg = self.clip_cfg.clone();
        cfg.text.vocab_size = TOKEN_ROWS;
        let store = TensorStore::new(map, Path::new("<training>"))?.differentiable(true);
        Ok(ClipModel::from_store(cfg, &store)?)
    }

    /// The parameters by Hugging Face name (`logit_scale` included).
    pub fn tensors(&self) -> Result<HashMap<String, Tensor>> {
        let mut m: HashMap<String, Tensor> = self
            .names
            .iter()
            .zip(&self.vars)
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect();
        m.insert(TOKEN_TABLE.into(), self.token_table()?);
        Ok(m)
    }

    /// The encoder's model over the current parameters (full token table);
    /// `differentiable` selects the autograd-capable ops.
    pub fn model(&self, differentiable: bool) -> Result<ClipModel> {
        let store = TensorStore::new(self.tensors()?, Path::new("<training>"))?
            .differentiable(differentiable);
        Ok(ClipModel::from_store(self.clip_cfg.clone(), &store)?)
    }

    /// The current model as a `Clip` (bundled tokenizer, CLIP preprocessing, training words).
    pub fn clip(&self) -> Result<Clip> {
        let mut c = Clip::from_model(self.model(false)?, "<training>")?;
        c.training_words = Some(self.words.clone());
        Ok(c)
    }

    /// Token ids of `text` as `Clip::embed_text` feeds them.
    pub fn ids(&self, text: &str) -> Result<Vec<u32>> {
        let ids = self.tokenizer.encode(text)?;
        Ok(ids
            .into_iter()
            .take(self.clip_cfg.text.max_position_embeddings)
            .collect())
    }

    fn sampling(&self) -> Sampling {
        let c = &self.cfg;
        Sampling {
            window_min: c.window_min,
            window_max: c.window_max,
            p_object: c.p_object_centred,
            p_part: c.p_part_centred,
            min_fraction: c.min_fraction,
            part_centre: c.part_centre_fraction,
            p_region: c.p_region,
        }
    }

    /// The batch of step `step`: a pure function of the seed, the step and the pool.
    pub fn batch(&self, pool: &ScenePool, step: usize) -> Result<Batch> {
        let s = self.sampling();
        let input = self.cfg.model.image_size;
        let per = 3 * input * input;
        let bsz = self.cfg.batch;
        let seed = self.cfg.seed;
        let items = (0..bsz)
            .into_par_iter()
            .map(|k| {
                let mut rng = Rng::new(hash_words(&[seed, step as u64, k as u64]));
                let (w, d) = pool.sample(&s, &mut rng)?;
                let text = d.phrasings[rng.index(d.phrasings.len())].clone();
                let mut px = vec![0f32; per];
                pool.prepare(&w, input, &mut px);
                Ok((w, d.phrasings, text, px))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut texts: Vec<String> = Vec::new();
        for (_, _, t, _) in &items {
            if !texts.contains(t) {
                texts.push(t.clone());
            }
        }
        let mut anchors = Vec::new();
        if self.cfg.anchor_weight > 0.0 {
            for a in anchor_texts() {
                let k = match texts.iter().position(|t| *t == a) {
                    Some(k) => k,
                    None => {
                        texts.push(a);
                        texts.len() - 1
                    }
                };
                anchors.push(k);
            }
        }
        let u = texts.len();
        let mut positive = vec![0f32; bsz * u];
        let mut buf = Vec::with_capacity(bsz * per);
        let mut windows = Vec::with_capacity(bsz);
        for (b, (w, phr, _, px)) in items.into_iter().enumerate() {
            for (k, t) in texts.iter().enumerate() {
                if phr.contains(t) {
                    positive[b * u + k] = 1.0;
                }
            }
            buf.extend_from_slice(&px);
            windows.push(w);
        }
        let pixels = Tensor::from_vec(buf, (bsz, 3, input, input), &Device::Cpu)?;
        Ok(Batch {
            pixels,
            texts,
            positive,
            windows,
            anchors,
        })
    }

    /// The training objective of a batch: multi-positive InfoNCE plus `anchor_weight` times
    /// the anchor cross-entropy.
    pub fn batch_loss(&self, logits: &Tensor, batch: &Batch) -> Result<Tensor> {
        let l = multi_positive_infonce(logits, &batch.positive)?;
        if batch.anchors.is_empty() {
            return Ok(l);
        }
        let a = anchor_cross_entropy(logits, &batch.positive, &batch.anchors)?;
        Ok((l + (a * f64::from(self.cfg.anchor_weight))?)?)
    }

    /// Logits `[B, U]` = exp(logit_scale) * cos(image, text) of a batch under `model`
    /// (`compact`: the training model, whose token ids are rows of the compact table).
    pub fn logits(&self, model: &ClipModel, batch: &Batch, compact: bool) -> Result<Tensor> {
        let img = l2_normalize(&model.vision.forward(&batch.pixels)?)?;
        let mut ids = batch
            .texts
            .iter()
            .map(|t| self.ids(t))
            .collect::<Result<Vec<_>>>()?;
        if compact {
            for s in &mut ids {
                for id in s.iter_mut() {
                    *id = *self.token_row_of.get(id).ok_or_else(|| {
                        TrainError::Config(format!("token {id} has no trainable row"))
                    })?;
                }
            }
        }
        let txt = l2_normalize(&model.text.forward_batch(&ids)?)?;
        let scale = self.logit_scale_var().as_tensor().exp()?;
        Ok(img.matmul(&txt.t()?)?.broadcast_mul(&scale)?)
    }

    fn logit_scale_var(&self) -> &Var {
        // the last parameter, pushed in `new`
        &self.vars[self.vars.len() - 1]
    }

    /// Loss of a batch under the current parameters (no update).
    pub fn loss(&self, batch: &Batch) -> Result<f32> {
        let model = self.model(false)?;
        let logits = self.logits(&model, batch, false)?;
        Ok(self.batch_loss(&logits, batch)?.to_scalar::<f32>()?)
    }

    /// One optimiser step on the batch of the current step, at the scheduled learning rate.
    pub fn train_step(&mut self, pool: &ScenePool) -> Result<StepStats> {
        let lr = self.cfg.lr_at(self.step);
        self.train_step_lr(pool, lr)
    }

    /// One optimiser step at learning rate `lr`.
    pub fn train_step_lr(&mut self, pool: &ScenePool, lr: f64) -> Result<StepStats> {
        let step = self.step;
        let batch = self.batch(pool, step)?;
        // the words of texts that truly describe a window of the batch (an anchor text no
        // window shows is only a negative: its words are not learned)
        let u = batch.texts.len();
        for (k, t) in batch.texts.iter().enumerate() {
            if (0..batch.windows.len()).any(|b| batch.positive[b * u + k] > 0.0) {
                self.words.extend(text_words(t));
            }
        }
        self.assign_rows(&batch.texts)?;
        let model = self.train_model()?;
        let logits = self.logits(&model, &batch, true)?;
        let loss = self.batch_loss(&logits, &batch)?;
        let grads = loss.backward()?;
        let lv: Vec<Vec<f32>> = logits.detach().to_vec2()?;
        let hits = lv
            .iter()
            .enumerate()
            .filter(|(b, row)| {
                let best = row
                    .iter()
                    .enumerate()
                    .max_by(|x, y| x.1.total_cmp(y.1))
                    .map_or(0, |(k, _)| k);
                batch.positive[b * u + best] > 0.0
            })
            .count();
        let gs: Vec<Option<Tensor>> = self.vars.iter().map(|v| grads.get(v).cloned()).collect();
        let mut sq = 0f64;
        for g in gs.iter().flatten() {
            sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
        let norm = sq.sqrt();
        let clip = if norm > self.cfg.grad_clip {
            self.cfg.grad_clip / norm
        } else {
            1.0
        };
        let t = (step + 1) as i32;
        let (c1, c2) = (1.0 / (1.0 - BETA1.powi(t)), 1.0 / (1.0 - BETA2.powi(t)));
        for (k, g) in gs.into_iter().enumerate() {
            let Some(g) = g else { continue };
            let g = (g * clip)?;
            let m = ((&self.m[k] * BETA1)? + (&g * (1.0 - BETA1))?)?;
            let v = ((&self.v[k] * BETA2)? + (g.sqr()? * (1.0 - BETA2))?)?;
            let theta = self.vars[k].as_tensor().detach();
            let wd = if decays(&self.names[k], theta.rank()) {
                self.cfg.weight_decay
            } else {
                0.0
            };
            let upd = ((&m * c1)? / ((&v * c2)?.sqrt()? + ADAM_EPS)?)?;
            let next = ((theta * (1.0 - lr * wd))? - (upd * lr)?)?;
            self.vars[k].set(&next)?;
            self.m[k] = m;
            self.v[k] = v;
        }
        let ls = self.logit_scale_var();
        let s = ls.as_tensor().to_scalar::<f32>()?;
        if s > MAX_LOGIT_SCALE {
            ls.set(&Tensor::new(MAX_LOGIT_SCALE, &Device::Cpu)?)?;
        }
        self.step += 1;
        Ok(StepStats {
            step,
            loss: loss.to_scalar::<f32>()?,
            acc: hits as f32 / batch.windows.len() as f32,
            texts: u,
            lr,
            grad_norm: norm as f32,
            temperature_inv: s.min(MAX_LOGIT_SCALE).exp(),
        })
    }

    /// Write `dir/state-<step>.safetensors` (parameters and AdamW moments, f32) and then
    /// `dir/state.json` (step, vocabulary, config) pointing at it, both atomically; older
    /// state files are removed afterwards.
    pub fn save_checkpoint(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let mut map = HashMap::new();
        for (k, n) in self.names.iter().enumerate() {
            map.insert(format!("param.{n}"), self.vars[k].as_tensor().clone());
            map.insert(format!("adam_m.{n}"), self.m[k].clone());
            map.insert(format!("adam_v.{n}"), self.v[k].clone());
        }
        let file = format!("state-{:07}.safetensors", self.step);
        save_tensors(&dir.join(&file), &map)?;
        let state = State {
            format: STATE_FORMAT.into(),
            step: self.step,
            train_seconds: self.train_seconds,
            weights: file.clone(),
            words: self.words.iter().cloned().collect(),
            token_rows: self.token_rows.clone(),
            config: self.cfg.clone(),
        };
        let js = serde_json::to_vec_pretty(&state).map_err(|e| TrainError::Format {
            path: dir.join("state.json"),
            msg: e.to_string(),
        })?;
        write_atomic(&dir.join("state.json"), &js)?;
        for e in std::fs::read_dir(dir).map_err(io_err(dir))?.flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if n.starts_with("state-") && n.ends_with(".safetensors") && n != file {
                let _ = std::fs::remove_file(e.path());
            }
        }
        Ok(())
    }

    /// Resume from `dir/state.json`. The stored config must equal `cfg` except for `steps`
    /// (which may grow) and `checkpoint_every`.
    pub fn resume(dir: &Path, cfg: TrainClipConfig) -> Result<Self> {
        let sp = dir.join("state.json");
        let s = std::fs::read_to_string(&sp).map_err(io_err(&sp))?;
        let state: State = serde_json::from_str(&s).map_err(|e| TrainError::Format {
            path: sp.clone(),
            msg: e.to_string(),
        })?;
        if state.format != STATE_FORMAT {
            return Err(TrainError::Format {
                path: sp,
                msg: format!("format {:?}, expected {STATE_FORMAT:?}", state.format),
            });
        }
        let mut same = state.config.clone();
        same.steps = cfg.steps;
        same.checkpoint_every = cfg.checkpoint_every;
        if same != cfg {
            return Err(TrainError::Config(format!(
                "{}: the checkpoint was trained with a different configuration; only --steps \
                 may change on --resume (stored: {})",
                sp.display(),
                serde_json::to_string(&state.config).unwrap_or_default()
            )));
        }
        let mut t = Self::new(cfg)?;
        let wp: PathBuf = dir.join(&state.weights);
        let map = read_tensors(&wp)?;
        for (k, n) in t.names.clone().iter().enumerate() {
            let get = |p: &str| {
                let key = format!("{p}.{n}");
                let x = map.get(&key).ok_or_else(|| TrainError::Format {
                    path: wp.clone(),
                    msg: format!("tensor {key} missing"),
                })?;
                if x.dims() != t.vars[k].dims() || x.dtype() != DType::F32 {
                    return Err(TrainError::Format {
                        path: wp.clone(),
                        msg: format!(
                            "tensor {key}: shape {:?} {:?}, expected {:?} f32",
                            x.dims(),
                            x.dtype(),
                            t.vars[k].dims()
                        ),
                    });
                }
                Ok(x.clone())
            };
            t.vars[k].set(&get("param")?)?;
            t.m[k] = get("adam_m")?;
            t.v[k] = get("adam_v")?;
        }
        t.step = state.step;
        t.train_seconds = state.train_seconds;
        t.words = state.words.into_iter().collect();
        if state.token_rows.len() > TOKEN_ROWS
            || state
                .token_rows
                .iter()
                .any(|&i| i as usize >= t.token_init.dims()[0])
        {
            return Err(TrainError::Format {
                path: sp,
                msg: "token_rows out of range".into(),
            });
        }
        t.token_row_of = state
            .token_rows
            .iter()
            .enumerate()
            .map(|(r, &id)| (id, r as u32))
            .collect();
        t.token_rows = state.token_rows;
        Ok(t)
    }
}

/// Export the trainer's current model to `dir` in the Hugging Face CLIP layout:
/// `config.json`, `model.safetensors` (f16 when `cfg.export_f16`), `preprocessor_config.json`
/// (CLIP mean/std at the model's size), `training_words.json` and `train_config.json`.
/// Each file is written atomically.
pub fn export_model(t: &Trainer, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let js = |v: &serde_json::Value, p: &Path| -> Result<()> {
        let s = serde_json::to_vec_pretty(v).map_err(|e| TrainError::Format {
            path: p.to_path_buf(),
            msg: e.to_string(),
        })?;
        write_atomic(p, &s)
    };
    let dtype = if t.cfg.export_f16 {
        DType::F16
    } else {
        DType::F32
    };
    let mut map = HashMap::new();
    for (n, x) in t.tensors()? {
        map.insert(n, x.to_dtype(dtype)?);
    }
    save_tensors(&dir.join("model.safetensors"), &map)?;
    let mut cfg = t.cfg.model.hf_config();
    if !t.cfg.export_f16 {
        cfg["torch_dtype"] = "float32".into();
    }
    js(&cfg, &dir.join("config.json"))?;
    let s = t.cfg.model.image_size;
    let mean = clipgrasp_encoder::preprocess::CLIP_MEAN;
    let std = clipgrasp_encoder::preprocess::CLIP_STD;
    js(
        &serde_json::json!({
            "image_processor_type": "CLIPImageProcessor",
            "do_resize": true, "size": {"shortest_edge": s},
            "do_center_crop": true, "crop_size": {"height": s, "width": s},
            "do_normalize": true, "image_mean": mean, "image_std": std,
            "resample": 3, "do_convert_rgb": true
        }),
        &dir.join("preprocessor_config.json"),
    )?;
    let words: Vec<&String> = t.words.iter().collect();
    js(
        &serde_json::to_value(words).unwrap_or_default(),
        &dir.join(clipgrasp_encoder::TRAINING_WORDS_FILE),
    )?;
    js(
        &serde_json::to_value(&t.cfg).unwrap_or_default(),
        &dir.join("train_config.json"),
    )?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn t(v: Vec<f32>, b: usize, u: usize) -> Tensor {
        Tensor::from_vec(v, (b, u), &Device::Cpu).unwrap()
    }

    #[test]
    fn infonce_by_hand_and_columns_without_positive_left_out() {
        // 2 windows, 2 texts, the identity as positives; logits [[1, 0], [0, 1]]:
        // every row and column is -log(e / (e + 1)) = ln(1 + e^-1)
        let l = t(vec![1.0, 0.0, 0.0, 1.0], 2, 2);
        let got = multi_positive_infonce(&l, &[1.0, 0.0, 0.0, 1.0])
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let want = (1.0f32 + (-1.0f32).exp()).ln();
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        // a third text nobody shows: a negative in the rows, absent from the column mean.
        // rows: -log(e / (e + 1 + e^0.5)); columns 0 and 1 unchanged
        let l = t(vec![1.0, 0.0, 0.5, 0.0, 1.0, 0.5], 2, 3);
        let got = multi_positive_infonce(&l, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let e = 1.0f32.exp();
        let row = ((e + 1.0 + 0.5f32.exp()) / e).ln();
        let col = (1.0f32 + (-1.0f32).exp()).ln();
        let want = 0.5 * (row + col);
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn anchor_cross_entropy_by_hand() {
        // 3 windows, 4 texts, anchors are columns 1 and 3. Window 0 is anchor 1, window 1
        // anchor 3, window 2 has no true anchor (left out of the mean).
        let l = t(
            vec![
                5.0, 2.0, 9.0, 0.0, //
                0.0, 1.0, 9.0, 3.0, //
                0.0, 4.0, 0.0, 4.0,
            ],
            3,
            4,
        );
        let pos = [
            1.0, 1.0, 0.0, 0.0, //
            0.0, 0.0, 1.0, 1.0, //
            1.0, 0.0, 0.0, 0.0,
        ];
        let got = anchor_cross_entropy(&l, &pos, &[1, 3])
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        // window 0: -log(e^2 / (e^2 + e^0)); window 1: -log(e^3 / (e^1 + e^3))
        let w0 = (1.0f32 + (-2.0f32).exp()).ln();
        let w1 = (1.0f32 + (-2.0f32).exp()).ln();
        let want = 0.5 * (w0 + w1);
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        // no anchors: zero
        let z = anchor_cross_entropy(&l, &pos, &[]).unwrap();
        assert_eq!(z.to_scalar::<f32>().unwrap(), 0.0);
    }
}
