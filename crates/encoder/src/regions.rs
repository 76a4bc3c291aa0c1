//! Region proposals: several levels of image regions (fine to coarse) behind one interface,
//! and the painting of a level's regions onto pixels.
//!
//! The paper builds its 2D CLIP map "on top of the results from SAM"; LangSplat (Qin et al.,
//! "LangSplat: 3D Language Gaussian Splatting", CVPR 2024, Sec. 3.2) keeps SAM's three
//! multimask outputs as levels (subpart, part, whole), encodes each mask crop once and paints
//! its embedding onto the mask's pixels. [`RegionProposer`] is that first step; the
//! weight-free default is [`Felzenszwalb`] (Felzenszwalb & Huttenlocher, "Efficient
//! Graph-Based Image Segmentation", IJCV 2004) at several granularities; SAM is in `sam.rs`.
//!
//! Painting ([`paint_level`]): within a level, a pixel covered by several regions takes the
//! smallest (the most specific); a pixel covered by none takes the region of the nearest
//! covered pixel (a breadth-first flood from the covered pixels, 4-neighbour), so every pixel
//! of a level has a region whenever the level has any.

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::error::{EncoderError, Result};

/// Label of a pixel no region covers.
pub const UNCOVERED: u32 = u32::MAX;

/// One region: its pixels (`y * width + x`, sorted) and its bounding box.
#[derive(Clone, Debug, PartialEq)]
pub struct Region {
    /// Pixel indices `y * width + x`, ascending.
    pub pixels: Vec<u32>,
    /// `[x0, y0, x1, y1]`, `x1`/`y1` exclusive.
    pub bbox: [u32; 4],
    /// The proposer's confidence (SAM: predicted IoU; graph segmentation: 1).
    pub score: f32,
}

impl Region {
    /// A region of `pixels` of an image `width` wide (sorts them, computes the box).
    pub fn from_pixels(mut pixels: Vec<u32>, width: u32, score: f32) -> Self {
        pixels.sort_unstable();
        let mut bbox = [u32::MAX, u32::MAX, 0, 0];
        for &p in &pixels {
            let (x, y) = (p % width, p / width);
            bbox[0] = bbox[0].min(x);
            bbox[1] = bbox[1].min(y);
            bbox[2] = bbox[2].max(x + 1);
            bbox[3] = bbox[3].max(y + 1);
        }
        if pixels.is_empty() {
            bbox = [0, 0, 0, 0];
        }
        Self {
            pixels,
            bbox,
            score,
        }
    }

    /// Pixel count.
    pub fn area(&self) -> usize {
        self.pixels.len()
    }
}

/// The regions of one level of one image.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionLevel {
    /// Image width and height in pixels.
    pub width: u32,
    pub height: u32,
    /// The regions (they may overlap; [`paint_level`] resolves overlaps).
    pub regions: Vec<Region>,
}

/// What a proposer's levels are, as written in `index.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelInfo {
    /// Short name ("fine", "part", "whole", "window-20", ...).
    pub name: String,
    /// What the level holds, in words.
    pub description: String,
}

/// Region proposals: the same number of levels for every image, finest first.
pub trait RegionProposer: Send + Sync {
    /// Identity and settings, part of every feature file's cache key.
    fn id(&self) -> String;
    /// The levels every [`RegionProposer::propose`] returns, in order.
    fn levels(&self) -> Vec<LevelInfo>;
    /// The regions of `img`, one [`RegionLevel`] per level.
    fn propose(&self, img: &RgbImage) -> Result<Vec<RegionLevel>>;
}

/// The label of every pixel of a level (see the module header): the smallest covering region,
/// else the region of the nearest covered pixel; all [`UNCOVERED`] if the level has no region.
pub fn paint_level(level: &RegionLevel) -> Result<Vec<u32>> {
    let (w, h) = (level.width as usize, level.height as usize);
    let n = w * h;
    let mut labels = vec![UNCOVERED; n];
    // Largest first, so that smaller regions overwrite larger ones.
    let mut order: Vec<usize> = (0..level.regions.len()).collect();
    order.sort_by_key(|&r| std::cmp::Reverse(level.regions[r].area()));
    for r in order {
        for &p in &level.regions[r].pixels {
            let p = p as usize;
            if p >= n {
                return Err(EncoderError::Invalid(format!(
                    "region {r} has pixel {p}, outside the {w}x{h} image"
                )));
            }
            labels[p] = r as u32;
        }
    }
    // Breadth-first fill of uncovered pixels from covered ones.
    let mut queue: std::collections::VecDeque<usize> =
        (0..n).filter(|&p| labels[p] != UNCOVERED).collect();
    while let Some(p) = queue.pop_front() {
        let (x, y) = (p % w, p / w);
        let l = labels[p];
        let mut visit = |q: usize| {
            if labels[q] == UNCOVERED {
                labels[q] = l;
                queue.push_back(q);
            }
        };
        if x > 0 {
            visit(p - 1);
        }
        if x + 1 < w {
            visit(p + 1);
        }
        if y > 0 {
            visit(p - w);
        }
        if y + 1 < h {
            visit(p + w);
        }
    }
    Ok(labels)
}

/// The crop a region is encoded from: the region's bounding box grown to a square (side
/// `max(box) * (1 + 2 * context)`, at least `min_side`), centred on the box, pixels outside
/// the region blanked to `fill` (LangSplat: outside pixels blanked, padded to a square), and
/// everything outside the image `fill` too.
pub fn region_crop(
    img: &RgbImage,
    region: &Region,
    context: f32,
    min_side: u32,
    fill: [u8; 3],
) -> RgbImage {
    let [x0, y0, x1, y1] = region.bbox;
    let side = ((x1 - x0).max(y1 - y0) as f32 * (1.0 + 2.0 * context)).ceil() as u32;
    let side = side.max(min_side).max(1);
    let cx = (x0 + x1) as i64; // twice the centre
    let cy = (y0 + y1) as i64;
    let ox = (cx - side as i64) / 2;
    let oy = (cy - side as i64) / 2;
    let w = img.width();
    let mut out = RgbImage::from_pixel(side, side, image::Rgb(fill));
    for &p in &region.pixels {
        let (x, y) = ((p % w) as i64, (p / w) as i64);
        let (u, v) = (x - ox, y - oy);
        if u >= 0 && v >= 0 && (u as u32) < side && (v as u32) < side {
            out.put_pixel(u as u32, v as u32, *img.get_pixel(x as u32, y as u32));
        }
    }
    out
}

/// Settings of the graph-based segmentation proposer (serde defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FelzenszwalbParams {
    /// The scale parameter `k` of each level, finest first, for a 256-px image (scaled with
    /// the image area): larger `k`, larger regions.
    pub scales: Vec<f32>,
    /// Gaussian smoothing before segmentation (pixels).
    pub sigma: f32,
    /// Regions smaller than this fraction of the image are merged into a neighbour.
    pub min_fraction: f32,
    /// Regions covering less than this fraction of their bounding box (the thin rings that
    /// anti-aliased object outlines become) are dropped; painting gives their pixels to the
    /// nearest region.
    pub min_solidity: f32,
}

impl Default for FelzenszwalbParams {
    fn default() -> Self {
        Self {
            scales: vec![100.0, 400.0, 1600.0],
            sigma: 0.8,
            min_fraction: 0.0008,
            min_solidity: 0.1,
        }
    }
}

/// Felzenszwalb-Huttenlocher graph segmentation at several scales (see the module header): the
/// weight-free region proposer.
#[derive(Clone, Debug, Default)]
pub struct Felzenszwalb {
    pub params: FelzenszwalbParams,
}

struct Dsu {
    parent: Vec<u32>,
    size: Vec<u32>,
    /// Largest edge weight inside each component (the "internal difference").
    internal: Vec<f32>,
}

impl Dsu {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
            internal: vec![0.0; n],
        }
    }
    fn find(&mut self, mut a: u32) -> u32 {
        while self.parent[a as usize] != a {
            let g = self.parent[self.parent[a as usize] as usize];
            self.parent[a as usize] = g;
            a = g;
        }
        a
    }
    fn union(&mut self, a: u32, b: u32, w: f32) -> u32 {
        let (a, b) = if self.size[a as usize] < self.size[b as usize] {
            (b, a)
        } else {
            (a, b)
        };
        self.parent[b as usize] = a;
        self.size[a as usize] += self.size[b as usize];
        self.internal[a as usize] = w
            .max(self.internal[a as usize])
            .max(self.internal[b as usize]);
        a
    }
}

fn gaussian_smooth(img: &RgbImage, sigma: f32) -> Vec<[f32; 3]> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let src: Vec<[f32; 3]> = img
        .pixels()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    if sigma <= 0.0 {
        return src;
    }
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let ksum: f32 = kernel.iter().sum();
    let pass = |src: &[[f32; 3]], horizontal: bool| -> Vec<[f32; 3]> {
        let mut out = vec![[0f32; 3]; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0f32; 3];
                for (k, d) in (-r..=r).enumerate() {
                    let (sx, sy) = if horizontal {
                        ((x as i64 + d).clamp(0, w as i64 - 1) as usize, y)
                    } else {
                        (x, (y as i64 + d).clamp(0, h as i64 - 1) as usize)
                    };
                    let s = src[sy * w + sx];
                    for c in 0..3 {
                        acc[c] += kernel[k] * s[c];
                    }
                }
                out[y * w + x] = acc.map(|v| v / ksum);
            }
        }
        out
    };
    let tmp = pass(&src, true);
    pass(&tmp, false)
}

impl Felzenszwalb {
    /// Segments `img` at scale `k` (already scaled to the image): one label per pixel.
    pub fn segment(&self, img: &RgbImage, k: f32) -> Vec<u32> {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let n = w * h;
        let px = gaussian_smooth(img, self.params.sigma);
        let diff = |a: usize, b: usize| -> f32 {
            let (p, q) = (px[a], px[b]);
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        };
        // 8-connected grid graph (right, down, down-right, down-left).
        let mut edges: Vec<(f32, u32, u32)> = Vec::with_capacity(4 * n);
        for y in 0..h {
            for x in 0..w {
                let a = y * w + x;
                if x + 1 < w {
                    edges.push((diff(a, a + 1), a as u32, (a + 1) as u32));
                }
                if y + 1 < h {
                    edges.push((diff(a, a + w), a as u32, (a + w) as u32));
                    if x + 1 < w {
                        edges.push((diff(a, a + w + 1), a as u32, (a + w + 1) as u32));
                    }
                    if x > 0 {
                        edges.push((diff(a, a + w - 1), a as u32, (a + w - 1) as u32));
                    }
                }
            }
        }
        edges.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let mut dsu = Dsu::new(n);
        for &(wt, a, b) in &edges {
            let (ra, rb) = (dsu.find(a), dsu.find(b));
            if ra == rb {
                continue;
            }
            let ta = dsu.internal[ra as usize] + k / dsu.size[ra as usize] as f32;
            let tb = dsu.internal[rb as usize] + k / dsu.size[rb as usize] as f32;
            if wt <= ta.min(tb) {
                dsu.union(ra, rb, wt);
            }
        }
        let min_size = ((self.params.min_fraction * n as f32).ceil() as u32).max(1);
        for &(wt, a, b) in &edges {
            let (ra, rb) = (dsu.find(a), dsu.find(b));
            if ra != rb && (dsu.size[ra as usize] < min_size || dsu.size[rb as usize] < min_size) {
                dsu.union(ra, rb, wt);
            }
        }
        // Compact labels in raster order of first appearance.
        let mut remap = vec![UNCOVERED; n];
        let mut next = 0u32;
        (0..n)
            .map(|p| {
                let r = dsu.find(p as u32) as usize;
                if remap[r] == UNCOVERED {
                    remap[r] = next;
                    next += 1;
                }
                remap[r]
            })
            .collect()
    }
}

/// The regions of a label map (label `l` -> region `l`).
pub fn regions_of_labels(labels: &[u32], width: u32, height: u32) -> RegionLevel {
    let count = labels
        .iter()
        .filter(|&&l| l != UNCOVERED)
        .map(|&l| l as usize + 1)
        .max()
        .unwrap_or(0);
    let mut pixels: Vec<Vec<u32>> = vec![Vec::new(); count];
    for (p, &l) in labels.iter().enumerate() {
        if l != UNCOVERED {
            pixels[l as usize].push(p as u32);
        }
    }
    RegionLevel {
        width,
        height,
        regions: pixels
            .into_iter()
            .filter(|p| !p.is_empty())
            .map(|p| Region::from_pixels(p, width, 1.0))
            .collect(),
    }
}

impl RegionProposer for Felzenszwalb {
    fn id(&self) -> String {
        format!(
            "felzenszwalb:{}",
            serde_json::to_string(&self.params).unwrap_or_default()
        )
    }

    fn levels(&self) -> Vec<LevelInfo> {
        self.params
            .scales
            .iter()
            .enumerate()
            .map(|(i, k)| LevelInfo {
                name: format!("fh-{i}"),
                description: format!("graph segmentation, k = {k} at 256 px"),
            })
            .collect()
    }

    fn propose(&self, img: &RgbImage) -> Result<Vec<RegionLevel>> {
        let (w, h) = (img.width(), img.height());
        if w == 0 || h == 0 {
            return Err(EncoderError::Invalid(format!("image is {w}x{h}")));
        }
        if self.params.scales.is_empty()
            || self.params.scales.iter().any(|k| k.is_nan() || *k <= 0.0)
        {
            return Err(EncoderError::Invalid(format!(
                "graph segmentation scales {:?} must be > 0 (and at least one)",
                self.params.scales
            )));
        }
        let area_scale = (w as f32 * h as f32) / (256.0 * 256.0);
        use rayon::prelude::*;
        Ok(self
            .params
            .scales
            .par_iter()
            .map(|&k| {
                let mut l = regions_of_labels(&self.segment(img, k * area_scale.sqrt()), w, h);
                let solid = |r: &Region| {
                    let [x0, y0, x1, y1] = r.bbox;
                    r.area() as f32 >= self.params.min_solidity * ((x1 - x0) * (y1 - y0)) as f32
                };
                if l.regions.iter().any(solid) {
                    l.regions.retain(solid);
                }
                l
            })
            .collect())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn level(w: u32, h: u32, regions: Vec<Vec<u32>>) -> RegionLevel {
        RegionLevel {
            width: w,
            height: h,
            regions: regions
                .into_iter()
                .map(|p| Region::from_pixels(p, w, 1.0))
                .collect(),
        }
    }

    #[test]
    fn smaller_regions_win_and_gaps_take_the_nearest() {
        // 4x1 image: region 0 covers pixels 0..3, region 1 covers pixel 1 only; pixel 3 is
        // uncovered and takes its neighbour's label.
        let l = level(4, 1, vec![vec![0, 1, 2], vec![1]]);
        assert_eq!(paint_level(&l).unwrap(), vec![0, 1, 0, 0]);
        // 5x1: two covered ends, uncovered middle: nearest wins, ties to the first queued.
        let l = level(5, 1, vec![vec![0], vec![4]]);
        assert_eq!(paint_level(&l).unwrap(), vec![0, 0, 0, 1, 1]);
        // No region: all uncovered.
        let l = level(2, 1, vec![]);
        assert_eq!(paint_level(&l).unwrap(), vec![UNCOVERED; 2]);
    }

    #[test]
    fn region_outside_the_image_is_an_error() {
        let l = level(2, 2, vec![vec![7]]);
        assert!(paint_level(&l).is_err());
    }

    #[test]
    fn bbox_and_crop() {
        let r = Region::from_pixels(vec![5, 6, 9], 4, 1.0); // (1,1) (2,1) (1,2)
        assert_eq!(r.bbox, [1, 1, 3, 3]);
        let mut img = RgbImage::from_pixel(4, 4, image::Rgb([9, 9, 9]));
        img.put_pixel(1, 1, image::Rgb([200, 0, 0]));
        let c = region_crop(&img, &r, 0.0, 1, [255, 255, 255]);
        assert_eq!((c.width(), c.height()), (2, 2));
        assert_eq!(c.get_pixel(0, 0).0, [200, 0, 0]);
        assert_eq!(
            c.get_pixel(1, 1).0,
            [255, 255, 255],
            "(2,2) is not in the region"
        );
        assert_eq!(c.get_pixel(1, 0).0, [9, 9, 9]);
    }

    #[test]
    fn graph_segmentation_finds_painted_rectangles() {
        // A 64x64 white image with a red 20x20 square and a blue 10x30 bar: three regions at
        // every level (the shapes differ from the background far more than any k merges;
        // no smoothing, so the edges stay sharp).
        let mut img = RgbImage::from_pixel(64, 64, image::Rgb([255, 255, 255]));
        for y in 10..30 {
            for x in 10..30 {
                img.put_pixel(x, y, image::Rgb([220, 20, 20]));
            }
        }
        for y in 30..60 {
            for x in 40..50 {
                img.put_pixel(x, y, image::Rgb([20, 20, 220]));
            }
        }
        let fh = Felzenszwalb {
            params: FelzenszwalbParams {
                sigma: 0.0,
                ..FelzenszwalbParams::default()
            },
        };
        let levels = fh.propose(&img).unwrap();
        assert_eq!(levels.len(), 3);
        for l in &levels {
            assert_eq!(
                l.regions.len(),
                3,
                "regions: {:?}",
                l.regions
                    .iter()
                    .map(|r| (r.area(), r.bbox))
                    .collect::<Vec<_>>()
            );
            let mut areas: Vec<usize> = l.regions.iter().map(Region::area).collect();
            areas.sort();
            assert_eq!(areas, vec![300, 400, 64 * 64 - 700]);
            let sq = l.regions.iter().find(|r| r.area() == 400).unwrap();
            assert_eq!(sq.bbox, [10, 10, 30, 30]);
        }
    }

    #[test]
    fn thin_rings_are_dropped_and_painted_over() {
        // A grey square with a one-pixel dark outline on white: the outline is a ring whose
        // area is a small share of its box, dropped; its pixels go to the nearest region.
        let mut img = RgbImage::from_pixel(64, 64, image::Rgb([255, 255, 255]));
        for y in 10..50 {
            for x in 10..50 {
                let edge = x == 10 || x == 49 || y == 10 || y == 49;
                img.put_pixel(
                    x,
                    y,
                    image::Rgb(if edge { [0, 0, 0] } else { [128, 128, 128] }),
                );
            }
        }
        let fh = Felzenszwalb {
            params: FelzenszwalbParams {
                scales: vec![100.0],
                sigma: 0.0,
                min_fraction: 0.0,
                min_solidity: 0.1,
            },
        };
        let l = &fh.propose(&img).unwrap()[0];
        assert_eq!(l.regions.len(), 2, "the ring is gone");
        let labels = paint_level(l).unwrap();
        assert!(labels.iter().all(|&x| x != UNCOVERED));
    }

    #[test]
    fn coarser_levels_merge_a_faint_edge() {
        // Two halves differing by 6 grey levels: the finest k keeps them apart, a huge k merges.
        let img = RgbImage::from_fn(64, 64, |x, _| {
            if x < 32 {
                image::Rgb([100, 100, 100])
            } else {
                image::Rgb([106, 106, 106])
            }
        });
        let fh = Felzenszwalb {
            params: FelzenszwalbParams {
                scales: vec![1.0, 100000.0],
                sigma: 0.0,
                min_fraction: 0.0,
                min_solidity: 0.0,
            },
        };
        let levels = fh.propose(&img).unwrap();
        assert_eq!(levels[0].regions.len(), 2);
        assert_eq!(levels[1].regions.len(), 1);
    }
}
