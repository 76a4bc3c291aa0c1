//! Heatmap images: a feature map's cosine similarity with a text embedding, upsampled to the
//! image, coloured (turbo-like colormap, min-max normalised per map) and blended over the image;
//! several maps side by side (the paper's Fig. 3 window-size comparison).

use image::{Rgb, RgbImage};

use crate::features::FeatureMap;

/// A compact polynomial approximation of the Turbo colormap (Mikhailov 2019), `t` in [0, 1].
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) as f64;
    let poly = |c: [f64; 6]| c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
    let r = poly([
        0.13572138, 4.6153926, -42.66032, 132.13108, -152.94239, 59.28638,
    ]);
    let g = poly([
        0.09140261,
        2.19418839,
        4.84296658,
        -14.18503333,
        4.27729857,
        2.82956604,
    ]);
    let b = poly([
        0.1066733,
        12.64194608,
        -60.58204836,
        110.36276771,
        -89.90310912,
        27.34824973,
    ]);
    let c = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [c(r), c(g), c(b)]
}

/// Similarity of each image pixel (nearest cell) with `text`, min-max normalised, coloured and
/// blended 50/50 over `img`.
pub fn heatmap_overlay(img: &RgbImage, fm: &FeatureMap, text: &[f32]) -> RgbImage {
    let sim = fm.similarity(text);
    let lo = sim.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = sim.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let span = (hi - lo).max(1e-9);
    RgbImage::from_fn(img.width(), img.height(), |x, y| {
        let j = ((x as f32 + 0.5) / fm.cell_w)
            .floor()
            .clamp(0.0, fm.w as f32 - 1.0) as usize;
        let i = ((y as f32 + 0.5) / fm.cell_h)
            .floor()
            .clamp(0.0, fm.h as f32 - 1.0) as usize;
        let c = turbo((sim[i * fm.w + j] - lo) / span);
        let p = img.get_pixel(x, y).0;
        Rgb([
            ((p[0] as u16 + c[0] as u16) / 2) as u8,
            ((p[1] as u16 + c[1] as u16) / 2) as u8,
            ((p[2] as u16 + c[2] as u16) / 2) as u8,
        ])
    })
}

/// Place images left to right with a 4 px white gap.
pub fn side_by_side(panels: &[RgbImage]) -> RgbImage {
    let gap = 4u32;
    let h = panels.iter().map(|p| p.height()).max().unwrap_or(1);
    let w: u32 =
        panels.iter().map(|p| p.width()).sum::<u32>() + gap * panels.len().saturating_sub(1) as u32;
    let mut out = RgbImage::from_pixel(w.max(1), h, Rgb([255, 255, 255]));
    let mut x0 = 0;
    for p in panels {
        image::imageops::replace(&mut out, p, x0 as i64, 0);
        x0 += p.width() + gap;
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn hottest_cell_is_red_end() {
        let fm = FeatureMap {
            h: 1,
            w: 2,
            dim: 2,
            data: vec![1.0, 0.0, 0.0, 1.0],
            image_width: 4,
            image_height: 2,
            cell_w: 2.0,
            cell_h: 2.0,
        };
        let img = RgbImage::from_pixel(4, 2, Rgb([0, 0, 0]));
        let o = heatmap_overlay(&img, &fm, &[0.0, 1.0]);
        // right half = max similarity (turbo(1): red end), left = min (turbo(0): bluish)
        let (hot, cold) = (o.get_pixel(3, 0).0, o.get_pixel(0, 0).0);
        assert!(hot[0] > cold[0] && cold[2] > hot[2], "{hot:?} {cold:?}");
        assert_eq!(side_by_side(&[img.clone(), img]).width(), 12);
    }
}
