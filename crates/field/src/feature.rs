//! The CLIP feature field: a dense grid of `D` compressed CLIP coordinates (see [`crate::pca`])
//! and a density sigma2 of its own, trained separately from the radiance field on the encoder's
//! feature maps. At inference the opacity that renders features is chosen by [`Opacity`]:
//!
//! - `product` (the paper, "CLIP-NeRF" for grasping): `sigma = sigma1 * sigma2 * l2`, i.e.
//!   `sigma1 * softplus(raw2 + shift2)`, which ignores high CLIP density in empty space;
//! - `feature`: `sigma2 = softplus(raw2 + shift2) / l2` alone;
//! - `rgb`: `sigma1` alone, as LERF and F3RM render their language fields.
//!
//! `l2` is the reference length of the feature grid (its voxel), which makes the product a
//! density (per world unit) again. Rendered feature of a ray:
//! `F = sum_i T_i alpha_i f_i + T_end b` with `b` a learned background feature (rays that
//! leave the scene box see `b`). Training minimises `|F - target|^2` in the compressed space
//! (equal to the squared distance of the decoded CLIP vectors within the PCA subspace).
//! Forward and backward of a ray are fused ([`train_ray`]); the hot loop allocates nothing.

use std::fmt;
use std::str::FromStr;

use clipgrasp_core::Ray;
use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::adam::TouchSet;
use crate::error::FieldError;
use crate::grid::{march, trilinear_weights, Cell, GridGeom, Occupancy};
use crate::rgb::{sigmoid, softplus, RadianceField};

/// Which density renders the features.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Opacity {
    /// `sigma1 * sigma2` (the paper).
    Product,
    /// `sigma2` alone.
    Feature,
    /// `sigma1` alone (LERF, F3RM).
    Rgb,
}

impl Opacity {
    pub const ALL: [Opacity; 3] = [Opacity::Product, Opacity::Feature, Opacity::Rgb];

    pub fn name(self) -> &'static str {
        match self {
            Opacity::Product => "product",
            Opacity::Feature => "feature",
            Opacity::Rgb => "rgb",
        }
    }
}

impl fmt::Display for Opacity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Opacity {
    type Err = FieldError;
    fn from_str(s: &str) -> Result<Self, FieldError> {
        match s {
            "product" => Ok(Opacity::Product),
            "feature" => Ok(Opacity::Feature),
            "rgb" => Ok(Opacity::Rgb),
            _ => Err(FieldError::UnknownOpacity(s.to_string())),
        }
    }
}

/// Grid feature field. `params` is laid out `[point][raw sigma2, f_1 .. f_D]`.
#[derive(Clone, Debug)]
pub struct FeatureField {
    pub geom: GridGeom,
    /// Feature dimension `D` (PCA components).
    pub dim: usize,
    pub params: Vec<f32>,
    /// Feature seen by rays that leave the scene (`D` values).
    pub background: Vec<f32>,
    /// Added to the raw sigma2 before softplus.
    pub density_shift: f32,
    /// Length unit `l2` of sigma2.
    pub ref_len: f32,
}

/// Everything a feature ray needs: both fields, their occupancies and marching steps.
#[derive(Clone, Copy)]
pub struct FeatureScene<'a> {
    pub rgb: &'a RadianceField,
    pub rgb_occ: &'a Occupancy,
    /// Step of the `product` and `rgb` modes (those march the sigma1 grid).
    pub rgb_step: f32,
    pub feat: &'a FeatureField,
    pub feat_occ: &'a Occupancy,
    /// Step of the `feature` mode (marches the sigma2 grid).
    pub feat_step: f32,
    /// Samples with weight below this are skipped (as in the radiance field).
    pub weight_threshold: f32,
    /// Early termination transmittance.
    pub min_transmittance: f32,
}

/// What a rendered feature ray returns besides the feature.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FeatureRay {
    /// Accumulated opacity `1 - T_end`.
    pub opacity: f32,
    /// `sum_i w_i t_i` (not normalised).
    pub depth_sum: f32,
    /// Median depth: the sample where the transmittance first falls to 0.5 or below (the
    /// surface point; robust to semi-transparent fog in front of it). `None` if it never does.
    pub median_t: Option<f32>,
}

/// A kept sample of a training ray.
#[derive(Clone, Copy, Debug, Default)]
pub struct FeatureSample {
    cell_base: u32,
    frac: [f32; 3],
    alpha: f32,
    trans: f32,
    /// `d alpha / d raw2`.
    d_alpha_d_raw: f32,
}

/// Per-thread gradient buffer of the feature field, with the grid points it touched.
#[derive(Debug)]
pub struct FeatureGrads {
    pub params: Vec<f32>,
    pub background: Vec<f32>,
    pub touched: TouchSet,
    samples: Vec<FeatureSample>,
    feats: Vec<f32>,
    out: Vec<f32>,
    err: Vec<f32>,
    behind: Vec<f32>,
}

impl FeatureGrads {
    pub fn new(f: &FeatureField) -> Self {
        let n = f.geom.len();
        Self {
            params: vec![0.0; f.params.len()],
            background: vec![0.0; f.dim],
            touched: TouchSet::new(n),
            samples: Vec::with_capacity(512),
            feats: Vec::with_capacity(512 * f.dim),
            out: vec![0.0; f.dim],
            err: vec![0.0; f.dim],
            behind: vec![0.0; f.dim],
        }
    }

    pub fn marks(&self) -> &[u64] {
        self.touched.marks()
    }

    pub fn clear_marks(&mut self) {
        self.touched.clear();
    }
}

impl FeatureField {
    /// A field over `geom` with raw densities and features 0.
    pub fn new(geom: GridGeom, dim: usize, density_shift: f32, ref_len: f32) -> Self {
        Self {
            geom,
            dim,
            params: vec![0.0; geom.len() * (dim + 1)],
            background: vec![0.0; dim],
            density_shift,
            ref_len,
        }
    }

    /// Values per grid point (`1 + dim`).
    pub fn stride(&self) -> usize {
        self.dim + 1
    }

    /// `sigma2 * l2 = softplus(raw2 + shift)` (dimensionless), the factor of the product mode.
    #[inline(always)]
    pub fn gate(&self, raw: f32) -> f32 {
        softplus(raw + self.density_shift)
    }

    #[inline(always)]
    fn raw_density(&self, c: &Cell, w: &[f32; 8]) -> f32 {
        let off = self.geom.corner_offsets();
        let s = self.stride();
        let mut v = 0.0;
        for n in 0..8 {
            v += w[n] * self.params[(c.base + off[n]) as usize * s];
        }
        v
    }

    /// Adds `scale * feature(c)` to `out`.
    #[inline(always)]
    fn add_feature(&self, c: &Cell, w: &[f32; 8], scale: f32, out: &mut [f32]) {
        let off = self.geom.corner_offsets();
        let s = self.stride();
        for n in 0..8 {
            let row = (c.base + off[n]) as usize * s + 1;
            let wn = w[n] * scale;
            for (o, &p) in out.iter_mut().zip(&self.params[row..row + self.dim]) {
                *o += wn * p;
            }
        }
    }

    /// Raw sigma2 and the feature interpolated at a world point; `false` outside the grid.
    pub fn sample_at(&self, p: Vec3, feature: &mut [f32]) -> Option<f32> {
        let c = self.geom.locate(p)?;
        let w = trilinear_weights(c.frac);
        feature.iter_mut().for_each(|v| *v = 0.0);
        self.add_feature(&c, &w, 1.0, feature);
        Some(self.raw_density(&c, &w))
    }

    /// Occupancy of sigma2 alone: cells whose corner maximum gives opacity above
    /// `alpha_threshold` over `step`.
    pub fn occupancy(&self, step: f32, alpha_threshold: f32) -> Occupancy {
        let raw: Vec<f32> = self.params.iter().step_by(self.stride()).copied().collect();
        let k = step / self.ref_len;
        Occupancy::from_values(&self.geom, &raw, |r| {
            1.0 - (-self.gate(r) * k).exp() > alpha_threshold
        })
    }
}

impl FeatureScene<'_> {
    /// Calls `f(t, alpha, d alpha / d raw2, feature cell, trilinear weights)` for every sample
    /// of `ray` under `mode`; `f` returns `false` to stop.
    #[inline(always)]
    fn for_samples(
        &self,
        mode: Opacity,
        ray: &Ray,
        jitter: f32,
        mut f: impl FnMut(f32, f32, f32, &Cell, &[f32; 8]) -> bool,
    ) {
        let feat = self.feat;
        match mode {
            Opacity::Feature => {
                let k = self.feat_step / feat.ref_len;
                march(
                    &feat.geom,
                    self.feat_occ,
                    ray,
                    self.feat_step,
                    jitter,
                    |t, c| {
                        let w = trilinear_weights(c.frac);
                        let x = feat.raw_density(c, &w) + feat.density_shift;
                        let alpha = 1.0 - (-softplus(x) * k).exp();
                        f(t, alpha, (1.0 - alpha) * k * sigmoid(x), c, &w)
                    },
                )
            }
            Opacity::Product | Opacity::Rgb => {
                let rgb = self.rgb;
                let step = self.rgb_step;
                march(&rgb.geom, self.rgb_occ, ray, step, jitter, |t, c1| {
                    let raw1 = rgb_raw(rgb, c1);
                    let sigma1 = softplus(raw1 + rgb.density_shift) / rgb.ref_len;
                    let Some(c) = feat.geom.locate(ray.at(t)) else {
                        return true;
                    };
                    let w = trilinear_weights(c.frac);
                    if mode == Opacity::Rgb {
                        let alpha = 1.0 - (-sigma1 * step).exp();
                        return f(t, alpha, 0.0, &c, &w);
                    }
                    let x = feat.raw_density(&c, &w) + feat.density_shift;
                    let k = sigma1 * step;
                    let alpha = 1.0 - (-softplus(x) * k).exp();
                    f(t, alpha, (1.0 - alpha) * k * sigmoid(x), &c, &w)
                })
            }
        }
    }

    /// Renders the feature of `ray` under `mode` into `out` (`D` values), background included
    /// when `with_background`.
    pub fn render_ray(
        &self,
        mode: Opacity,
        ray: &Ray,
        jitter: f32,
        with_background: bool,
        out: &mut [f32],
    ) -> FeatureRay {
        out.iter_mut().for_each(|v| *v = 0.0);
        let mut trans = 1.0f32;
        let mut r = FeatureRay::default();
        let (wt, mt) = (self.weight_threshold, self.min_transmittance);
        self.for_samples(mode, ray, jitter, |t, alpha, _, c, w| {
            let wgt = trans * alpha;
            if wgt < wt {
                return true;
            }
            self.feat.add_feature(c, w, wgt, out);
            r.depth_sum += wgt * t;
            let before = trans;
            trans *= 1.0 - alpha;
            if before > 0.5 && trans <= 0.5 {
                r.median_t = Some(t);
            }
            trans > mt
        });
        if with_background {
            for (o, &b) in out.iter_mut().zip(&self.feat.background) {
                *o += trans * b;
            }
        }
        r.opacity = 1.0 - trans;
        r
    }
}

#[inline(always)]
fn rgb_raw(rgb: &RadianceField, c: &Cell) -> f32 {
    let w = trilinear_weights(c.frac);
    let off = rgb.geom.corner_offsets();
    let mut v = 0.0;
    for n in 0..8 {
        v += w[n] * rgb.density[(c.base + off[n]) as usize];
    }
    v
}

/// Fused forward + backward of one training ray under the loss `scale * |F - target|^2`
/// (`mode` is `feature` or `product`; `rgb` trains the features only). Gradients are added
/// to `g`; returns `|F - target|^2`.
pub fn train_ray(
    scene: &FeatureScene<'_>,
    mode: Opacity,
    ray: &Ray,
    jitter: f32,
    target: &[f32],
    scale: f32,
    g: &mut FeatureGrads,
) -> f32 {
    let feat = scene.feat;
    let d = feat.dim;
    let mut samples = std::mem::take(&mut g.samples);
    let mut feats = std::mem::take(&mut g.feats);
    let mut out = std::mem::take(&mut g.out);
    samples.clear();
    feats.clear();
    out.iter_mut().for_each(|v| *v = 0.0);
    let mut trans = 1.0f32;
    let (wt, mt) = (scene.weight_threshold, scene.min_transmittance);
    scene.for_samples(mode, ray, jitter, |_, alpha, dadx, c, w| {
        let wgt = trans * alpha;
        if wgt < wt {
            return true;
        }
        let start = feats.len();
        feats.resize(start + d, 0.0);
        feat.add_feature(c, w, 1.0, &mut feats[start..]);
        for (o, &f) in out.iter_mut().zip(&feats[start..]) {
            *o += wgt * f;
        }
        samples.push(FeatureSample {
            cell_base: c.base,
            frac: c.frac,
            alpha,
            trans,
            d_alpha_d_raw: dadx,
        });
        trans *= 1.0 - alpha;
        trans > mt
    });
    let mut err2 = 0.0;
    for k in 0..d {
        out[k] += trans * feat.background[k];
        let e = out[k] - target[k];
        err2 += e * e;
        g.err[k] = 2.0 * e * scale;
        g.background[k] += g.err[k] * trans;
    }
    // Backward, back to front; `behind` is the feature seen behind sample i per unit
    // transmittance (see `render::composite_backward`).
    g.behind.copy_from_slice(&feat.background);
    let off = feat.geom.corner_offsets();
    let stride = feat.stride();
    let train_density = mode != Opacity::Rgb;
    for (s, f) in samples.iter().zip(feats.chunks_exact(d)).rev() {
        let wgt = s.trans * s.alpha;
        let mut d_alpha = 0.0;
        for k in 0..d {
            d_alpha += g.err[k] * s.trans * (f[k] - g.behind[k]);
            g.behind[k] = s.alpha * f[k] + (1.0 - s.alpha) * g.behind[k];
        }
        let d_raw = if train_density {
            d_alpha * s.d_alpha_d_raw
        } else {
            0.0
        };
        let tw = trilinear_weights(s.frac);
        for n in 0..8 {
            let idx = s.cell_base + off[n];
            g.touched.insert(idx);
            let row = idx as usize * stride;
            g.params[row] += tw[n] * d_raw;
            let scale = tw[n] * wgt;
            for (gp, &e) in g.params[row + 1..row + 1 + d].iter_mut().zip(&g.err) {
                *gp += scale * e;
            }
        }
    }
    g.samples = samples;
    g.feats = feats;
    g.out = out;
    err2
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::central_difference;
    use clipgrasp_core::Aabb;

    fn lcg(s: &mut u64) -> f32 {
        *s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*s >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
    }

    /// Unit box, voxel 0.5, raw densities constant: every sample of a ray along x has the
    /// same alpha, so the rendered feature is `(1 - T) f + T b` with `T = (1 - alpha)^n`.
    #[test]
    fn each_opacity_mode_against_hand_computed_values() {
        let geom = GridGeom::with_voxel(Aabb::new(Vec3::ZERO, Vec3::ONE), 0.5);
        let mut rgb = RadianceField::new(geom, 0, 0.0, 0.5);
        // softplus(raw1) = 1.2  =>  sigma1 = 1.2 / 0.5 = 2.4 per unit.
        rgb.density
            .iter_mut()
            .for_each(|v| *v = (1.2f32.exp() - 1.0).ln());
        let mut feat = FeatureField::new(geom, 2, 0.0, 0.5);
        // softplus(raw2) = 0.7  =>  sigma2 = 1.4 per unit, product sigma = 2.4 * 0.7 = 1.68.
        for row in feat.params.chunks_exact_mut(3) {
            row.copy_from_slice(&[(0.7f32.exp() - 1.0).ln(), 0.3, -0.6]);
        }
        feat.background = vec![1.0, 2.0];
        let full = Occupancy::full(&geom);
        let scene = FeatureScene {
            rgb: &rgb,
            rgb_occ: &full,
            rgb_step: 0.25,
            feat: &feat,
            feat_occ: &full,
            feat_step: 0.25,
            weight_threshold: 0.0,
            min_transmittance: 0.0,
        };
        // From x = -1 along +x at y = z = 0.5: inside for t in [1, 2]; jitter 0.5 puts the
        // samples at t = 1.125, 1.375, 1.625, 1.875.
        let ray = Ray {
            origin: Vec3::new(-1.0, 0.5, 0.5),
            dir: Vec3::X,
        };
        for (mode, sigma) in [
            (Opacity::Rgb, 2.4f32),
            (Opacity::Feature, 1.4),
            (Opacity::Product, 1.68),
        ] {
            let alpha = 1.0 - (-sigma * 0.25f32).exp();
            let t_end = (1.0 - alpha).powi(4);
            let mut out = [0.0f32; 2];
            let r = scene.render_ray(mode, &ray, 0.5, true, &mut out);
            let (op, depth) = (r.opacity, r.depth_sum);
            assert!((op - (1.0 - t_end)).abs() < 1e-5, "{mode}: opacity {op}");
            // Transmittance after k samples is (1 - alpha)^k: the median is the first k with
            // (1 - alpha)^k <= 0.5.
            let k = (1..=4).find(|&k| (1.0 - alpha).powi(k) <= 0.5);
            assert_eq!(
                r.median_t,
                k.map(|k| 1.125 + 0.25 * (k - 1) as f32),
                "{mode}"
            );
            let want = [
                (1.0 - t_end) * 0.3 + t_end * 1.0,
                (1.0 - t_end) * -0.6 + t_end * 2.0,
            ];
            for k in 0..2 {
                assert!(
                    (out[k] - want[k]).abs() < 1e-5,
                    "{mode}: {out:?} vs {want:?}"
                );
            }
            let w_depth: f32 = [1.125f32, 1.375, 1.625, 1.875]
                .iter()
                .enumerate()
                .map(|(i, t)| (1.0 - alpha).powi(i as i32) * alpha * t)
                .sum();
            assert!((depth - w_depth).abs() < 1e-5, "{mode}: depth {depth}");
            scene.render_ray(mode, &ray, 0.5, false, &mut out);
            assert!((out[0] - (1.0 - t_end) * 0.3).abs() < 1e-5);
        }
    }

    #[test]
    fn fused_backward_matches_finite_differences() {
        let geom = GridGeom::with_voxel(Aabb::cube(1.0), 0.25);
        let mut s = 99u64;
        let mut rgb = RadianceField::new(geom, 0, -1.0, 0.25);
        rgb.density.iter_mut().for_each(|v| *v = 2.0 * lcg(&mut s));
        let mut feat = FeatureField::new(geom, 5, -1.5, 0.25);
        feat.params.iter_mut().for_each(|v| *v = lcg(&mut s));
        feat.background.iter_mut().for_each(|v| *v = lcg(&mut s));
        let full = Occupancy::full(&geom);
        let ray = Ray {
            origin: Vec3::new(-2.0, 0.13, -0.21),
            dir: Vec3::new(1.0, 0.2, 0.35).normalize(),
        };
        let target = [0.3, -0.2, 0.5, 0.0, 0.1];
        for mode in [Opacity::Feature, Opacity::Product] {
            let scene = FeatureScene {
                rgb: &rgb,
                rgb_occ: &full,
                rgb_step: 0.1,
                feat: &feat,
                feat_occ: &full,
                feat_step: 0.1,
                weight_threshold: 0.0,
                min_transmittance: 0.0,
            };
            let mut g = FeatureGrads::new(&feat);
            let e = train_ray(&scene, mode, &ray, 0.3, &target, 1.0, &mut g);
            assert!(e > 0.0 && !g.touched.is_empty());
            let loss = |f: &FeatureField| {
                let sc = FeatureScene { feat: f, ..scene };
                let mut out = [0.0f32; 5];
                sc.render_ray(mode, &ray, 0.3, true, &mut out);
                out.iter()
                    .zip(&target)
                    .map(|(a, b)| ((a - b) as f64).powi(2))
                    .sum::<f64>()
            };
            let h = 1e-2f32;
            let mut f2 = feat.clone();
            let mut checked = 0;
            for &idx in g.touched.iter().step_by(3) {
                for c in [0usize, 1, 5] {
                    let j = idx as usize * 6 + c;
                    let fd = central_difference(&mut f2, |f| &mut f.params[j], h, loss);
                    let an = g.params[j] as f64;
                    assert!(
                        (fd - an).abs() < 2e-3 + 2e-2 * an.abs(),
                        "{mode} param {j}: fd {fd} vs {an}"
                    );
                    checked += 1;
                }
            }
            assert!(checked > 10);
            for k in 0..5 {
                let fd = central_difference(&mut f2, |f| &mut f.background[k], h, loss);
                assert!((fd - g.background[k] as f64).abs() < 2e-3 + 2e-2 * fd.abs());
            }
        }
    }

    #[test]
    fn opacity_names_round_trip() {
        for m in Opacity::ALL {
            assert_eq!(m.name().parse::<Opacity>().ok(), Some(m));
        }
        assert!("sum".parse::<Opacity>().is_err());
    }
}
