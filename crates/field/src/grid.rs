//! Dense voxel-grid geometry (values live on grid points, trilinear interpolation between
//! them, as in DVGO: Sun et al., "Direct Voxel Grid Optimization", CVPR 2022) and the
//! occupancy bitfield used to skip empty space while marching.

use clipgrasp_core::{Aabb, Ray};
use glam::Vec3;

/// Where the grid points are. Voxels are cubes of side [`GridGeom::voxel`]; point `(i, j, k)`
/// sits at `aabb.min + voxel * (i, j, k)`, and `aabb.max` is the last point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridGeom {
    pub aabb: Aabb,
    /// Points per axis (>= 2).
    pub res: [usize; 3],
    pub voxel: f32,
}

/// A point located in the grid: the flat index of its lower corner and the fractional offset.
#[derive(Clone, Copy, Debug)]
pub struct Cell {
    pub base: u32,
    pub frac: [f32; 3],
}

impl GridGeom {
    /// Cubic voxels over `aabb` with about `points` grid points in total; the box is grown at
    /// its max corner so that it is a whole number of voxels.
    pub fn with_points(aabb: Aabb, points: usize) -> Self {
        let size = aabb.size().max(Vec3::splat(1e-6));
        let voxel = (size.x * size.y * size.z / points.max(8) as f32).cbrt();
        Self::with_voxel(aabb, voxel)
    }

    /// Cubic voxels of side `voxel` covering `aabb`.
    pub fn with_voxel(aabb: Aabb, voxel: f32) -> Self {
        let size = aabb.size();
        let res = [size.x, size.y, size.z].map(|s| ((s / voxel).ceil() as usize).max(1) + 1);
        let max = aabb.min
            + Vec3::new(
                res[0] as f32 - 1.0,
                res[1] as f32 - 1.0,
                res[2] as f32 - 1.0,
            ) * voxel;
        Self {
            aabb: Aabb::new(aabb.min, max),
            res,
            voxel,
        }
    }

    pub fn len(&self) -> usize {
        self.res[0] * self.res[1] * self.res[2]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline(always)]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.res[1] + j) * self.res[2] + k
    }

    pub fn point(&self, i: usize, j: usize, k: usize) -> Vec3 {
        self.aabb.min + Vec3::new(i as f32, j as f32, k as f32) * self.voxel
    }

    /// Flat-index offsets of the 8 corners of a cell, in the order of [`trilinear_weights`].
    pub fn corner_offsets(&self) -> [u32; 8] {
        let sk = 1u32;
        let sj = self.res[2] as u32;
        let si = (self.res[1] * self.res[2]) as u32;
        [0, sk, sj, sj + sk, si, si + sk, si + sj, si + sj + sk]
    }

    /// Locates `p`; `None` outside the box.
    #[inline(always)]
    pub fn locate(&self, p: Vec3) -> Option<Cell> {
        let q = (p - self.aabb.min) / self.voxel;
        let lim = [self.res[0] - 1, self.res[1] - 1, self.res[2] - 1];
        if !(q.x >= 0.0 && q.y >= 0.0 && q.z >= 0.0)
            || q.x > lim[0] as f32
            || q.y > lim[1] as f32
            || q.z > lim[2] as f32
        {
            return None;
        }
        let fi = [q.x, q.y, q.z];
        let mut idx = [0usize; 3];
        let mut frac = [0.0f32; 3];
        for a in 0..3 {
            let i = (fi[a] as usize).min(lim[a] - 1);
            idx[a] = i;
            frac[a] = fi[a] - i as f32;
        }
        Some(Cell {
            base: self.index(idx[0], idx[1], idx[2]) as u32,
            frac,
        })
    }

    /// Cell coordinates `(i, j, k)` of a flat point index.
    pub fn unflatten(&self, idx: usize) -> [usize; 3] {
        let k = idx % self.res[2];
        let j = (idx / self.res[2]) % self.res[1];
        let i = idx / (self.res[1] * self.res[2]);
        [i, j, k]
    }
}

/// Trilinear weights of the 8 corners for the fractional offset `f`, ordered like
/// [`GridGeom::corner_offsets`] (bit 0: +k, bit 1: +j, bit 2: +i).
#[inline(always)]
pub fn trilinear_weights(f: [f32; 3]) -> [f32; 8] {
    let (x, y, z) = (f[0], f[1], f[2]);
    let (ix, iy, iz) = (1.0 - x, 1.0 - y, 1.0 - z);
    [
        ix * iy * iz,
        ix * iy * z,
        ix * y * iz,
        ix * y * z,
        x * iy * iz,
        x * iy * z,
        x * y * iz,
        x * y * z,
    ]
}

/// Occupancy of the grid's cells (one byte per cell), plus a coarse level of
/// `BLOCK^3`-cell blocks so that rays jump over empty blocks in one step.
#[derive(Clone, Debug)]
pub struct Occupancy {
    cells: [usize; 3],
    occ: Vec<u8>,
    blocks: [usize; 3],
    block_occ: Vec<u8>,
}

pub const BLOCK: usize = 8;

impl Occupancy {
    /// Everything occupied.
    pub fn full(geom: &GridGeom) -> Self {
        let cells = geom.res.map(|r| r - 1);
        let blocks = cells.map(|c| c.div_ceil(BLOCK));
        let mut occ = vec![0u8; cells[0] * cells[1] * cells[2]];
        crate::mem::advise_huge_pages(&mut occ);
        occ.fill(1);
        Self {
            cells,
            occ,
            blocks,
            block_occ: vec![1; blocks[0] * blocks[1] * blocks[2]],
        }
    }

    /// A cell is occupied when `keep(max over its 8 corners of values)` holds (the
    /// interpolated value never exceeds the corner maximum, so skipping is conservative for any
    /// monotone activation).
    pub fn from_values(geom: &GridGeom, values: &[f32], keep: impl Fn(f32) -> bool + Sync) -> Self {
        use rayon::prelude::*;
        let mut o = Self::full(geom);
        let off = geom.corner_offsets();
        let [cx, cy, cz] = o.cells;
        o.occ
            .par_chunks_mut(cy * cz)
            .enumerate()
            .for_each(|(i, plane)| {
                for j in 0..cy {
                    for k in 0..cz {
                        let base = geom.index(i, j, k);
                        let m = off
                            .iter()
                            .map(|&d| values[base + d as usize])
                            .fold(f32::NEG_INFINITY, f32::max);
                        plane[j * cz + k] = keep(m) as u8;
                    }
                }
            });
        o.block_occ.iter_mut().for_each(|b| *b = 0);
        for i in 0..cx {
            for j in 0..cy {
                for k in 0..cz {
                    if o.occ[(i * cy + j) * cz + k] != 0 {
                        let b = ((i / BLOCK) * o.blocks[1] + j / BLOCK) * o.blocks[2] + k / BLOCK;
                        o.block_occ[b] = 1;
                    }
                }
            }
        }
        o
    }

    /// Fraction of occupied cells.
    pub fn fill_ratio(&self) -> f32 {
        self.occ.iter().filter(|&&v| v != 0).count() as f32 / self.occ.len().max(1) as f32
    }

    /// Occupancy of the cell holding the point whose grid coordinates are `q`
    /// (`(p - min) / voxel`), and whether its whole block is empty.
    #[inline(always)]
    pub fn query(&self, q: Vec3) -> Query {
        let i = (q.x.max(0.0) as usize).min(self.cells[0] - 1);
        let j = (q.y.max(0.0) as usize).min(self.cells[1] - 1);
        let k = (q.z.max(0.0) as usize).min(self.cells[2] - 1);
        let b = ((i / BLOCK) * self.blocks[1] + j / BLOCK) * self.blocks[2] + k / BLOCK;
        if self.block_occ[b] == 0 {
            return Query::EmptyBlock([i / BLOCK, j / BLOCK, k / BLOCK]);
        }
        if self.occ[(i * self.cells[1] + j) * self.cells[2] + k] != 0 {
            Query::Occupied
        } else {
            Query::EmptyCell
        }
    }
}

/// Result of [`Occupancy::query`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Query {
    Occupied,
    EmptyCell,
    /// The block (in block coordinates) is empty: the ray may jump to its exit.
    EmptyBlock([usize; 3]),
}

/// Ray parameter at which a ray leaves the block `b` (grid coordinates `q = o + t d`).
#[inline(always)]
pub fn block_exit(b: [usize; 3], o: Vec3, inv_d: Vec3) -> f32 {
    let lo = Vec3::new(b[0] as f32, b[1] as f32, b[2] as f32) * BLOCK as f32;
    let hi = lo + Vec3::splat(BLOCK as f32);
    let t0 = (lo - o) * inv_d;
    let t1 = (hi - o) * inv_d;
    t0.max(t1).min_element()
}

fn safe_recip(d: Vec3) -> Vec3 {
    let f = |v: f32| {
        if v.abs() < 1e-12 {
            1e12f32.copysign(v)
        } else {
            1.0 / v
        }
    };
    Vec3::new(f(d.x), f(d.y), f(d.z))
}

/// Marches `ray` through the occupied cells of `geom` at a fixed `step` (first sample at
/// `t0 + jitter * step`, `t0` where the ray enters the box), jumping over empty cells and
/// blocks, calling `f(t, cell)` for each sample; `f` returns `false` to stop (early
/// termination).
#[inline(always)]
pub fn march(
    geom: &GridGeom,
    occ: &Occupancy,
    ray: &Ray,
    step: f32,
    jitter: f32,
    mut f: impl FnMut(f32, &Cell) -> bool,
) {
    let Some((t0, t1)) = geom.aabb.intersect(ray) else {
        return;
    };
    let inv_vox = 1.0 / geom.voxel;
    let oq = (ray.origin - geom.aabb.min) * inv_vox;
    let dq = ray.dir * inv_vox;
    let inv_dq = safe_recip(dq);
    let lim = [geom.res[0] - 2, geom.res[1] - 2, geom.res[2] - 2];
    let (sk, sj, si) = (1usize, geom.res[2], geom.res[1] * geom.res[2]);
    let mut t = t0 + jitter * step;
    while t < t1 {
        let q = oq + dq * t;
        match occ.query(q) {
            Query::Occupied => {}
            Query::EmptyCell => {
                t += step;
                continue;
            }
            Query::EmptyBlock(b) => {
                let te = block_exit(b, oq, inv_dq);
                t += ((te - t) / step).ceil().max(1.0) * step;
                continue;
            }
        }
        let qc = [q.x.max(0.0), q.y.max(0.0), q.z.max(0.0)];
        let i = (qc[0] as usize).min(lim[0]);
        let j = (qc[1] as usize).min(lim[1]);
        let k = (qc[2] as usize).min(lim[2]);
        let frac = [
            (qc[0] - i as f32).clamp(0.0, 1.0),
            (qc[1] - j as f32).clamp(0.0, 1.0),
            (qc[2] - k as f32).clamp(0.0, 1.0),
        ];
        let cell = Cell {
            base: (i * si + j * sj + k * sk) as u32,
            frac,
        };
        if !f(t, &cell) {
            return;
        }
        t += step;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trilinear_weights_sum_to_one_and_hit_corners() {
        let w = trilinear_weights([0.25, 0.5, 0.75]);
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(trilinear_weights([0.0, 0.0, 0.0])[0], 1.0);
        assert_eq!(trilinear_weights([1.0, 1.0, 1.0])[7], 1.0);
        assert_eq!(trilinear_weights([0.0, 0.0, 1.0])[1], 1.0);
        assert_eq!(trilinear_weights([0.0, 1.0, 0.0])[2], 1.0);
        assert_eq!(trilinear_weights([1.0, 0.0, 0.0])[4], 1.0);
    }

    #[test]
    fn interpolation_is_exact_for_linear_functions() {
        let g = GridGeom::with_voxel(Aabb::new(Vec3::ZERO, Vec3::new(1.0, 2.0, 0.5)), 0.25);
        assert_eq!(g.res, [5, 9, 3]);
        let f = |p: Vec3| 1.0 + 2.0 * p.x - 3.0 * p.y + 0.5 * p.z;
        let mut vals = vec![0.0; g.len()];
        for i in 0..g.res[0] {
            for j in 0..g.res[1] {
                for k in 0..g.res[2] {
                    vals[g.index(i, j, k)] = f(g.point(i, j, k));
                }
            }
        }
        let off = g.corner_offsets();
        for p in [
            Vec3::new(0.3, 1.1, 0.2),
            Vec3::new(1.0, 2.0, 0.5),
            Vec3::ZERO,
        ] {
            let c = g.locate(p).expect("inside");
            let w = trilinear_weights(c.frac);
            let v: f32 = (0..8)
                .map(|n| w[n] * vals[c.base as usize + off[n] as usize])
                .sum();
            assert!((v - f(p)).abs() < 1e-5, "{p}: {v} vs {}", f(p));
        }
        assert!(g.locate(Vec3::new(-0.01, 0.0, 0.0)).is_none());
        assert_eq!(g.unflatten(g.index(3, 7, 2)), [3, 7, 2]);
    }

    #[test]
    fn occupancy_marks_cells_and_blocks() {
        let g = GridGeom::with_voxel(Aabb::new(Vec3::ZERO, Vec3::splat(20.0)), 1.0);
        let mut vals = vec![0.0; g.len()];
        vals[g.index(10, 10, 10)] = 5.0;
        let o = Occupancy::from_values(&g, &vals, |v| v > 1.0);
        // The point belongs to 8 cells.
        assert!((o.fill_ratio() - 8.0 / 8000.0).abs() < 1e-6);
        assert_eq!(o.query(Vec3::new(9.5, 9.5, 9.5)), Query::Occupied);
        assert_eq!(o.query(Vec3::new(12.5, 9.5, 9.5)), Query::EmptyCell);
        assert!(matches!(
            o.query(Vec3::new(0.5, 0.5, 0.5)),
            Query::EmptyBlock([0, 0, 0])
        ));
        let t = block_exit(
            [0, 0, 0],
            Vec3::new(0.5, 0.5, 0.5),
            Vec3::new(1.0, 1e9, 1e9),
        );
        assert!((t - 7.5).abs() < 1e-5);
    }
}
