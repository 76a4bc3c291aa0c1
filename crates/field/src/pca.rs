//! Per-scene compression of CLIP features by principal component analysis: the feature field
//! stores `D` coordinates `c = B^T (x - mean)` instead of the 512-dim CLIP vector `x`, and
//! decodes `x' = mean + B c`. Because every score of a query is linear in `x'` (up to its
//! norm), a text embedding is projected into the compressed space once per query
//! ([`Pca::project_query`]) and never decoded per point.
//!
//! The basis is the top-`D` eigenvectors of the covariance of a sample of the scene's
//! feature vectors (nalgebra's symmetric eigendecomposition of the `dim x dim` covariance).

use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

use crate::error::FieldError;

/// A PCA basis: `mean` (`dim`), `basis` row-major `[component][dim]` (orthonormal rows), and
/// a global `scale`: coordinates are `c = B (x - mean) / scale`, so that they have unit mean
/// variance whatever the encoder (a real CLIP spreads a scene's features much more than a
/// tiny test model), and learning rates mean the same for every model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pca {
    pub dim: usize,
    pub components: usize,
    pub mean: Vec<f32>,
    pub basis: Vec<f32>,
    /// Root mean variance of the kept components.
    pub scale: f32,
    /// Eigenvalue (variance) of every kept component, largest first.
    pub variance: Vec<f32>,
    /// Fraction of the total variance the kept components explain.
    pub explained: f32,
}

/// A query direction in the compressed space: `cos(x', t) = (offset + dot(dir, c)) / |x'|`
/// with `|x'|^2 = mean_sq + 2 dot(mean_b, c) + scale^2 |c|^2` (see [`NormTerms`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectedQuery {
    /// `B t` (`components` values).
    pub dir: Vec<f32>,
    /// `t . mean`.
    pub offset: f32,
}

impl Pca {
    /// Fits `components` components to the rows of `samples` (`n x dim`, row-major).
    pub fn fit(samples: &[f32], dim: usize, components: usize) -> Result<Self, FieldError> {
        if dim == 0 || components == 0 || components > dim {
            return Err(FieldError::PcaComponents { dim, components });
        }
        if !samples.len().is_multiple_of(dim) {
            return Err(FieldError::PcaDim {
                got: samples.len() % dim,
                want: dim,
            });
        }
        let n = samples.len() / dim;
        if n < 2 {
            return Err(FieldError::PcaTooFew(n));
        }
        if samples.iter().any(|v| !v.is_finite()) {
            return Err(FieldError::PcaNonFinite);
        }
        let mut mean = vec![0.0f64; dim];
        for row in samples.chunks_exact(dim) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let centred = DMatrix::<f32>::from_fn(n, dim, |r, c| samples[r * dim + c] - mean[c] as f32);
        let cov = (centred.tr_mul(&centred) / (n as f32 - 1.0)).map(|v| v as f64);
        let eig = SymmetricEigen::new(cov);
        let total: f64 = eig.eigenvalues.iter().map(|v| v.max(0.0)).sum();
        let mut order: Vec<usize> = (0..dim).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut basis = Vec::with_capacity(components * dim);
        let mut variance = Vec::with_capacity(components);
        for &k in order.iter().take(components) {
            let col = eig.eigenvectors.column(k);
            // Deterministic sign: the largest-magnitude entry is positive.
            let (mut big, mut sign) = (0.0f64, 1.0f64);
            for &v in col.iter() {
                if v.abs() > big {
                    big = v.abs();
                    sign = v.signum();
                }
            }
            basis.extend(col.iter().map(|&v| (v * sign) as f32));
            variance.push(eig.eigenvalues[k].max(0.0) as f32);
        }
        let kept: f64 = variance.iter().map(|&v| v as f64).sum();
        let scale = ((kept / components as f64).sqrt() as f32).max(1e-12);
        Ok(Self {
            dim,
            components,
            mean: mean.iter().map(|&m| m as f32).collect(),
            basis,
            scale,
            variance,
            explained: if total > 0.0 {
                (kept / total) as f32
            } else {
                1.0
            },
        })
    }

    fn row(&self, k: usize) -> &[f32] {
        &self.basis[k * self.dim..(k + 1) * self.dim]
    }

    /// Coordinates of one feature vector.
    pub fn encode_into(&self, x: &[f32], out: &mut [f32]) {
        let inv = 1.0 / self.scale;
        for (k, o) in out.iter_mut().enumerate().take(self.components) {
            *o = inv
                * self
                    .row(k)
                    .iter()
                    .zip(x.iter().zip(&self.mean))
                    .map(|(b, (x, m))| b * (x - m))
                    .sum::<f32>();
        }
    }

    /// Decoded feature vector of coordinates `c`.
    pub fn decode(&self, c: &[f32]) -> Vec<f32> {
        let mut x = self.mean.clone();
        for (k, &ck) in c.iter().enumerate().take(self.components) {
            for (xi, b) in x.iter_mut().zip(self.row(k)) {
                *xi += self.scale * ck * b;
            }
        }
        x
    }

    /// The terms of the decoded norm `|x'|^2` as a function of the coordinates.
    pub fn norm_terms(&self) -> NormTerms {
        NormTerms {
            mean_sq: self.mean.iter().map(|m| m * m).sum(),
            mean_b: (0..self.components)
                .map(|k| {
                    self.scale
                        * self
                            .row(k)
                            .iter()
                            .zip(&self.mean)
                            .map(|(b, m)| b * m)
                            .sum::<f32>()
                })
                .collect(),
            scale_sq: self.scale * self.scale,
        }
    }

    /// Projects a text embedding `t` (`dim` values) into the compressed space.
    pub fn project_query(&self, t: &[f32]) -> Result<ProjectedQuery, FieldError> {
        if t.len() != self.dim {
            return Err(FieldError::PcaDim {
                got: t.len(),
                want: self.dim,
            });
        }
        Ok(ProjectedQuery {
            dir: (0..self.components)
                .map(|k| self.scale * self.row(k).iter().zip(t).map(|(b, x)| b * x).sum::<f32>())
                .collect(),
            offset: t.iter().zip(&self.mean).map(|(a, b)| a * b).sum(),
        })
    }
}

/// `|x'|^2 = mean_sq + 2 dot(mean_b, c) + scale_sq |c|^2` for coordinates `c`.
#[derive(Clone, Debug, PartialEq)]
pub struct NormTerms {
    pub mean_sq: f32,
    pub mean_b: Vec<f32>,
    pub scale_sq: f32,
}

impl NormTerms {
    /// The decoded norm of coordinates `c`.
    #[inline]
    pub fn norm(&self, c: &[f32]) -> f32 {
        let mut cross = 0.0;
        let mut sq = 0.0;
        for (m, &x) in self.mean_b.iter().zip(c) {
            cross += m * x;
            sq += x * x;
        }
        (self.mean_sq + 2.0 * cross + self.scale_sq * sq)
            .max(0.0)
            .sqrt()
    }
}

impl ProjectedQuery {
    /// Cosine between the query and the decoded vector of coordinates `c`.
    #[inline]
    pub fn cosine(&self, c: &[f32], terms: &NormTerms) -> f32 {
        let dot = self.offset + self.dir.iter().zip(c).map(|(a, b)| a * b).sum::<f32>();
        dot / terms.norm(c).max(1e-12)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
    }

    /// Points on a 3-dim affine subspace of R^8: 3 components reconstruct them exactly, and the
    /// cosine computed in the compressed space equals the one of the decoded vector.
    #[test]
    fn round_trip_on_a_low_rank_set_and_projected_cosine() {
        let dim = 8;
        let mut s = 7u64;
        let dirs: Vec<Vec<f32>> = (0..3)
            .map(|_| (0..dim).map(|_| lcg(&mut s)).collect())
            .collect();
        let offset: Vec<f32> = (0..dim).map(|_| 2.0 + lcg(&mut s)).collect();
        let mut samples = Vec::new();
        for _ in 0..200 {
            let a: Vec<f32> = (0..3).map(|_| lcg(&mut s)).collect();
            for d in 0..dim {
                samples.push(offset[d] + (0..3).map(|k| a[k] * dirs[k][d]).sum::<f32>());
            }
        }
        let pca = Pca::fit(&samples, dim, 3).expect("fit");
        assert!(pca.explained > 0.9999, "{}", pca.explained);
        // Orthonormal rows.
        for a in 0..3 {
            for b in 0..3 {
                let d: f32 = pca.row(a).iter().zip(pca.row(b)).map(|(x, y)| x * y).sum();
                assert!((d - if a == b { 1.0 } else { 0.0 }).abs() < 1e-4);
            }
        }
        let t: Vec<f32> = (0..dim).map(|_| lcg(&mut s)).collect();
        let q = pca.project_query(&t).expect("project");
        let terms = pca.norm_terms();
        let mut c = [0.0f32; 3];
        for row in samples.chunks_exact(dim).take(20) {
            pca.encode_into(row, &mut c);
            let back = pca.decode(&c);
            for (a, b) in back.iter().zip(row) {
                assert!((a - b).abs() < 1e-3, "{a} vs {b}");
            }
            let want: f32 = back.iter().zip(&t).map(|(a, b)| a * b).sum::<f32>()
                / back.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((q.cosine(&c, &terms) - want).abs() < 1e-4);
        }
    }

    #[test]
    fn hand_computed_two_dim_case_and_errors() {
        // Points on the line y = x through (1, 1): the first component is (1, 1)/sqrt 2.
        let samples = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0];
        let pca = Pca::fit(&samples, 2, 1).expect("fit");
        assert_eq!(pca.mean, vec![1.0, 1.0]);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!((pca.basis[0] - h).abs() < 1e-5 && (pca.basis[1] - h).abs() < 1e-5);
        assert!((pca.variance[0] - 2.0).abs() < 1e-4); // (2 + 0 + 2) / (3 - 1)
                                                       // scale = sqrt(variance / 1) = sqrt 2, so c = (sqrt 2) / (sqrt 2) = 1 at (2, 2).
        assert!((pca.scale - 2.0f32.sqrt()).abs() < 1e-4);
        let mut c = [0.0];
        pca.encode_into(&[2.0, 2.0], &mut c);
        assert!((c[0] - 1.0).abs() < 1e-5);
        assert!(matches!(
            Pca::fit(&samples, 2, 3),
            Err(FieldError::PcaComponents { .. })
        ));
        assert!(matches!(
            Pca::fit(&[1.0, 2.0], 2, 1),
            Err(FieldError::PcaTooFew(1))
        ));
        assert!(pca.project_query(&[1.0]).is_err());
    }
}
