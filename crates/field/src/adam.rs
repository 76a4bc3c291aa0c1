//! Sparse Adam (Kingma & Ba, "Adam: A Method for Stochastic Optimization", ICLR 2015) over the
//! grid points a batch touched, as Plenoxels/DVGO do on dense grids: only those rows of the
//! parameters and moments are updated, in parallel over disjoint index ranges.

use rayon::prelude::*;

/// Splits `s` (rows of `stride` values, one per grid point) at the point indices `bounds`,
/// returning each part with the index of its first point.
pub fn split_at_bounds<'a>(
    s: &'a mut [f32],
    bounds: &[usize],
    stride: usize,
) -> Vec<(usize, &'a mut [f32])> {
    let mut out = Vec::with_capacity(bounds.len() + 1);
    let mut rest = s;
    let mut lo = 0usize;
    for &bd in bounds {
        let (a, b) = std::mem::take(&mut rest).split_at_mut((bd - lo) * stride);
        out.push((lo, a));
        rest = b;
        lo = bd;
    }
    out.push((lo, rest));
    out
}

/// The grid points a gradient buffer touched: a bitset (bit `i % 64` of word `i / 64`) for
/// uniqueness and the list in touch order. Reads as the list (`Deref<Target = [u32]>`).
#[derive(Clone, Debug, Default)]
pub struct TouchSet {
    marks: Vec<u64>,
    list: Vec<u32>,
}

impl TouchSet {
    /// An empty set over `n` points.
    pub fn new(n: usize) -> Self {
        Self {
            marks: vec![0; n.div_ceil(64)],
            list: Vec::new(),
        }
    }

    #[inline(always)]
    pub fn insert(&mut self, idx: u32) {
        let (w, bit) = ((idx >> 6) as usize, 1u64 << (idx & 63));
        if self.marks[w] & bit == 0 {
            self.marks[w] |= bit;
            self.list.push(idx);
        }
    }

    /// The bitset.
    pub fn marks(&self) -> &[u64] {
        &self.marks
    }

    /// Empties the set (only the words it set are cleared).
    pub fn clear(&mut self) {
        for &i in &self.list {
            self.marks[(i >> 6) as usize] = 0;
        }
        self.list.clear();
    }
}

impl std::ops::Deref for TouchSet {
    type Target = [u32];
    fn deref(&self) -> &[u32] {
        &self.list
    }
}

/// Sorted union of the set bits of several bitsets (bit `i % 64` of word `i / 64`).
pub fn union_of_marks(marks: &[&[u64]]) -> Vec<u32> {
    let words = marks.first().map_or(0, |m| m.len());
    let mut out = Vec::new();
    for w in 0..words {
        let mut m = marks.iter().fold(0u64, |m, b| m | b[w]);
        while m != 0 {
            out.push((w * 64) as u32 + m.trailing_zeros());
            m &= m - 1;
        }
    }
    out
}

/// Adam moments of one parameter array of rows of `stride` values.
#[derive(Clone, Debug)]
pub struct SparseAdam {
    pub stride: usize,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    /// Number of updates so far (bias correction).
    pub t: u64,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl SparseAdam {
    pub fn new(len: usize, stride: usize, beta1: f32, beta2: f32, eps: f32) -> Self {
        Self {
            stride,
            m: vec![0.0; len],
            v: vec![0.0; len],
            t: 0,
            beta1,
            beta2,
            eps,
        }
    }

    /// One update of the rows `touched` (sorted, unique) of `params`, with the gradient the sum
    /// of `grads` (each as long as `params`; the touched rows are zeroed). Column `c` of a row
    /// uses learning rate `lr[c]`.
    pub fn step(
        &mut self,
        params: &mut [f32],
        grads: &mut [&mut [f32]],
        touched: &[u32],
        lr: &[f32],
    ) {
        if touched.is_empty() {
            return;
        }
        let stride = self.stride;
        debug_assert_eq!(lr.len(), stride);
        self.t += 1;
        let t = self.t.min(i32::MAX as u64) as i32;
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        let bc1 = 1.0 - b1.powi(t);
        let sq2 = (1.0 - b2.powi(t)).sqrt();
        let parts = (rayon::current_num_threads() * 4).max(1);
        let mut bounds: Vec<usize> = (1..parts)
            .map(|k| touched[k * touched.len() / parts] as usize)
            .collect();
        bounds.dedup();
        let mut idx_parts = Vec::with_capacity(bounds.len() + 1);
        let mut rest: &[u32] = touched;
        for &bd in &bounds {
            let cut = rest.partition_point(|&i| (i as usize) < bd);
            let (a, b) = rest.split_at(cut);
            idx_parts.push(a);
            rest = b;
        }
        idx_parts.push(rest);
        let ps = split_at_bounds(params, &bounds, stride);
        let ms = split_at_bounds(&mut self.m, &bounds, stride);
        let vs = split_at_bounds(&mut self.v, &bounds, stride);
        let mut gparts: Vec<Vec<&mut [f32]>> = (0..idx_parts.len()).map(|_| Vec::new()).collect();
        for g in grads.iter_mut() {
            for (k, (_, s)) in split_at_bounds(g, &bounds, stride).into_iter().enumerate() {
                gparts[k].push(s);
            }
        }
        idx_parts
            .into_par_iter()
            .zip(ps)
            .zip(ms)
            .zip(vs)
            .zip(gparts)
            .for_each(|((((idx, (lo, p)), (_, m)), (_, v)), mut gs)| {
                for &i in idx {
                    let row = (i as usize - lo) * stride;
                    for c in 0..stride {
                        let j = row + c;
                        let mut g = 0.0;
                        for b in gs.iter_mut() {
                            g += b[j];
                            b[j] = 0.0;
                        }
                        m[j] = b1 * m[j] + (1.0 - b1) * g;
                        v[j] = b2 * v[j] + (1.0 - b2) * g * g;
                        p[j] -= lr[c] / bc1 * m[j] / (v[j].sqrt() / sq2 + eps);
                    }
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One step from zero moments moves each touched parameter by `-lr * sign(g)` (Adam's first
    /// step, up to eps) and leaves the others alone; the gradients of touched rows are zeroed.
    #[test]
    fn first_step_is_minus_lr_sign_and_sparse() {
        let mut p = vec![1.0f32; 6 * 2];
        let mut g0 = vec![0.0f32; 12];
        let mut g1 = vec![0.0f32; 12];
        g0[2] = 0.5; // row 1, col 0
        g1[2] = 0.25;
        g1[9] = -3.0; // row 4, col 1
        let mut a = SparseAdam::new(12, 2, 0.9, 0.99, 1e-12);
        a.step(&mut p, &mut [&mut g0, &mut g1], &[1, 4], &[0.1, 0.01]);
        assert!((p[2] - 0.9).abs() < 1e-6);
        assert!((p[9] - 1.01).abs() < 1e-6);
        for (i, &v) in p.iter().enumerate() {
            if i != 2 && i != 9 {
                assert_eq!(v, 1.0, "untouched {i}");
            }
        }
        assert!(g0.iter().chain(&g1).all(|&g| g == 0.0));
        assert_eq!(union_of_marks(&[&[0b101], &[0b1000]]), vec![0, 2, 3]);
        let mut t = TouchSet::new(130);
        for i in [129, 3, 129, 64] {
            t.insert(i);
        }
        assert_eq!(&t[..], &[129, 3, 64]);
        assert_eq!(t.marks(), &[1 << 3, 1, 1 << 1]);
        t.clear();
        assert!(t.is_empty() && t.marks().iter().all(|&w| w == 0));
    }
}
