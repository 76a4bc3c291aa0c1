//! Fused inference path of the transformer block stack (CPU, f32): the same arithmetic as
//! `model::Block::forward` (transformers' `CLIPEncoderLayer`, pre-norm), written on flat
//! buffers so that one forward allocates its four work buffers once and reuses them in every
//! layer.
//!
//! What it saves against the composed candle ops (profiled on ViT-B/32, batch 32, 2 threads:
//! 47 % of the time was outside the matmul kernel): the bias is written into the output before
//! the matmul accumulates onto it, and the residual is accumulated in place (no add pass, no
//! new tensor); q, k and v are read with strides straight from the fused projection's output
//! and each head's result is written into its columns (no permute or transpose copies);
//! attention runs one task per (image, head) with its own small score buffer; the activation
//! is one pass in place. Matrix products go through the `gemm` crate, candle's own CPU kernel.
//!
//! Used whenever a model is not built for autograd; [`crate::TensorStore::differentiable`]
//! keeps the composed ops (the reference the parity tests compare against).

use candle_core::{CpuStorage, Storage, StorageRef, Tensor};
use gemm::Parallelism;
use rayon::prelude::*;

use crate::config::Activation;

/// A read view of a contiguous f32 CPU tensor.
pub(crate) struct F32View<'a> {
    guard: StorageRef<'a>,
    start: usize,
    len: usize,
}

impl F32View<'_> {
    /// `None` unless `t` is a contiguous f32 tensor on the CPU.
    pub(crate) fn of(t: &Tensor) -> Option<F32View<'_>> {
        let (guard, layout) = t.storage_and_layout();
        let (start, end) = layout.contiguous_offsets()?;
        matches!(&*guard, Storage::Cpu(CpuStorage::F32(_))).then_some(F32View {
            guard,
            start,
            len: end - start,
        })
    }

    pub(crate) fn slice(&self) -> &[f32] {
        match &*self.guard {
            Storage::Cpu(CpuStorage::F32(v)) => &v[self.start..self.start + self.len],
            // `of` admits only f32 CPU storage.
            _ => &[],
        }
    }
}

/// The weights of one block, read in place (`*_wt` are `[in, out]` row-major).
pub(crate) struct BlockWeights<'a> {
    pub ln1_w: F32View<'a>,
    pub ln1_b: F32View<'a>,
    pub qkv_wt: F32View<'a>,
    pub qkv_b: F32View<'a>,
    pub o_wt: F32View<'a>,
    pub o_b: F32View<'a>,
    pub ln2_w: F32View<'a>,
    pub ln2_b: F32View<'a>,
    pub fc1_wt: F32View<'a>,
    pub fc1_b: F32View<'a>,
    pub fc2_wt: F32View<'a>,
    pub fc2_b: F32View<'a>,
    pub eps: f32,
    pub heads: usize,
    pub act: Activation,
}

impl BlockWeights<'_> {
    /// Hidden width and MLP width, or `None` when the tensors do not fit together.
    fn dims(&self) -> Option<(usize, usize)> {
        let c = self.ln1_w.len;
        let i = self.fc1_b.len;
        let ok = c > 0
            && self.heads > 0
            && c.is_multiple_of(self.heads)
            && self.ln1_b.len == c
            && self.qkv_wt.len == c * 3 * c
            && self.qkv_b.len == 3 * c
            && self.o_wt.len == c * c
            && self.o_b.len == c
            && self.ln2_w.len == c
            && self.ln2_b.len == c
            && self.fc1_wt.len == c * i
            && self.fc2_wt.len == i * c
            && self.fc2_b.len == c;
        ok.then_some((c, i))
    }
}

/// Work buffers of one forward, sized for `rows` tokens.
#[derive(Default)]
pub(crate) struct Scratch {
    normed: Vec<f32>,
    qkv: Vec<f32>,
    attended: Vec<f32>,
    hidden: Vec<f32>,
}

fn parallelism() -> Parallelism {
    match rayon::current_num_threads() {
        0 | 1 => Parallelism::None,
        n => Parallelism::Rayon(n),
    }
}

/// Rows (or elements) handed to one rayon task in the row-wise passes.
fn rows_per_task(rows: usize) -> usize {
    rows.div_ceil(4 * rayon::current_num_threads().max(1))
        .max(1)
}

/// `dst = LayerNorm(src)` row by row (`c` columns), as `torch.nn.LayerNorm` (biased variance).
fn layer_norm(src: &[f32], dst: &mut [f32], w: &[f32], b: &[f32], eps: f32) {
    let c = w.len();
    let chunk = rows_per_task(src.len() / c) * c;
    dst.par_chunks_mut(chunk)
        .zip(src.par_chunks(chunk))
        .for_each(|(d, s)| {
            for (dr, sr) in d.chunks_exact_mut(c).zip(s.chunks_exact(c)) {
                let mean = sr.iter().sum::<f32>() / c as f32;
                let var = sr.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / c as f32;
                let inv = 1.0 / (var + eps).sqrt();
                for (((o, &x), &g), &bb) in dr.iter_mut().zip(sr).zip(w).zip(b) {
                    *o = (x - mean) * inv * g + bb;
                }
            }
        });
}

/// `dst (+)= src @ wt + bias` for `rows` rows: `src` is `[rows, in]`, `wt` `[in, out]`.
/// With `accumulate` the product and the bias are added onto `dst` (the residual).
fn linear(src: &[f32], wt: &[f32], bias: &[f32], dst: &mut [f32], accumulate: bool) {
    let out = bias.len();
    let inp = wt.len() / out;
    let rows = src.len() / inp;
    let chunk = rows_per_task(rows) * out;
    dst.par_chunks_mut(chunk).for_each(|d| {
        for r in d.chunks_exact_mut(out) {
            if accumulate {
                r.iter_mut().zip(bias).for_each(|(o, b)| *o += b);
            } else {
                r.copy_from_slice(bias);
            }
        }
    });
    matmul_acc(src, wt, dst, inp, out, parallelism());
}

/// A strided f32 matrix operand: pointer, row stride, column stride (in elements).
type Operand = (*const f32, usize, usize);

/// `dst = lhs @ rhs` (`read_dst`: `dst += lhs @ rhs`) for an `m x k` `lhs` and a `k x n`
/// `rhs`; `dst` is `m x n` with row stride `dst_rs` and unit column stride.
///
/// # Safety
/// Every operand must address `m x k`, `k x n` and `m x n` valid elements with its strides,
/// and `dst` must not overlap the others.
unsafe fn gemm_f32(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    dst_rs: usize,
    read_dst: bool,
    lhs: Operand,
    rhs: Operand,
    par: Parallelism,
) {
    // SAFETY: the caller guarantees the operands (see above).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            read_dst,
            lhs.0,
            lhs.2 as isize,
            lhs.1 as isize,
            rhs.0,
            rhs.2 as isize,
            rhs.1 as isize,
            if read_dst { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// `dst += src @ wt` through MKL's `cblas_sgemm` (feature `mkl`; MKL threads itself).
#[cfg(feature = "mkl")]
fn matmul_acc(src: &[f32], wt: &[f32], dst: &mut [f32], inp: usize, out: usize, _: Parallelism) {
    use std::ffi::c_int;
    extern "C" {
        // MKL's CBLAS (linked through candle-core's `mkl` feature, intel-mkl-src)
        fn cblas_sgemm(
            layout: c_int,
            transa: c_int,
            transb: c_int,
            m: c_int,
            n: c_int,
            k: c_int,
            alpha: f32,
            a: *const f32,
            lda: c_int,
            b: *const f32,
            ldb: c_int,
            beta: f32,
            c: *mut f32,
            ldc: c_int,
        );
    }
    const ROW_MAJOR: c_int = 101;
    const NO_TRANS: c_int = 111;
    let rows = src.len() / inp;
    debug_assert_eq!(dst.len(), rows * out);
    let (m, n, k) = (rows as c_int, out as c_int, inp as c_int);
    // SAFETY: row-major buffers of the sizes the leading dimensions describe (`src` rows x
    // inp, `wt` inp x out, `dst` rows x out); beta = 1 accumulates onto `dst`.
    unsafe {
        cblas_sgemm(
            ROW_MAJOR,
            NO_TRANS,
            NO_TRANS,
            m,
            n,
            k,
            1.0,
            src.as_ptr(),
            k,
            wt.as_ptr(),
            n,
            1.0,
            dst.as_mut_ptr(),
            n,
        );
    }
}

/// `dst += src @ wt` (`src` `[rows, inp]`, `wt` `[inp, out]`, `dst` `[rows, out]`).
#[cfg(not(feature = "mkl"))]
fn matmul_acc(src: &[f32], wt: &[f32], dst: &mut [f32], inp: usize, out: usize, par: Parallelism) {
    let rows = src.len() / inp;
    debug_assert_eq!(dst.len(), rows * out);
    // SAFETY: the three buffers are distinct, row-major and of the sizes the strides describe
    // (`src` rows x inp, `wt` inp x out, `dst` rows x out).
    unsafe {
        gemm_f32(
            (rows, out, inp),
            dst.as_mut_ptr(),
            out,
            true,
            (src.as_ptr(), inp, 1),
            (wt.as_ptr(), out, 1),
            par,
        );
    }
}

/// `e^y` without a libm call, so that loops over it vectorise: `y = n ln 2 + r` with `n` the
/// nearest integer (the 1.5 * 2^23 rounding trick) and `|r| <= ln 2 / 2`, `e^r` by its Taylor
/// polynomial of degree 7 (truncation below 2e-8 relative), `2^n` written into the exponent
/// bits. `y` is clamped to [-87, 88], where `e^y` stays a normal f32.
#[inline(always)]
fn exp(y: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 = LN2_HI + LN2_LO, LN2_HI = 355 / 512 so that n * LN2_HI is exact
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23
    let y = y.clamp(-87.0, 88.0);
    let n = (y * LOG2E + ROUND) - ROUND;
    let r = (y - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits(((n as i32 + 127) << 23) as u32)
}

/// The activation in place.
fn activate(x: &mut [f32], act: Activation) -> candle_core::Result<()> {
    if act == Activation::Gelu {
        // erf-GELU: Rust's std has no erf, so candle's kernel (one tensor per call).
        let v = Tensor::from_slice(x, x.len(), &candle_core::Device::Cpu)?
            .gelu_erf()?
            .to_vec1::<f32>()?;
        x.copy_from_slice(&v);
        return Ok(());
    }
    x.par_chunks_mut(rows_per_task(x.len())).for_each(|s| {
        if act == Activation::QuickGelu {
            s.iter_mut().for_each(|v| *v /= 1.0 + exp(-1.702 * *v));
        } else {
            s.iter_mut().for_each(|v| {
                let x = *v;
                let inner = 0.797_884_6 * (x + 0.044_715 * x * x * x);
                *v = 0.5 * x * (1.0 + inner.tanh());
            });
        }
    });
    Ok(())
}

/// Self-attention of every (image, head): reads q, k, v from `qkv` (`[B, T, 3, H, d]`, the
/// query pre-scaled) and writes each head's output into its columns of `out` (`[B, T, H*d]`).
/// `causal` masks keys after the query (the text tower).
fn attention(
    qkv: &[f32],
    out: &mut [f32],
    b: usize,
    t: usize,
    c: usize,
    heads: usize,
    causal: bool,
) {
    let d = c / heads;
    let (qkv_ptr, out_ptr) = (qkv.as_ptr() as usize, out.as_mut_ptr() as usize);
    (0..b * heads).into_par_iter().for_each_init(
        || vec![0f32; t * t],
        |scores, task| {
            let (bi, hi) = (task / heads, task % heads);
            let row0 = bi * t;
            // SAFETY: q, k, v of this (image, head) lie inside `qkv` (rows row0..row0+t,
            // columns hi*d.. of each of the three C-wide parts); the output block (rows
            // row0..row0+t, columns hi*d..hi*d+d of `out`) belongs to this task alone.
            unsafe {
                let q = (qkv_ptr as *const f32).add(row0 * 3 * c + hi * d);
                let k = q.add(c);
                let v = q.add(2 * c);
                // scores = q k^T: k read transposed (row stride 1, column stride 3C)
                gemm_f32(
                    (t, t, d),
                    scores.as_mut_ptr(),
                    t,
                    false,
                    (q, 3 * c, 1),
                    (k, 1, 3 * c),
                    Parallelism::None,
                );
                for (i, row) in scores.chunks_exact_mut(t).enumerate() {
                    let live = if causal { i + 1 } else { t };
                    let max = row[..live].iter().fold(f32::NEG_INFINITY, |m, &s| m.max(s));
                    row[..live].iter_mut().for_each(|s| *s = exp(*s - max));
                    let sum: f32 = row[..live].iter().sum();
                    let inv = 1.0 / sum;
                    row[..live].iter_mut().for_each(|s| *s *= inv);
                    row[live..].iter_mut().for_each(|s| *s = 0.0);
                }
                let o = (out_ptr as *mut f32).add(row0 * c + hi * d);
                gemm_f32(
                    (t, d, t),
                    o,
                    c,
                    false,
                    (scores.as_ptr(), t, 1),
                    (v, 3 * c, 1),
                    Parallelism::None,
                );
            }
        },
    );
}

/// Runs `blocks` on `x` (`[b, t, C]` row-major) in place. `Ok(None)` (nothing changed) when a
/// block's weights do not fit `x`.
pub(crate) fn forward_blocks(
    blocks: &[BlockWeights<'_>],
    x: &mut [f32],
    b: usize,
    t: usize,
    causal: bool,
    scratch: &mut Scratch,
) -> candle_core::Result<Option<()>> {
    let rows = b * t;
    let mut widths = Vec::with_capacity(blocks.len());
    for w in blocks {
        let Some((c, i)) = w.dims().filter(|(c, _)| rows * c == x.len()) else {
            return Ok(None);
        };
        widths.push((c, i));
    }
    for (w, &(c, i)) in blocks.iter().zip(&widths) {
        scratch.normed.resize(rows * c, 0.0);
        scratch.qkv.resize(rows * 3 * c, 0.0);
        scratch.attended.resize(rows * c, 0.0);
        scratch.hidden.resize(rows * i, 0.0);
        layer_norm(
            x,
            &mut scratch.normed,
            w.ln1_w.slice(),
            w.ln1_b.slice(),
            w.eps,
        );
        linear(
            &scratch.normed,
            w.qkv_wt.slice(),
            w.qkv_b.slice(),
            &mut scratch.qkv,
            false,
        );
        attention(
            &scratch.qkv,
            &mut scratch.attended,
            b,
            t,
            c,
            w.heads,
            causal,
        );
        linear(&scratch.attended, w.o_wt.slice(), w.o_b.slice(), x, true);
        layer_norm(
            x,
            &mut scratch.normed,
            w.ln2_w.slice(),
            w.ln2_b.slice(),
            w.eps,
        );
        linear(
            &scratch.normed,
            w.fc1_wt.slice(),
            w.fc1_b.slice(),
            &mut scratch.hidden,
            false,
        );
        activate(&mut scratch.hidden, w.act)?;
        linear(&scratch.hidden, w.fc2_wt.slice(), w.fc2_b.slice(), x, true);
    }
    Ok(Some(()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_std_within_two_ulps_and_saturates() {
        // (below e^-80 the results approach the subnormals, where the relative error grows)
        let mut worst = 0.0f32;
        for k in -80_000..87_990 {
            let y = k as f32 * 1e-3;
            let (a, b) = (exp(y), y.exp());
            worst = worst.max((a - b).abs() / b);
        }
        assert!(worst < 2.5e-7, "worst relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(-1000.0) > 0.0 && exp(-1000.0) < 1e-37);
        assert!(exp(1000.0).is_finite());
    }

    #[test]
    fn layer_norm_by_hand() {
        // row [1, 2, 3, 6]: mean 3, variance (4 + 1 + 0 + 9) / 4 = 3.5
        let src = [1.0, 2.0, 3.0, 6.0];
        let mut dst = [0.0; 4];
        layer_norm(
            &src,
            &mut dst,
            &[1.0, 1.0, 2.0, 1.0],
            &[0.0, 0.0, 0.0, 1.0],
            0.0,
        );
        let s = 3.5f32.sqrt();
        let want = [-2.0 / s, -1.0 / s, 0.0, 3.0 / s + 1.0];
        for (a, b) in dst.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{dst:?}");
        }
    }

    #[test]
    fn linear_writes_or_accumulates_the_bias_and_product() {
        // x = [[1, 2]], W^T = [[1, 0, 1], [0, 1, 1]], b = [10, 20, 30]
        let x = [1.0, 2.0];
        let wt = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0];
        let b = [10.0, 20.0, 30.0];
        let mut y = [7.0; 3];
        linear(&x, &wt, &b, &mut y, false);
        assert_eq!(y, [11.0, 22.0, 33.0]);
        linear(&x, &wt, &b, &mut y, true);
        assert_eq!(y, [22.0, 44.0, 66.0]);
    }

    #[test]
    fn causal_attention_of_the_first_token_is_its_own_value() {
        // one image, two tokens, one head of width 1: q = k = 1, v = [3, 5]
        let qkv = [1.0, 1.0, 3.0, 1.0, 1.0, 5.0];
        let mut out = [0.0; 2];
        attention(&qkv, &mut out, 1, 2, 1, 1, true);
        // token 0 sees only itself; token 1 weighs both equally (same score)
        assert_eq!(out, [3.0, 4.0]);
        attention(&qkv, &mut out, 1, 2, 1, 1, false);
        assert_eq!(out, [4.0, 4.0]);
    }
}
