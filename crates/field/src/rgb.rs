//! The radiance field: a dense grid of raw density (post-activation, DVGO) and spherical
//! harmonic colour coefficients (Plenoxels), rendered by ray marching with empty-space skipping
//! and early ray termination. Forward and backward of one ray are fused in [`train_ray`]:
//! samples are kept in a per-thread scratch buffer and gradients are scattered into a
//! per-thread [`Grads`] buffer, so the hot loop allocates nothing and shares nothing.
//!
//! Density: `sigma = softplus(raw + shift) / ref_len` (per world unit), so
//! `alpha = 1 - exp(-softplus(raw + shift) * step / ref_len)`.
//! Colour: `c = sigmoid(sum_k Y_k(d) coef_k)` per channel, `d` the ray direction.

use clipgrasp_core::{Aabb, Ray};
use glam::Vec3;

use crate::adam::TouchSet;
use crate::grid::{trilinear_weights, Cell, GridGeom, Occupancy};
use crate::sh;

/// Grid radiance field. `sh` is laid out `[point][channel r,g,b][basis]`.
#[derive(Clone, Debug)]
pub struct RadianceField {
    pub geom: GridGeom,
    /// Spherical harmonic degree of the colour (0, 1 or 2).
    pub sh_degree: u32,
    /// Raw (pre-activation) density per grid point.
    pub density: Vec<f32>,
    /// SH coefficients, `3 * (sh_degree + 1)^2` per grid point.
    pub sh: Vec<f32>,
    /// Added to the raw density before softplus (sets the initial opacity).
    pub density_shift: f32,
    /// Length unit of the density: `sigma = softplus(.) / ref_len`.
    pub ref_len: f32,
}

/// How rays are marched.
#[derive(Clone, Copy, Debug)]
pub struct MarchParams {
    /// Distance between samples (world units).
    pub step: f32,
    /// Samples whose weight `T * alpha` is below this are skipped (no colour evaluated).
    pub weight_threshold: f32,
    /// Stop when the transmittance falls below this.
    pub min_transmittance: f32,
    pub background: [f32; 3],
}

/// What a rendered ray returns.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RayOutput {
    pub rgb: [f32; 3],
    /// Accumulated opacity `1 - T_end`.
    pub opacity: f32,
    /// `sum_i w_i t_i` (not normalised by the opacity).
    pub depth_sum: f32,
}

/// A kept sample of one ray (forward values needed by the backward pass).
#[derive(Clone, Copy, Debug, Default)]
pub struct Sample {
    cell_base: u32,
    frac: [f32; 3],
    x: f32,
    alpha: f32,
    trans: f32,
    rgb: [f32; 3],
}

/// Per-thread gradient accumulator with the list of grid points it touched.
#[derive(Debug)]
pub struct Grads {
    pub density: Vec<f32>,
    pub sh: Vec<f32>,
    pub touched: TouchSet,
    pub scratch: Vec<Sample>,
}

impl Grads {
    pub fn new(field: &RadianceField) -> Self {
        let n = field.geom.len();
        Self {
            density: crate::mem::zeroed(n),
            sh: crate::mem::zeroed(field.sh.len()),
            touched: TouchSet::new(n),
            scratch: Vec::with_capacity(1024),
        }
    }

    /// Bitset of the touched points (bit `i % 64` of word `i / 64`).
    pub fn marks(&self) -> &[u64] {
        self.touched.marks()
    }

    /// Forgets which points were touched (the gradients themselves are zeroed by the optimiser).
    pub fn clear_marks(&mut self) {
        self.touched.clear();
    }
}

/// `ln(1 + e^x)`, exact to f32 (linear above 20).
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `shift` such that a raw density of 0 gives opacity `alpha` over a step of `step_over_ref`
/// reference lengths.
pub fn shift_for_alpha(alpha: f32, step_over_ref: f32) -> f32 {
    ((1.0 - alpha).powf(-1.0 / step_over_ref) - 1.0).ln()
}

impl RadianceField {
    /// A field over `geom` with all raw densities and coefficients 0.
    pub fn new(geom: GridGeom, sh_degree: u32, density_shift: f32, ref_len: f32) -> Self {
        let n = geom.len();
        Self {
            geom,
            sh_degree,
            density: crate::mem::zeroed(n),
            sh: crate::mem::zeroed(n * 3 * sh::basis_len(sh_degree)),
            density_shift,
            ref_len,
        }
    }

    pub fn channels(&self) -> usize {
        3 * sh::basis_len(self.sh_degree)
    }

    /// Opacity over one step of `step` world units for a raw density.
    #[inline(always)]
    pub fn alpha(&self, raw: f32, step: f32) -> f32 {
        1.0 - (-softplus(raw + self.density_shift) * step / self.ref_len).exp()
    }

    /// Raw density interpolated at a world point (`None` outside the grid).
    pub fn raw_density_at(&self, p: Vec3) -> Option<f32> {
        let c = self.geom.locate(p)?;
        Some(self.raw_density(&c))
    }

    /// Physical density `sigma` (per world unit) at a world point; 0 outside the grid.
    pub fn sigma_at(&self, p: Vec3) -> f32 {
        self.raw_density_at(p)
            .map_or(0.0, |r| softplus(r + self.density_shift) / self.ref_len)
    }

    #[inline(always)]
    fn raw_density(&self, c: &Cell) -> f32 {
        let w = trilinear_weights(c.frac);
        let off = self.geom.corner_offsets();
        let b = c.base as usize;
        let mut v = 0.0;
        for n in 0..8 {
            v += w[n] * self.density[b + off[n] as usize];
        }
        v
    }

    /// Resamples every channel trilinearly onto `geom` (coarse-to-fine growth, box shrinking)
    /// and changes the SH degree (new coefficients start at 0, the DC term is kept).
    pub fn resampled(&self, geom: GridGeom, sh_degree: u32) -> Self {
        use rayon::prelude::*;
        let mut out = Self::new(geom, sh_degree, self.density_shift, self.ref_len);
        let (src_n, dst_n) = (sh::basis_len(self.sh_degree), sh::basis_len(sh_degree));
        let keep = src_n.min(dst_n);
        let src_ch = 3 * src_n;
        let dst_ch = 3 * dst_n;
        let off = self.geom.corner_offsets();
        let plane = geom.res[1] * geom.res[2];
        out.density
            .par_chunks_mut(plane)
            .zip(out.sh.par_chunks_mut(plane * dst_ch))
            .enumerate()
            .for_each(|(i, (dens, shs))| {
                for j in 0..geom.res[1] {
                    for k in 0..geom.res[2] {
                        let p = geom
                            .point(i, j, k)
                            .clamp(self.geom.aabb.min, self.geom.aabb.max);
                        let local = j * geom.res[2] + k;
                        let Some(c) = self.geom.locate(p) else {
                            continue;
                        };
                        let w = trilinear_weights(c.frac);
                        let mut d = 0.0;
                        let dst = &mut shs[local * dst_ch..(local + 1) * dst_ch];
                        for n in 0..8 {
                            let idx = c.base as usize + off[n] as usize;
                            d += w[n] * self.density[idx];
                            for ch in 0..3 {
                                for kk in 0..keep {
                                    dst[ch * dst_n + kk] +=
                                        w[n] * self.sh[idx * src_ch + ch * src_n + kk];
                                }
                            }
                        }
                        dens[local] = d;
                    }
                }
            });
        out
    }

    /// Box of the grid points whose opacity over `step` exceeds `alpha_threshold`, keeping only
    /// the 26-connected components of at least `min_component` times the size of the largest
    /// one, so that isolated floaters do not stretch it; `None` when no point qualifies.
    pub fn occupied_bounds(
        &self,
        step: f32,
        alpha_threshold: f32,
        min_component: f64,
    ) -> Option<Aabb> {
        let g = &self.geom;
        let occ: Vec<bool> = self
            .density
            .iter()
            .map(|&r| self.alpha(r, step) > alpha_threshold)
            .collect();
        let mut label = vec![u32::MAX; occ.len()];
        let mut comps: Vec<(usize, [usize; 3], [usize; 3])> = Vec::new();
        let mut stack = Vec::new();
        for seed in 0..occ.len() {
            if !occ[seed] || label[seed] != u32::MAX {
                continue;
            }
            let id = comps.len() as u32;
            let (mut n, mut lo, mut hi) = (0usize, [usize::MAX; 3], [0usize; 3]);
            label[seed] = id;
            stack.push(seed);
            while let Some(i) = stack.pop() {
                let c = g.unflatten(i);
                n += 1;
                for a in 0..3 {
                    lo[a] = lo[a].min(c[a]);
                    hi[a] = hi[a].max(c[a]);
                }
                for dx in -1i64..=1 {
                    for dy in -1i64..=1 {
                        for dz in -1i64..=1 {
                            let q = [c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz];
                            if (0..3).any(|a| q[a] < 0 || q[a] >= g.res[a] as i64) {
                                continue;
                            }
                            let j = g.index(q[0] as usize, q[1] as usize, q[2] as usize);
                            if occ[j] && label[j] == u32::MAX {
                                label[j] = id;
                                stack.push(j);
                            }
                        }
                    }
                }
            }
            comps.push((n, lo, hi));
        }
        let largest = comps.iter().map(|c| c.0).max()?;
        let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
        for (n, clo, chi) in &comps {
            if *n as f64 >= min_component * largest as f64 {
                for a in 0..3 {
                    lo[a] = lo[a].min(clo[a]);
                    hi[a] = hi[a].max(chi[a]);
                }
            }
        }
        Some(Aabb::new(
            g.point(lo[0], lo[1], lo[2]),
            g.point(hi[0], hi[1], hi[2]),
        ))
    }

    /// Occupancy for skipping: cells whose corner maximum gives opacity above `alpha_threshold`.
    pub fn occupancy(&self, step: f32, alpha_threshold: f32) -> Occupancy {
        // The opacity increases with the raw density: comparing raw values with the raw density
        // of the threshold opacity spares two transcendentals per grid point.
        let raw_threshold = self.raw_for_alpha(alpha_threshold, step);
        Occupancy::from_values(&self.geom, &self.density, |raw| raw > raw_threshold)
    }

    /// The raw density whose opacity over `step` is `alpha` (inverse of [`Self::alpha`]):
    /// `softplus^-1(-ln(1 - alpha) ref_len / step) - shift`, with `softplus^-1(y) = y +
    /// ln(1 - e^-y)`, in f64 for thresholds as small as 1e-9.
    pub fn raw_for_alpha(&self, alpha: f32, step: f32) -> f32 {
        let y = -(-(alpha as f64)).ln_1p() * self.ref_len as f64 / step as f64;
        (y + (-(-y).exp_m1()).ln()) as f32 - self.density_shift
    }

    /// Renders one ray (no gradients). `jitter` in `[0, 1)` offsets the first sample.
    pub fn render_ray(
        &self,
        occ: &Occupancy,
        ray: &Ray,
        mp: &MarchParams,
        jitter: f32,
    ) -> RayOutput {
        match self.sh_degree {
            0 => self.render_ray_impl::<3>(occ, ray, mp, jitter),
            1 => self.render_ray_impl::<12>(occ, ray, mp, jitter),
            _ => self.render_ray_impl::<27>(occ, ray, mp, jitter),
        }
    }

    /// Marches `ray` through the occupied cells of the grid, calling `f(t, cell)` for each
    /// sample; `f` returns `false` to stop (early termination). See [`crate::grid::march`].
    #[inline(always)]
    pub fn march(
        &self,
        occ: &Occupancy,
        ray: &Ray,
        step: f32,
        jitter: f32,
        f: impl FnMut(f32, &Cell) -> bool,
    ) {
        crate::grid::march(&self.geom, occ, ray, step, jitter, f)
    }

    #[inline(always)]
    fn color<const CH: usize>(&self, cell: &Cell, w: &[f32; 8], basis: &[f32; 9]) -> [f32; 3] {
        let off = self.geom.corner_offsets();
        let mut acc = [0.0f32; CH];
        for n in 0..8 {
            let idx = (cell.base + off[n]) as usize * CH;
            let row: &[f32; CH] = self.sh[idx..idx + CH].try_into().expect("CH-wide row");
            for c in 0..CH {
                acc[c] += w[n] * row[c];
            }
        }
        let nsh = CH / 3;
        let mut rgb = [0.0f32; 3];
        for ch in 0..3 {
            let mut l = 0.0;
            for k in 0..nsh {
                l += basis[k] * acc[ch * nsh + k];
            }
            rgb[ch] = sigmoid(l);
        }
        rgb
    }

    fn render_ray_impl<const CH: usize>(
        &self,
        occ: &Occupancy,
        ray: &Ray,
        mp: &MarchParams,
        jitter: f32,
    ) -> RayOutput {
        let mut basis = [0.0f32; 9];
        sh::eval::<9>(ray.dir, &mut basis);
        let mut out = RayOutput::default();
        let mut trans = 1.0f32;
        self.march(occ, ray, mp.step, jitter, |t, cell| {
            let alpha = self.alpha(self.raw_density(cell), mp.step);
            let w = trans * alpha;
            if w < mp.weight_threshold {
                return true;
            }
            let rgb = self.color::<CH>(cell, &trilinear_weights(cell.frac), &basis);
            for c in 0..3 {
                out.rgb[c] += w * rgb[c];
            }
            out.depth_sum += w * t;
            trans *= 1.0 - alpha;
            trans > mp.min_transmittance
        });
        for c in 0..3 {
            out.rgb[c] += trans * mp.background[c];
        }
        out.opacity = 1.0 - trans;
        out
    }
}

/// The loss of one training ray: `scale * (|C - target|^2 + per_sample * sum_i w_i |c_i -
/// target|^2)`, `C` the rendered colour, `c_i` and `w_i` the colour and weight of sample `i`.
/// The second term is DVGO's per-sample colour loss (Sun et al. 2022, "Direct Voxel Grid
/// Optimization", `weight_rgbper`): every sample that contributes should have the pixel's
/// colour by itself, not only in the mix. Its weights `w_i` are held fixed (no density
/// gradient), as in DVGO.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayLoss {
    /// Weight of the whole loss (`1 / (3 * batch)` makes it a mean over the batch).
    pub scale: f32,
    /// Weight of the per-sample term relative to the photometric one (0: off).
    pub per_sample: f32,
}

impl RayLoss {
    /// The photometric term alone.
    #[cfg(test)]
    pub fn photometric(scale: f32) -> Self {
        Self {
            scale,
            per_sample: 0.0,
        }
    }
}

/// Fused forward + backward of one training ray against `target` under `loss`; gradients
/// are added to `grads`. Returns `|C - target|^2`.
pub fn train_ray(
    field: &RadianceField,
    occ: &Occupancy,
    ray: &Ray,
    mp: &MarchParams,
    jitter: f32,
    target: [f32; 3],
    loss: RayLoss,
    grads: &mut Grads,
) -> f32 {
    match field.sh_degree {
        0 => train_ray_impl::<3>(field, occ, ray, mp, jitter, target, loss, grads),
        1 => train_ray_impl::<12>(field, occ, ray, mp, jitter, target, loss, grads),
        _ => train_ray_impl::<27>(field, occ, ray, mp, jitter, target, loss, grads),
    }
}

fn train_ray_impl<const CH: usize>(
    field: &RadianceField,
    occ: &Occupancy,
    ray: &Ray,
    mp: &MarchParams,
    jitter: f32,
    target: [f32; 3],
    loss: RayLoss,
    grads: &mut Grads,
) -> f32 {
    let mut basis = [0.0f32; 9];
    sh::eval::<9>(ray.dir, &mut basis);
    let mut scratch = std::mem::take(&mut grads.scratch);
    scratch.clear();
    let mut trans = 1.0f32;
    let mut c_out = [0.0f32; 3];
    field.march(occ, ray, mp.step, jitter, |_t, cell| {
        let x = field.raw_density(cell) + field.density_shift;
        let alpha = 1.0 - (-softplus(x) * mp.step / field.ref_len).exp();
        let w = trans * alpha;
        if w < mp.weight_threshold {
            return true;
        }
        let rgb = field.color::<CH>(cell, &trilinear_weights(cell.frac), &basis);
        for c in 0..3 {
            c_out[c] += w * rgb[c];
        }
        scratch.push(Sample {
            cell_base: cell.base,
            frac: cell.frac,
            x,
            alpha,
            trans,
            rgb,
        });
        trans *= 1.0 - alpha;
        trans > mp.min_transmittance
    });
    let mut err2 = 0.0;
    let mut g = [0.0f32; 3];
    for c in 0..3 {
        c_out[c] += trans * mp.background[c];
        let e = c_out[c] - target[c];
        err2 += e * e;
        g[c] = 2.0 * e * loss.scale;
    }
    let per_sample = 2.0 * loss.scale * loss.per_sample;
    // Backward, back to front. `behind` is the colour seen behind sample i per unit
    // transmittance (B_{i+1}); see `render::composite_backward`.
    let off = field.geom.corner_offsets();
    let nsh = CH / 3;
    let step_over_ref = mp.step / field.ref_len;
    let mut behind = mp.background;
    for s in scratch.iter().rev() {
        let w = s.trans * s.alpha;
        let mut d_alpha = 0.0;
        let mut d_logit = [0.0f32; 3];
        for c in 0..3 {
            d_alpha += g[c] * s.trans * (s.rgb[c] - behind[c]);
            let d_rgb = w * (g[c] + per_sample * (s.rgb[c] - target[c]));
            d_logit[c] = d_rgb * s.rgb[c] * (1.0 - s.rgb[c]);
            behind[c] = s.alpha * s.rgb[c] + (1.0 - s.alpha) * behind[c];
        }
        // alpha = 1 - exp(-softplus(x) k)  =>  d alpha / d x = (1 - alpha) k sigmoid(x)
        let d_x = d_alpha * (1.0 - s.alpha) * step_over_ref * sigmoid(s.x);
        let mut d_coef = [0.0f32; CH];
        for ch in 0..3 {
            for k in 0..nsh {
                d_coef[ch * nsh + k] = d_logit[ch] * basis[k];
            }
        }
        let tw = trilinear_weights(s.frac);
        for n in 0..8 {
            let idx = s.cell_base + off[n];
            grads.touched.insert(idx);
            let i = idx as usize;
            grads.density[i] += tw[n] * d_x;
            let row: &mut [f32; CH] = (&mut grads.sh[i * CH..i * CH + CH])
                .try_into()
                .expect("CH-wide row");
            for c in 0..CH {
                row[c] += tw[n] * d_coef[c];
            }
        }
    }
    grads.scratch = scratch;
    err2
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render;
    use crate::testing::central_difference;

    fn small_field(sh_degree: u32) -> RadianceField {
        let geom = GridGeom::with_voxel(Aabb::cube(1.0), 0.25);
        let mut f = RadianceField::new(geom, sh_degree, shift_for_alpha(0.05, 0.5), 0.25);
        // Deterministic pseudo-random values.
        let mut s = 12345u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        };
        for v in &mut f.density {
            *v = 3.0 * next();
        }
        for v in &mut f.sh {
            *v = next();
        }
        f
    }

    fn params() -> MarchParams {
        MarchParams {
            step: 0.1,
            weight_threshold: 0.0,
            min_transmittance: 0.0,
            background: [1.0, 0.9, 0.8],
        }
    }

    fn test_ray() -> Ray {
        Ray {
            origin: Vec3::new(-2.0, 0.13, -0.21),
            dir: Vec3::new(1.0, 0.2, 0.35).normalize(),
        }
    }

    #[test]
    fn fused_forward_matches_reference_compositing() {
        let f = small_field(1);
        let occ = Occupancy::full(&f.geom);
        let mp = params();
        let ray = test_ray();
        // Reference: collect alphas and colours with the same marcher, composite with `render`.
        let mut alphas = vec![];
        let mut cols = vec![];
        let mut basis = [0.0f32; 9];
        sh::eval::<9>(ray.dir, &mut basis);
        f.march(&occ, &ray, mp.step, 0.3, |_, c| {
            alphas.push(f.alpha(f.raw_density(c), mp.step));
            cols.push(f.color::<12>(c, &trilinear_weights(c.frac), &basis));
            true
        });
        assert!(alphas.len() > 10);
        let want = render::composite(&alphas, &cols, mp.background);
        let got = f.render_ray(&occ, &ray, &mp, 0.3);
        for c in 0..3 {
            assert!((want[c] - got.rgb[c]).abs() < 1e-5);
        }
        let mut g = Grads::new(&f);
        let loss = RayLoss::photometric(1.0);
        let err = train_ray(&f, &occ, &ray, &mp, 0.3, [0.2, 0.4, 0.6], loss, &mut g);
        let e: f32 = (0..3)
            .map(|c| (got.rgb[c] - [0.2, 0.4, 0.6][c]).powi(2))
            .sum();
        assert!((err - e).abs() < 1e-5);
    }

    #[test]
    fn fused_backward_matches_finite_differences() {
        for deg in [0, 2] {
            let mut f = small_field(deg);
            let occ = Occupancy::full(&f.geom);
            let mp = params();
            let ray = test_ray();
            let target = [0.3, 0.5, 0.1];
            let mut g = Grads::new(&f);
            let loss = RayLoss::photometric(1.0);
            train_ray(&f, &occ, &ray, &mp, 0.3, target, loss, &mut g);
            assert!(!g.touched.is_empty());
            let loss = |f: &RadianceField| {
                let o = f.render_ray(&occ, &ray, &mp, 0.3);
                (0..3)
                    .map(|c| ((o.rgb[c] - target[c]) as f64).powi(2))
                    .sum::<f64>()
            };
            let h = 1e-2f32;
            let mut checked = 0;
            for &idx in g.touched.iter().step_by(3) {
                let i = idx as usize;
                let fd = central_difference(&mut f, |f| &mut f.density[i], h, loss);
                let an = g.density[i] as f64;
                assert!(
                    (fd - an).abs() < 2e-3 + 2e-2 * an.abs(),
                    "deg {deg} density {i}: fd {fd} vs {an}"
                );
                let ch = f.channels();
                for c in [0, ch / 2, ch - 1] {
                    let j = i * ch + c;
                    let fd = central_difference(&mut f, |f| &mut f.sh[j], h, loss);
                    let an = g.sh[j] as f64;
                    assert!(
                        (fd - an).abs() < 2e-3 + 2e-2 * an.abs(),
                        "deg {deg} sh {j}: fd {fd} vs {an}"
                    );
                }
                checked += 1;
            }
            assert!(checked > 5);
        }
    }

    #[test]
    fn per_sample_colour_loss_matches_finite_differences() {
        // The weights do not depend on the SH coefficients, so the SH gradient of the
        // per-sample term is exact: compare it with finite differences of the full loss.
        let mut f = small_field(1);
        let occ = Occupancy::full(&f.geom);
        let mp = params();
        let ray = test_ray();
        let target = [0.3, 0.5, 0.1];
        let loss = RayLoss {
            scale: 0.7,
            per_sample: 0.5,
        };
        let mut g = Grads::new(&f);
        train_ray(&f, &occ, &ray, &mp, 0.3, target, loss, &mut g);
        let total = |f: &RadianceField| {
            let mut basis = [0.0f32; 9];
            sh::eval::<9>(ray.dir, &mut basis);
            let (mut trans, mut per) = (1.0f64, 0.0f64);
            f.march(&occ, &ray, mp.step, 0.3, |_, c| {
                let a = f.alpha(f.raw_density(c), mp.step) as f64;
                let rgb = f.color::<12>(c, &trilinear_weights(c.frac), &basis);
                let e: f64 = (0..3).map(|k| ((rgb[k] - target[k]) as f64).powi(2)).sum();
                per += trans * a * e;
                trans *= 1.0 - a;
                true
            });
            let o = f.render_ray(&occ, &ray, &mp, 0.3);
            let photo: f64 = (0..3)
                .map(|c| ((o.rgb[c] - target[c]) as f64).powi(2))
                .sum();
            loss.scale as f64 * (photo + loss.per_sample as f64 * per)
        };
        let mut plain = Grads::new(&f);
        train_ray(
            &f,
            &occ,
            &ray,
            &mp,
            0.3,
            target,
            RayLoss::photometric(0.7),
            &mut plain,
        );
        let h = 1e-2f32;
        let mut checked = 0;
        for &idx in g.touched.iter().step_by(3) {
            for c in [0, 5, 11] {
                let j = idx as usize * 12 + c;
                let fd = central_difference(&mut f, |f| &mut f.sh[j], h, total);
                let an = g.sh[j] as f64;
                assert!(
                    (fd - an).abs() < 2e-3 + 2e-2 * an.abs(),
                    "sh {j}: fd {fd} vs {an}"
                );
                checked += 1;
            }
        }
        assert!(checked > 10);
        // and the term is not negligible next to the photometric gradient
        let l1 = |v: &[f32]| v.iter().map(|x| x.abs()).sum::<f32>();
        let diff: Vec<f32> = g.sh.iter().zip(&plain.sh).map(|(a, b)| a - b).collect();
        assert!(
            l1(&diff) > 0.1 * l1(&plain.sh),
            "{} vs {}",
            l1(&diff),
            l1(&plain.sh)
        );
    }

    #[test]
    fn raw_for_alpha_inverts_alpha() {
        let f = small_field(0);
        for step in [0.01f32, 0.1, 0.7] {
            for a in [1e-4f32, 1e-2, 0.3, 0.9] {
                let raw = f.raw_for_alpha(a, step);
                let back = f.alpha(raw, step);
                // `alpha` itself is f32: 1 - exp(-x) resolves about 6e-8
                assert!(
                    (back - a).abs() < 2e-3 * a + 1e-7,
                    "step {step} alpha {a}: {back}"
                );
                assert!(f.alpha(raw - 0.05, step) < a && f.alpha(raw + 0.05, step) > a);
            }
        }
    }

    #[test]
    fn empty_space_skipping_does_not_change_the_image() {
        let mut f = small_field(0);
        // Empty everywhere but a dense slab on the plane z = 0 (grid index k = 4).
        let geom = f.geom;
        for (i, v) in f.density.iter_mut().enumerate() {
            *v = if geom.unflatten(i)[0] == 4 {
                8.0
            } else {
                -30.0
            };
        }
        let mp = MarchParams {
            step: 0.05,
            weight_threshold: 0.0,
            min_transmittance: 0.0,
            background: [1.0; 3],
        };
        let full = Occupancy::full(&f.geom);
        let occ = f.occupancy(mp.step, 1e-9);
        assert!(occ.fill_ratio() < 1.0);
        let ray = test_ray();
        let a = f.render_ray(&full, &ray, &mp, 0.5);
        let b = f.render_ray(&occ, &ray, &mp, 0.5);
        let mut n = 0;
        f.march(&full, &ray, mp.step, 0.5, |_, _| {
            n += 1;
            true
        });
        assert!(n > 10, "{n} samples");
        assert!(a.opacity > 0.01, "the ray must cross occupied cells: {a:?}");
        for c in 0..3 {
            assert!((a.rgb[c] - b.rgb[c]).abs() < 1e-4, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn occupied_bounds_ignore_small_floaters() {
        let geom = GridGeom::with_voxel(Aabb::cube(1.0), 0.1);
        let mut f = RadianceField::new(geom, 0, -10.0, 0.1);
        f.density.iter_mut().for_each(|v| *v = -20.0);
        // A 4x4x4 block (the object) and one isolated opaque point (a floater).
        for i in 5..9 {
            for j in 5..9 {
                for k in 5..9 {
                    f.density[geom.index(i, j, k)] = 30.0;
                }
            }
        }
        f.density[geom.index(19, 1, 2)] = 30.0;
        let b = f.occupied_bounds(0.05, 0.01, 0.05).expect("occupied");
        assert!(
            (b.min - geom.point(5, 5, 5)).length() < 1e-5
                && (b.max - geom.point(8, 8, 8)).length() < 1e-5,
            "{b:?}"
        );
        let all = f.occupied_bounds(0.05, 0.01, 0.0).expect("occupied");
        assert!(
            (all.max.x - geom.point(19, 0, 0).x).abs() < 1e-5,
            "with no filtering the floater counts: {all:?}"
        );
        f.density.iter_mut().for_each(|v| *v = -20.0);
        assert!(f.occupied_bounds(0.05, 0.01, 0.05).is_none());
    }

    #[test]
    fn resample_preserves_linear_fields() {
        let geom = GridGeom::with_voxel(Aabb::cube(1.0), 0.5);
        let mut f = RadianceField::new(geom, 0, 0.0, 1.0);
        for i in 0..geom.res[0] {
            for j in 0..geom.res[1] {
                for k in 0..geom.res[2] {
                    let p = geom.point(i, j, k);
                    f.density[geom.index(i, j, k)] = p.x + 2.0 * p.y - p.z;
                    f.sh[geom.index(i, j, k) * 3] = p.z;
                }
            }
        }
        let g = f.resampled(GridGeom::with_voxel(Aabb::cube(0.6), 0.1), 1);
        assert_eq!(g.channels(), 12);
        for p in [Vec3::new(0.1, -0.2, 0.3), Vec3::new(0.55, 0.5, -0.45)] {
            let v = g.raw_density_at(p).expect("inside");
            assert!((v - (p.x + 2.0 * p.y - p.z)).abs() < 1e-4, "{v}");
        }
    }
}
