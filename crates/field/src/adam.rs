//! Sparse Adam (Kingma & Ba, "Adam: A Method for Stochastic Optimization", ICLR 2015) over the
//! grid points a batch touched, as Plenoxels/DVGO do on dense grids: only those rows of the
//! parameters and moments are updated, in parallel over disjoint index ranges. The one
//! optimiser of both fields: the radiance field runs one [`SparseAdam`] for its density (rows
//! of 1) and one for its SH coefficients (rows of `3 (deg+1)^2`), the feature field one for
//! its `[sigma2, f_1..f_D]` rows and one for its background.

use rayon::prelude::*;

/// Splits `s` (rows of `stride` values, one per grid point) at the point indices `bounds`,
/// returning each part with the index of its first point.
fn split_at_bounds<'a>(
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

/// The touched points cut into about `4 x threads` runs of disjoint index ranges, so that the
/// rows of every array over the same points can be updated in parallel without locks.
#[derive(Clone, Debug)]
pub struct Partition<'a> {
    /// Point index where each part but the first begins.
    pub bounds: Vec<usize>,
    /// The touched points of each part (sorted).
    pub parts: Vec<&'a [u32]>,
}

impl<'a> Partition<'a> {
    /// Cuts `touched` (sorted, unique) at quantiles of its entries.
    pub fn new(touched: &'a [u32]) -> Self {
        let n = (rayon::current_num_threads() * 4).max(1);
        let mut bounds: Vec<usize> = if touched.is_empty() {
            Vec::new()
        } else {
            (1..n)
                .map(|k| touched[k * touched.len() / n] as usize)
                .collect()
        };
        bounds.dedup();
        let mut parts = Vec::with_capacity(bounds.len() + 1);
        let mut rest = touched;
        for &bd in &bounds {
            let (a, b) = rest.split_at(rest.partition_point(|&i| (i as usize) < bd));
            parts.push(a);
            rest = b;
        }
        parts.push(rest);
        Self { bounds, parts }
    }

    /// `s` (rows of `stride` values, one per point) cut at the same bounds, each part with the
    /// index of its first point.
    pub fn split<'s>(&self, s: &'s mut [f32], stride: usize) -> Vec<(usize, &'s mut [f32])> {
        split_at_bounds(s, &self.bounds, stride)
    }
}

/// Sparse Adam over one parameter array of rows of `stride` values (one row per grid point):
/// its moments (on huge pages, as large as the parameters) and step count.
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

/// One update's constants with the bias correction folded in:
/// `lr m / bc1 / (sqrt(v / bc2) + eps) = (lr sqrt(bc2) / bc1) m / (sqrt(v) + eps sqrt(bc2))`.
#[derive(Clone, Copy, Debug)]
struct Folded {
    b1: f32,
    b2: f32,
    /// `bc1 = 1 - beta1^t`.
    bc1: f32,
    /// `sqrt(bc2) = sqrt(1 - beta2^t)`.
    sq2: f32,
    eps: f32,
}

impl SparseAdam {
    pub fn new(len: usize, stride: usize, beta1: f32, beta2: f32, eps: f32) -> Self {
        Self {
            stride,
            m: crate::mem::zeroed(len),
            v: crate::mem::zeroed(len),
            t: 0,
            beta1,
            beta2,
            eps,
        }
    }

    /// One update of the rows `touched` (sorted, unique) of `params`, with the gradient the sum
    /// of `grads` (each as long as `params`; their touched rows are zeroed). Column `c` of a
    /// row uses learning rate `lr[c]`. Rows of the widths the fields use (1, 3, 12, 17, 27,
    /// 33 and 65 values) run a kernel of that width fixed at compile time, which vectorises
    /// (square root and division included); other widths take the same arithmetic in a
    /// loop over a runtime width.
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
        debug_assert_eq!(params.len(), self.m.len());
        self.t += 1;
        let t = self.t.min(i32::MAX as u64) as i32;
        let h = Folded {
            b1: self.beta1,
            b2: self.beta2,
            bc1: 1.0 - self.beta1.powi(t),
            sq2: (1.0 - self.beta2.powi(t)).sqrt(),
            eps: self.eps,
        };
        let part = Partition::new(touched);
        let ps = part.split(params, stride);
        let ms = part.split(&mut self.m, stride);
        let vs = part.split(&mut self.v, stride);
        // Buffer-major to part-major.
        let mut gparts: Vec<Vec<&mut [f32]>> = (0..part.parts.len()).map(|_| Vec::new()).collect();
        for g in grads.iter_mut() {
            for (k, (_, s)) in part.split(g, stride).into_iter().enumerate() {
                gparts[k].push(s);
            }
        }
        part.parts
            .par_iter()
            .zip(ps)
            .zip(ms)
            .zip(vs)
            .zip(gparts)
            .for_each(|((((idx, (lo, p)), (_, m)), (_, v)), mut gs)| {
                let rows = Rows {
                    idx,
                    lo,
                    params: p,
                    m,
                    v,
                    grads: &mut gs,
                };
                match stride {
                    1 => rows.update::<1>(lr, h),
                    3 => rows.update::<3>(lr, h),
                    12 => rows.update::<12>(lr, h),
                    17 => rows.update::<17>(lr, h),
                    27 => rows.update::<27>(lr, h),
                    33 => rows.update::<33>(lr, h),
                    65 => rows.update::<65>(lr, h),
                    _ => rows.update_dyn(stride, lr, h),
                }
            });
    }
}

/// The rows of one part: `params`, `m`, `v` and every gradient slice start at point `lo`.
struct Rows<'p, 'g> {
    idx: &'p [u32],
    lo: usize,
    params: &'p mut [f32],
    m: &'p mut [f32],
    v: &'p mut [f32],
    grads: &'p mut [&'g mut [f32]],
}

impl Rows<'_, '_> {
    #[inline(always)]
    fn update<const CH: usize>(self, lr: &[f32], h: Folded) {
        fn row<const CH: usize>(s: &mut [f32], l: usize) -> &mut [f32; CH] {
            (&mut s[l * CH..l * CH + CH])
                .try_into()
                .expect("a CH-wide row")
        }
        let lr: [f32; CH] = std::array::from_fn(|c| lr[c] / h.bc1 * h.sq2);
        let eps = h.eps * h.sq2;
        for &i in self.idx {
            let l = i as usize - self.lo;
            let mut g = [0.0f32; CH];
            for b in self.grads.iter_mut() {
                let r = row::<CH>(b, l);
                for c in 0..CH {
                    g[c] += r[c];
                }
                *r = [0.0; CH];
            }
            let (p, m, v) = (
                row::<CH>(self.params, l),
                row::<CH>(self.m, l),
                row::<CH>(self.v, l),
            );
            for c in 0..CH {
                m[c] = h.b1 * m[c] + (1.0 - h.b1) * g[c];
                v[c] = h.b2 * v[c] + (1.0 - h.b2) * g[c] * g[c];
                p[c] -= lr[c] * m[c] / (v[c].sqrt() + eps);
            }
        }
    }

    fn update_dyn(self, stride: usize, lr: &[f32], h: Folded) {
        let lr: Vec<f32> = lr.iter().map(|l| l / h.bc1 * h.sq2).collect();
        let eps = h.eps * h.sq2;
        for &i in self.idx {
            let row = (i as usize - self.lo) * stride;
            for (c, &lr) in lr.iter().enumerate() {
                let j = row + c;
                let mut g = 0.0;
                for b in self.grads.iter_mut() {
                    g += b[j];
                    b[j] = 0.0;
                }
                self.m[j] = h.b1 * self.m[j] + (1.0 - h.b1) * g;
                self.v[j] = h.b2 * self.v[j] + (1.0 - h.b2) * g * g;
                self.params[j] -= lr * self.m[j] / (self.v[j].sqrt() + eps);
            }
        }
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

    /// Textbook Adam in f64 on dense rows, for comparison.
    fn reference(p: &mut [f64], m: &mut [f64], v: &mut [f64], g: &[f64], lr: &[f64], t: i32) {
        let (b1, b2, eps) = (0.9f64, 0.99f64, 1e-8f64);
        let s = lr.len();
        for j in 0..p.len() {
            m[j] = b1 * m[j] + (1.0 - b1) * g[j];
            v[j] = b2 * v[j] + (1.0 - b2) * g[j] * g[j];
            let mh = m[j] / (1.0 - b1.powi(t));
            let vh = v[j] / (1.0 - b2.powi(t));
            p[j] -= lr[j % s] * mh / (vh.sqrt() + eps);
        }
    }

    /// Every row width, the fixed-width kernels (1, 3, 12, 17, 27, 33, 65) and the runtime
    /// one (5, 40): three steps over a sparse set of rows, gradients split over two buffers,
    /// match textbook Adam in f64; untouched rows stay put.
    #[test]
    fn every_row_width_matches_textbook_adam() {
        for stride in [1usize, 3, 5, 12, 17, 27, 33, 40, 65] {
            let rows = 300;
            let n = rows * stride;
            let touched: Vec<u32> = (0..rows as u32).filter(|i| i % 3 != 1).collect();
            let lr: Vec<f32> = (0..stride).map(|c| 0.01 * (1 + c % 4) as f32).collect();
            let mut p: Vec<f32> = (0..n).map(|j| (j as f32 * 0.37).sin()).collect();
            let mut a = SparseAdam::new(n, stride, 0.9, 0.99, 1e-8);
            let mut pr: Vec<f64> = p.iter().map(|&x| x as f64).collect();
            let (mut mr, mut vr) = (vec![0.0f64; n], vec![0.0f64; n]);
            for t in 1..=3 {
                let g = |j: usize| {
                    let r = j / stride;
                    if r % 3 == 1 {
                        0.0
                    } else {
                        ((j * 7 + t * 13) as f32 * 0.61).cos()
                    }
                };
                let mut g0: Vec<f32> = (0..n).map(|j| 0.25 * g(j)).collect();
                let mut g1: Vec<f32> = (0..n).map(|j| 0.75 * g(j)).collect();
                let full: Vec<f64> = (0..n).map(|j| g0[j] as f64 + g1[j] as f64).collect();
                a.step(&mut p, &mut [&mut g0, &mut g1], &touched, &lr);
                assert!(g0.iter().chain(&g1).all(|&x| x == 0.0), "stride {stride}");
                let lr64: Vec<f64> = lr.iter().map(|&l| l as f64).collect();
                // Untouched rows have zero gradient and zero moments: Adam leaves them alone.
                reference(&mut pr, &mut mr, &mut vr, &full, &lr64, t as i32);
            }
            for j in 0..n {
                let err = (p[j] as f64 - pr[j]).abs();
                assert!(
                    err < 1e-5,
                    "stride {stride}, value {j}: {} vs {}",
                    p[j],
                    pr[j]
                );
            }
            assert_eq!(a.t, 3);
        }
    }
}
