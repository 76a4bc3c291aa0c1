//! The trained radiance field (σ1 of `clipgrasp-field`) as the planner's [`SceneGeometry`].
//!
//! - **Occupancy** ([`OccupancyMode`]): `visibility` (default) carves free space: a point is
//!   free when the transmittance of σ1 over the last `visibility_window` before it, along one
//!   of the six axis directions, is above `visibility_threshold`, so the never-seen insides of
//!   objects are solid. `density`: solid when the opacity of σ1 over one field voxel,
//!   `1 - exp(-σ1(p) · voxel)`, exceeds [`FieldGeometryConfig::alpha_threshold`]; σ1 is the
//!   field's own post-activation density (DVGO: raw density interpolated trilinearly, then
//!   `softplus(raw + shift) / ref_len`), and softplus is monotone, so the test is done on the
//!   interpolated raw value against one precomputed raw threshold. Both are precomputed on the
//!   field's grid points once; a query is 8 gathers and a trilinear blend.
//! - **Floaters**: 26-connected components of solid grid points smaller than
//!   [`FieldGeometryConfig::min_component_points`] are removed once, at construction (their raw
//!   density is set below the threshold); no cell then mixes a kept and a removed solid point.
//! - **Normals**: minus the normalised gradient of σ1, by central differences of the
//!   interpolated raw density (`∇σ1 = softplus'(raw + shift) / ref_len · ∇raw` has the same
//!   direction) with a step of [`FieldGeometryConfig::normal_step_voxels`] voxels.
//! - **Table**: the mode of the heights of the upward-facing σ1 surface points (the table top
//!   is by far the largest horizontal surface of a tabletop scene), refined by bisection to the
//!   iso-surface and taken as the median of the mode's support; or the calibration's
//!   `table_height` (see [`TableSource`]).
//!
//! Frames: the field lives in the run's `nerf` frame; every query point arrives in `world`
//! and is mapped by `nerf_from_world` (identity for generated scenes). Normals are rotated
//! back by `world_from_nerf` (a similarity keeps directions up to its rotation).
//! The gradient-of-density normal is the one of the paper's design (DESIGN.md "Grasp") and of
//! NeRF surface-normal estimation generally (Srinivasan et al., "NeRV", 2021, Sec. 4).

use clipgrasp_field::{softplus, GridGeom, RadianceField};
use glam::Vec3;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::GraspError;
use crate::frames::Similarity;
use crate::scene::{Plane, SceneGeometry};

/// Where the table plane comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum TableSource {
    /// The calibration's `table_height` when it has one, else the σ1 estimate.
    #[default]
    Auto,
    /// Always the σ1 estimate.
    Field,
    /// Only the calibration's `table_height` (no table when it has none).
    Calibration,
    /// No table plane (the σ1 occupancy still holds the table as a solid).
    None,
}

/// How solid space is told from free space.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OccupancyMode {
    /// Free where σ1 lets the outside see the point: the transmittance over the last
    /// `visibility_window` before it, along at least one of the six axis directions, is above
    /// `visibility_threshold` (orthographic space carving with the field's own opacity).
    /// Insides of objects, which a radiance field never learns, are solid; thin haze in front
    /// of surfaces is free.
    #[default]
    Visibility,
    /// Solid where σ1's opacity over one voxel exceeds `alpha_threshold` (then floaters are
    /// removed and, with `fill_interiors`, closed insides filled).
    Density,
}

/// Settings of [`FieldScene`].
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct FieldGeometryConfig {
    /// How solid space is found.
    pub occupancy: OccupancyMode,
    /// `visibility` mode: a point is solid when the largest transmittance from the outside
    /// reaching it is below this (0..1). 0.3 gave the most successful grasps on generated
    /// scenes (docs/BENCHMARKS.md, "Grasps from ground-truth groundings"); 0.5 is the rendered-depth convention.
    pub visibility_threshold: f32,
    /// `visibility` mode: the transmittance is taken over this length (world units, metres)
    /// before the point, not from the grid's border, so that far-away density (other objects,
    /// floaters or background haze at the grid's walls) does not hide free space. It must be
    /// longer than the half thickness of the thickest object.
    pub visibility_window: f64,
    /// `density` mode: a point is solid when σ1's opacity over one field voxel exceeds this
    /// (0..1).
    pub alpha_threshold: f32,
    /// Solid components (26-connected grid points) smaller than this are dropped as floaters.
    pub min_component_points: usize,
    /// `density` mode: fill the insides of closed surfaces: a radiance field only learns the surface of an
    /// object, its inside (never seen) keeps whatever density, often none. Free space is taken
    /// to be what the outside reaches (a flood fill from the grid's border that cannot pass
    /// gaps narrower than `2 * fill_closing_voxels + 1` voxels); everything else is solid.
    pub fill_interiors: bool,
    /// Gap size the outside flood cannot pass, as a radius in voxels (see `fill_interiors`).
    pub fill_closing_voxels: usize,
    /// Central-difference step of the normals, in field voxels.
    pub normal_step_voxels: f32,
    /// Where the table plane comes from.
    pub table: TableSource,
    /// Histogram bin of the table estimate, in field voxels.
    pub table_bin_voxels: f32,
    /// The table mode must hold at least this fraction of all upward-facing surface points.
    pub table_min_fraction: f64,
}

impl Default for FieldGeometryConfig {
    fn default() -> Self {
        Self {
            occupancy: OccupancyMode::Visibility,
            visibility_threshold: 0.3,
            visibility_window: 0.1,
            alpha_threshold: 0.5,
            min_component_points: 64,
            fill_interiors: true,
            fill_closing_voxels: 1,
            normal_step_voxels: 1.0,
            table: TableSource::Auto,
            table_bin_voxels: 1.0,
            table_min_fraction: 0.2,
        }
    }
}

/// How the table plane was found.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableEstimate {
    /// Table top height (world z).
    pub z: f64,
    /// Upward-facing surface points in the mode's bins.
    pub support: usize,
    /// Their fraction of all upward-facing surface points.
    pub fraction: f64,
}

/// What construction found (for logs and `grasp.json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FieldSceneStats {
    /// Grid points of the field.
    pub grid_points: usize,
    /// Field voxel size in world units (metres).
    pub voxel_world: f64,
    /// Occupancy mode used.
    pub occupancy: OccupancyMode,
    /// Raw-density threshold equivalent to `alpha_threshold` (density mode).
    pub raw_threshold: f32,
    /// Solid grid points kept.
    pub solid_points: usize,
    /// Floater components removed.
    pub removed_components: usize,
    /// Solid grid points removed with them.
    pub removed_points: usize,
    /// Grid points inside closed surfaces made solid (`fill_interiors`).
    pub filled_points: usize,
    /// σ1 table estimate (computed whatever the source).
    pub table_field: Option<TableEstimate>,
    /// Table height used (world z), if any.
    pub table_z: Option<f64>,
    /// Where it came from: "calibration", "field" or "none".
    pub table_source: String,
    /// Construction time (ms).
    pub build_ms: f64,
}

/// σ1 of a trained radiance field as a [`SceneGeometry`] in the world frame.
pub struct FieldScene {
    geom: GridGeom,
    /// σ1's raw density per grid point (normals).
    raw: Vec<f32>,
    /// What the outside of the grid reads as in `raw`.
    raw_empty: f32,
    /// Occupancy value per grid point: solid where its interpolation exceeds `occ_threshold`
    /// (the cleaned raw density, or `1 - visibility`).
    occ: Vec<f32>,
    occ_threshold: f32,
    /// What the outside of the grid reads as in `occ` (free).
    occ_empty: f32,
    world_from_nerf: Similarity,
    nerf_from_world: Similarity,
    identity: bool,
    normal_h: f32,
    table: Option<Plane>,
    stats: FieldSceneStats,
}

#[inline]
fn softplus_inv(s: f64) -> f64 {
    // ln(e^s - 1), stable for large s.
    s + (-(-s).exp()).ln_1p()
}

impl FieldScene {
    /// Build from a field whose coordinates are mapped to the world by `world_from_nerf`;
    /// `calibrated_table_z` is the calibration's `table_height`, if it has one.
    pub fn new(
        field: &RadianceField,
        world_from_nerf: Similarity,
        calibrated_table_z: Option<f64>,
        cfg: &FieldGeometryConfig,
    ) -> Result<Self, GraspError> {
        let t0 = std::time::Instant::now();
        let a = cfg.alpha_threshold;
        if !(a > 0.0 && a < 1.0) {
            return Err(GraspError::BadThreshold(a));
        }
        let vt = cfg.visibility_threshold;
        if !(vt > 0.0 && vt < 1.0) {
            return Err(GraspError::BadThreshold(vt));
        }
        let h = cfg.normal_step_voxels;
        if !(h.is_finite() && h > 0.0) {
            return Err(GraspError::BadNormalStep(h));
        }
        let geom = field.geom;
        if geom.res.iter().any(|&r| r < 2)
            || !(geom.voxel.is_finite() && geom.voxel > 0.0)
            || field.density.len() != geom.len()
        {
            return Err(GraspError::BadGrid {
                res: geom.res,
                voxel: geom.voxel,
            });
        }
        // alpha(raw) = 1 - exp(-softplus(raw + shift) * voxel / ref_len) > a
        //   <=> raw > softplus^-1(-ln(1 - a) * ref_len / voxel) - shift.
        let s = -(1.0 - a as f64).ln() * field.ref_len as f64 / geom.voxel as f64;
        let raw_threshold = (softplus_inv(s) - field.density_shift as f64) as f32;
        let raw_min = field
            .density
            .iter()
            .copied()
            .fold(f32::INFINITY, f32::min)
            .min(raw_threshold);
        let raw_empty = raw_min.min(raw_threshold - 10.0);
        let (mut occ, occ_threshold, occ_empty) = match cfg.occupancy {
            OccupancyMode::Density => (field.density.clone(), raw_threshold, raw_empty),
            OccupancyMode::Visibility => (
                visibility(field, {
                    let len = cfg.visibility_window / world_from_nerf.scale;
                    (len / geom.voxel as f64).ceil().max(1.0) as usize
                })
                .into_par_iter()
                .map(|v| 1.0 - v)
                .collect::<Vec<f32>>(),
                1.0 - vt,
                -1.0,
            ),
        };
        let (removed_components, removed_points, solid_points) =
            remove_small_components(&geom, &mut occ, occ_threshold, occ_empty, cfg);
        let filled_points = if cfg.fill_interiors && cfg.occupancy == OccupancyMode::Density {
            fill_interiors(
                &geom,
                &mut occ,
                occ_threshold,
                occ_threshold + 10.0,
                cfg.fill_closing_voxels,
            )
        } else {
            0
        };
        let mut scene = Self {
            geom,
            raw: field.density.clone(),
            raw_empty,
            occ,
            occ_threshold,
            occ_empty,
            nerf_from_world: world_from_nerf.inverse(),
            identity: world_from_nerf == Similarity::identity(),
            world_from_nerf,
            normal_h: h * geom.voxel,
            table: None,
            stats: FieldSceneStats {
                grid_points: geom.len(),
                voxel_world: geom.voxel as f64 * world_from_nerf.scale,
                occupancy: cfg.occupancy,
                raw_threshold,
                solid_points,
                removed_components,
                removed_points,
                filled_points,
                ..FieldSceneStats::default()
            },
        };
        let est = scene.estimate_table(cfg);
        scene.stats.table_field = est;
        let (z, source) = match (cfg.table, calibrated_table_z) {
            (TableSource::None, _) => (None, "none"),
            (TableSource::Calibration, None) => return Err(GraspError::NoCalibratedTable),
            (TableSource::Calibration | TableSource::Auto, Some(z)) => (Some(z), "calibration"),
            (TableSource::Auto | TableSource::Field, _) => match est {
                Some(e) => (Some(e.z), "field"),
                None => (None, "none"),
            },
        };
        scene.table = z.map(Plane::table);
        scene.stats.table_z = z;
        scene.stats.table_source = source.to_string();
        scene.stats.build_ms = t0.elapsed().as_secs_f64() * 1e3;
        Ok(scene)
    }

    /// What construction found.
    pub fn stats(&self) -> &FieldSceneStats {
        &self.stats
    }

    /// The field's grid (nerf frame).
    pub fn geom(&self) -> &GridGeom {
        &self.geom
    }

    #[inline(always)]
    fn to_nerf(&self, p: &Point3<f64>) -> Vec3 {
        let q = if self.identity {
            *p
        } else {
            self.nerf_from_world.point(p)
        };
        Vec3::new(q.x as f32, q.y as f32, q.z as f32)
    }

    /// Trilinear interpolation of a grid-point array at a nerf-frame point (`empty` outside).
    #[inline(always)]
    fn interp(&self, values: &[f32], empty: f32, p: Vec3) -> f32 {
        let Some(c) = self.geom.locate(p) else {
            return empty;
        };
        let w = clipgrasp_field::trilinear_weights(c.frac);
        let off = self.geom.corner_offsets();
        let b = c.base as usize;
        let mut v = 0.0;
        for n in 0..8 {
            v += w[n] * values[b + off[n] as usize];
        }
        v
    }

    /// Interpolated raw σ1 density at a nerf-frame point.
    #[inline(always)]
    fn raw_at(&self, p: Vec3) -> f32 {
        self.interp(&self.raw, self.raw_empty, p)
    }

    /// Whether a nerf-frame point is solid.
    #[inline(always)]
    fn solid_nerf(&self, p: Vec3) -> bool {
        self.interp(&self.occ, self.occ_empty, p) > self.occ_threshold
    }

    /// Gradient of the interpolated raw density (nerf frame) by central differences.
    fn gradient_nerf(&self, p: Vec3) -> Vec3 {
        let h = self.normal_h;
        let d = |e: Vec3| self.raw_at(p + e * h) - self.raw_at(p - e * h);
        Vec3::new(d(Vec3::X), d(Vec3::Y), d(Vec3::Z)) / (2.0 * h)
    }

    /// Table estimate from the upward-facing σ1 surface points.
    fn estimate_table(&self, cfg: &FieldGeometryConfig) -> Option<TableEstimate> {
        let g = &self.geom;
        let up_n = self.nerf_from_world.direction(&Vector3::z());
        let up = Vec3::new(up_n.x as f32, up_n.y as f32, up_n.z as f32) * g.voxel;
        // Upward-facing surface points: solid grid point, free one voxel above (world up).
        let surface: Vec<Vec3> = (0..g.res[0])
            .into_par_iter()
            .flat_map_iter(|i| {
                let mut out = Vec::new();
                for j in 0..g.res[1] {
                    for k in 0..g.res[2] {
                        if self.occ[g.index(i, j, k)] > self.occ_threshold {
                            let p = g.point(i, j, k);
                            if !self.solid_nerf(p + up) {
                                out.push(p);
                            }
                        }
                    }
                }
                out
            })
            .collect();
        if surface.is_empty() {
            return None;
        }
        let world_z = |p: Vec3| {
            self.world_from_nerf
                .point(&Point3::new(p.x as f64, p.y as f64, p.z as f64))
                .z
        };
        let bin = (cfg.table_bin_voxels.max(0.1) * g.voxel) as f64 * self.world_from_nerf.scale;
        let zs: Vec<f64> = surface.iter().map(|&p| world_z(p)).collect();
        let zmin = zs.iter().copied().fold(f64::INFINITY, f64::min);
        let nbins = zs
            .iter()
            .map(|z| ((z - zmin) / bin) as usize + 1)
            .max()
            .unwrap_or(1);
        let mut hist = vec![0usize; nbins + 2];
        for z in &zs {
            hist[((z - zmin) / bin) as usize] += 1;
        }
        // Mode over a window of 3 bins (a plane between two bins splits its points).
        let (mode, support) = (0..nbins)
            .map(|b| {
                let s = hist[b] + hist[b + 1] + if b > 0 { hist[b - 1] } else { 0 };
                (b, s)
            })
            .max_by_key(|&(_, s)| s)?;
        let fraction = support as f64 / zs.len() as f64;
        if fraction < cfg.table_min_fraction {
            return None;
        }
        let lo = zmin + (mode as f64 - 1.0) * bin;
        let hi = zmin + (mode as f64 + 2.0) * bin;
        // Refine each supporting point to the iso-surface along up by bisection.
        let mut refined: Vec<f64> = surface
            .par_iter()
            .zip(zs.par_iter())
            .filter(|(_, &z)| z >= lo && z < hi)
            .map(|(&p, _)| {
                let (mut a, mut b) = (0.0f32, 1.0f32);
                for _ in 0..12 {
                    let m = 0.5 * (a + b);
                    if self.solid_nerf(p + up * m) {
                        a = m;
                    } else {
                        b = m;
                    }
                }
                world_z(p + up * (0.5 * (a + b)))
            })
            .collect();
        refined.sort_by(f64::total_cmp);
        let z = refined[refined.len() / 2];
        Some(TableEstimate {
            z,
            support,
            fraction,
        })
    }
}

/// Largest transmittance reaching each grid point along the six axis directions over the last
/// `window` grid steps before it (the whole way from the grid's border when `window` covers
/// the grid): `T = exp(-∫ σ1 ds)`, trapezoid rule between grid points.
fn visibility(field: &RadianceField, window: usize) -> Vec<f32> {
    let g = &field.geom;
    let [r0, r1, r2] = g.res;
    let plane = r1 * r2;
    let sigma: Vec<f32> = field
        .density
        .par_iter()
        .map(|&r| softplus(r + field.density_shift) / field.ref_len)
        .collect();
    let half_step = 0.5 * g.voxel;
    let w = window.max(1);
    let mut vis = vec![0.0f32; sigma.len()];
    // Along k (axis 2) and j (axis 1), inside each i-plane; `prefix` is the optical depth
    // from the line's start (per-plane scratch, reused across its lines).
    vis.par_chunks_mut(plane)
        .zip(sigma.par_chunks(plane))
        .for_each(|(v, s)| {
            let mut prefix: Vec<f32> = Vec::with_capacity(r1.max(r2));
            let mut sweep = |n: usize, idx: &dyn Fn(usize) -> usize| {
                prefix.clear();
                let mut tau = 0.0f32;
                for t in 0..n {
                    if t > 0 {
                        tau += (s[idx(t - 1)] + s[idx(t)]) * half_step;
                    }
                    prefix.push(tau);
                }
                for t in 0..n {
                    let o = prefix[t] - prefix[t.saturating_sub(w)];
                    let i = idx(t);
                    v[i] = v[i].max((-o).exp());
                }
            };
            for j in 0..r1 {
                sweep(r2, &|k| j * r2 + k);
                sweep(r2, &|k| j * r2 + (r2 - 1 - k));
            }
            for k in 0..r2 {
                sweep(r1, &|j| j * r2 + k);
                sweep(r1, &|j| (r1 - 1 - j) * r2 + k);
            }
        });
    // Along i (axis 0): plane by plane, in parallel over the plane.
    let mut prefix = vec![0.0f32; sigma.len()];
    for reverse in [false, true] {
        let at = |n: usize| if reverse { r0 - 1 - n } else { n };
        for n in 0..r0 {
            let (i, cur) = (at(n), at(n) * plane);
            if n == 0 {
                prefix[cur..cur + plane].iter_mut().for_each(|t| *t = 0.0);
            } else {
                let prev = at(n - 1) * plane;
                let (lo, hi) = prefix.split_at_mut(cur.max(prev));
                let (dst, src) = if cur > prev {
                    (&mut hi[..plane], &lo[prev..prev + plane])
                } else {
                    (&mut lo[cur..cur + plane], &hi[..plane])
                };
                dst.par_iter_mut()
                    .zip(src.par_iter())
                    .zip(
                        sigma[prev..prev + plane]
                            .par_iter()
                            .zip(&sigma[cur..cur + plane]),
                    )
                    .for_each(|((d, p), (a, b))| *d = p + (a + b) * half_step);
            }
            let back = at(n.saturating_sub(w)) * plane;
            let (pc, pb) = (&prefix[cur..cur + plane], &prefix[back..back + plane]);
            vis[i * plane..(i + 1) * plane]
                .par_iter_mut()
                .zip(pc.par_iter().zip(pb))
                .for_each(|(v, (c, b))| *v = v.max((-(c - b)).exp()));
        }
    }
    vis
}

/// Drops 26-connected solid components smaller than `cfg.min_component_points`; returns
/// (components removed, points removed, solid points kept).
fn remove_small_components(
    g: &GridGeom,
    raw: &mut [f32],
    thr: f32,
    empty: f32,
    cfg: &FieldGeometryConfig,
) -> (usize, usize, usize) {
    let n = raw.len();
    let mut seen = vec![false; n];
    let mut stack = Vec::new();
    let mut comp = Vec::new();
    let (mut removed_c, mut removed_p, mut kept) = (0, 0, 0);
    for seed in 0..n {
        if seen[seed] || raw[seed] <= thr {
            continue;
        }
        seen[seed] = true;
        stack.push(seed);
        comp.clear();
        while let Some(i) = stack.pop() {
            comp.push(i);
            let c = g.unflatten(i);
            for dx in -1i64..=1 {
                for dy in -1i64..=1 {
                    for dz in -1i64..=1 {
                        let q = [c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz];
                        if (0..3).any(|a| q[a] < 0 || q[a] >= g.res[a] as i64) {
                            continue;
                        }
                        let j = g.index(q[0] as usize, q[1] as usize, q[2] as usize);
                        if !seen[j] && raw[j] > thr {
                            seen[j] = true;
                            stack.push(j);
                        }
                    }
                }
            }
        }
        if comp.len() < cfg.min_component_points {
            removed_c += 1;
            removed_p += comp.len();
            for &i in &comp {
                raw[i] = empty;
            }
        } else {
            kept += comp.len();
        }
    }
    (removed_c, removed_p, kept)
}

/// Chebyshev dilation of a 0/1 grid by `r` points (separable running max along each axis).
fn dilate(g: &GridGeom, m: &[u8], r: usize) -> Vec<u8> {
    if r == 0 {
        return m.to_vec();
    }
    let mut cur = m.to_vec();
    let stride = [g.res[1] * g.res[2], g.res[2], 1];
    for axis in 0..3 {
        let mut next = vec![0u8; cur.len()];
        let n = g.res[axis];
        next.par_chunks_mut(g.res[1] * g.res[2])
            .enumerate()
            .for_each(|(i, plane)| {
                for j in 0..g.res[1] {
                    for k in 0..g.res[2] {
                        let c = [i, j, k];
                        let lo = c[axis].saturating_sub(r);
                        let hi = (c[axis] + r).min(n - 1);
                        let base = g.index(i, j, k) - c[axis] * stride[axis];
                        let hit = (lo..=hi).any(|t| cur[base + t * stride[axis]] != 0);
                        plane[j * g.res[2] + k] = hit as u8;
                    }
                }
            });
        cur = next;
    }
    cur
}

/// Makes solid every grid point the outside cannot reach (see
/// [`FieldGeometryConfig::fill_interiors`]); returns how many points changed. Nothing changes
/// when the outside is empty (no free border point).
fn fill_interiors(g: &GridGeom, raw: &mut [f32], thr: f32, fill: f32, r: usize) -> usize {
    let solid: Vec<u8> = raw.par_iter().map(|&v| (v > thr) as u8).collect();
    let closed = dilate(g, &solid, r);
    // Flood the free points of the dilated solid from the border (6-connected).
    let mut outside = vec![0u8; raw.len()];
    let mut stack = Vec::new();
    for i in 0..g.res[0] {
        for j in 0..g.res[1] {
            for k in 0..g.res[2] {
                let border = i == 0
                    || j == 0
                    || k == 0
                    || i + 1 == g.res[0]
                    || j + 1 == g.res[1]
                    || k + 1 == g.res[2];
                let idx = g.index(i, j, k);
                if border && closed[idx] == 0 {
                    outside[idx] = 1;
                    stack.push(idx);
                }
            }
        }
    }
    if stack.is_empty() {
        return 0;
    }
    while let Some(idx) = stack.pop() {
        let c = g.unflatten(idx);
        for (a, d) in [(0, -1i64), (0, 1), (1, -1), (1, 1), (2, -1), (2, 1)] {
            let q = c[a] as i64 + d;
            if q < 0 || q >= g.res[a] as i64 {
                continue;
            }
            let mut cc = c;
            cc[a] = q as usize;
            let j = g.index(cc[0], cc[1], cc[2]);
            if outside[j] == 0 && closed[j] == 0 {
                outside[j] = 1;
                stack.push(j);
            }
        }
    }
    // Free space = the outside grown back by r (undoes the dilation at open surfaces).
    let free = dilate(g, &outside, r);
    let mut filled = 0;
    for ((v, &f), &s) in raw.iter_mut().zip(&free).zip(&solid) {
        if f == 0 && s == 0 {
            *v = fill;
            filled += 1;
        }
    }
    filled
}

impl SceneGeometry for FieldScene {
    fn occupied(&self, p: &Point3<f64>) -> bool {
        self.solid_nerf(self.to_nerf(p))
    }

    fn surface_normal(&self, p: &Point3<f64>) -> Option<Vector3<f64>> {
        let g = self.gradient_nerf(self.to_nerf(p));
        let len = g.length();
        if !(len.is_finite() && len > 1e-6) {
            return None;
        }
        let n = -g / len;
        let n = Vector3::new(n.x as f64, n.y as f64, n.z as f64);
        Some(if self.identity {
            n
        } else {
            self.world_from_nerf.direction(&n)
        })
    }

    fn table(&self) -> Option<Plane> {
        self.table
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clipgrasp_core::Aabb;
    use nalgebra::UnitQuaternion;

    /// A field over [-0.1, 0.1]^2 x [-0.05, 0.15] with 2 mm voxels: a table slab (top at
    /// z = 0) and a box [-0.02, 0.03] x [-0.04, 0.01] x [0, 0.06] of high density, plus one
    /// isolated dense point (a floater).
    fn hand_built() -> RadianceField {
        let geom = GridGeom::with_voxel(
            Aabb::new(Vec3::new(-0.1, -0.1, -0.05), Vec3::new(0.1, 0.1, 0.15)),
            0.002,
        );
        let mut f = RadianceField::new(geom, 0, 0.0, 0.01);
        for i in 0..geom.res[0] {
            for j in 0..geom.res[1] {
                for k in 0..geom.res[2] {
                    let p = geom.point(i, j, k);
                    let e = 1e-5; // grid points on a face belong to the solid
                    let in_box = p.x >= -0.02 - e
                        && p.x <= 0.03 + e
                        && p.y >= -0.04 - e
                        && p.y <= 0.01 + e
                        && p.z <= 0.06 + e;
                    let in_table = p.z <= e && p.z >= -0.03 - e;
                    f.density[geom.index(i, j, k)] = if in_box || in_table { 20.0 } else { -20.0 };
                }
            }
        }
        let p = geom.index(10, 10, 60);
        f.density[p] = 20.0;
        f
    }

    fn pt(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    #[test]
    fn dense_box_occupancy_normals_and_table() {
        for mode in [OccupancyMode::Visibility, OccupancyMode::Density] {
            dense_box_in_mode(mode);
        }
    }

    fn dense_box_in_mode(mode: OccupancyMode) {
        let f = hand_built();
        let cfg = FieldGeometryConfig {
            occupancy: mode,
            table: TableSource::Field,
            ..FieldGeometryConfig::default()
        };
        let s = FieldScene::new(&f, Similarity::identity(), Some(0.5), &cfg).expect("scene");
        // Raw threshold: alpha over 2 mm of softplus(raw)/0.01 = 0.5 <=> softplus(raw) = ln 2 * 5.
        let want = softplus_inv(std::f64::consts::LN_2 * 5.0) as f32;
        assert!((s.stats().raw_threshold - want).abs() < 1e-5);
        assert!(s.occupied(&pt(0.0, -0.01, 0.03)));
        assert!(s.occupied(&pt(0.029, 0.009, 0.059)));
        assert!(!s.occupied(&pt(0.0, -0.01, 0.063)));
        assert!(!s.occupied(&pt(0.033, -0.01, 0.03)));
        assert!(!s.occupied(&pt(0.06, 0.06, 0.02)));
        assert!(s.occupied(&pt(0.06, 0.06, -0.01)), "the table is solid");
        assert!(!s.occupied(&pt(0.5, 0.0, 0.0)), "outside the grid");
        // The floater (one grid point) was removed.
        let fp = f.geom.point(10, 10, 60);
        assert!(!s.occupied(&pt(fp.x as f64, fp.y as f64, fp.z as f64)));
        assert_eq!(s.stats().removed_components, 1);
        assert_eq!(s.stats().removed_points, 1);
        // Normals on each face (points 1 mm outside the face) within 3 degrees.
        for (p, n) in [
            (pt(0.031, -0.015, 0.03), Vector3::x()),
            (pt(-0.021, -0.015, 0.03), -Vector3::x()),
            (pt(0.005, 0.011, 0.03), Vector3::y()),
            (pt(0.005, -0.041, 0.03), -Vector3::y()),
            (pt(0.005, -0.015, 0.061), Vector3::z()),
            (pt(0.07, 0.07, 0.001), Vector3::z()),
        ] {
            let got = s.surface_normal(&p).expect("normal");
            let ang = got.dot(&n).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(ang < 3.0, "{p}: {got} vs {n} ({ang:.1} deg)");
        }
        // Table: estimated from the field (the iso-surface between the grid points at z = 0
        // and z = 2 mm), not the calibration's 0.5.
        let t = s.table().expect("table");
        assert!(t.point.z.abs() < 0.0015, "table at {}", t.point.z);
        assert_eq!(s.stats().table_source, "field");
        let e = s.stats().table_field.expect("estimate");
        assert!(e.fraction > 0.5, "{e:?}");
        // Auto prefers the calibration.
        let auto = FieldScene::new(
            &f,
            Similarity::identity(),
            Some(0.25),
            &FieldGeometryConfig::default(),
        )
        .expect("scene");
        assert_eq!(auto.table().map(|t| t.point.z), Some(0.25));
        assert_eq!(auto.stats().table_source, "calibration");
    }

    /// Only the box's shell (two grid points thick) is dense, as in a trained radiance field
    /// whose inside was never seen: visibility carving and filling make the inside solid.
    #[test]
    fn hollow_shell_is_solid_inside() {
        let mut f = hand_built();
        let g = f.geom;
        for i in 0..g.res[0] {
            for j in 0..g.res[1] {
                for k in 0..g.res[2] {
                    let p = g.point(i, j, k);
                    let inner = p.x > -0.015 && p.x < 0.025 && p.y > -0.035 && p.y < 0.005;
                    if inner && p.z > 0.005 && p.z < 0.055 {
                        f.density[g.index(i, j, k)] = -20.0;
                    }
                }
            }
        }
        let centre = pt(0.005, -0.015, 0.03);
        for (mode, fill, solid) in [
            (OccupancyMode::Visibility, false, true),
            (OccupancyMode::Density, true, true),
            (OccupancyMode::Density, false, false),
        ] {
            let cfg = FieldGeometryConfig {
                occupancy: mode,
                fill_interiors: fill,
                ..FieldGeometryConfig::default()
            };
            let s = FieldScene::new(&f, Similarity::identity(), None, &cfg).expect("scene");
            assert_eq!(s.occupied(&centre), solid, "{mode:?} fill {fill}");
            assert!(s.occupied(&pt(0.029, -0.015, 0.03)), "{mode:?}: the shell");
            assert!(!s.occupied(&pt(0.035, -0.015, 0.03)), "{mode:?}: outside");
            assert_eq!(s.stats().filled_points > 0, fill, "{mode:?}");
        }
    }

    #[test]
    fn world_from_nerf_maps_queries_and_normals() {
        let f = hand_built();
        // world = 2 * R_z(90 deg) * nerf + (1, 0, 0.5): the box's +x face turns to +y.
        let w = Similarity {
            scale: 2.0,
            rotation: UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
            translation: Vector3::new(1.0, 0.0, 0.5),
        };
        let cfg = FieldGeometryConfig {
            table: TableSource::Field,
            ..FieldGeometryConfig::default()
        };
        let s = FieldScene::new(&f, w, None, &cfg).expect("scene");
        let inside = w.point(&pt(0.0, -0.01, 0.03));
        let outside = w.point(&pt(0.033, -0.01, 0.03));
        assert!(s.occupied(&inside));
        assert!(!s.occupied(&outside));
        let n = s
            .surface_normal(&w.point(&pt(0.031, -0.015, 0.03)))
            .expect("normal");
        assert!(n.dot(&Vector3::y()) > 0.998, "{n}");
        let t = s.table().expect("table");
        assert!((t.point.z - 0.5).abs() < 0.003, "table at {}", t.point.z);
        assert!((s.stats().voxel_world - 0.004).abs() < 1e-9);
    }

    #[test]
    fn bad_settings_are_refused() {
        let f = hand_built();
        for a in [0.0, 1.0, f32::NAN] {
            let cfg = FieldGeometryConfig {
                alpha_threshold: a,
                ..FieldGeometryConfig::default()
            };
            assert!(matches!(
                FieldScene::new(&f, Similarity::identity(), None, &cfg),
                Err(GraspError::BadThreshold(_))
            ));
        }
        let cfg = FieldGeometryConfig {
            table: TableSource::Calibration,
            ..FieldGeometryConfig::default()
        };
        assert!(matches!(
            FieldScene::new(&f, Similarity::identity(), None, &cfg),
            Err(GraspError::NoCalibratedTable)
        ));
    }
}
