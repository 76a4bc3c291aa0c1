//! Heatmap images: per-pixel relevancy coloured with Turbo (`clipgrasp_encoder::heatmap::turbo`),
//! blended over the RGB render where the relevancy is in the upper half of the view's range,
//! with a colour bar on the right labelled with the minimum and maximum relevancy (a built-in
//! 3x5 pixel font, so no font file is needed).

use clipgrasp_encoder::turbo;
use image::{Rgb, RgbImage};

/// 3x5 glyphs, rows top to bottom, 3 bits per row (bit 2 = left column).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        _ => return None,
    })
}

/// Draws `text` with its top-left corner at `(x, y)`, `scale` pixels per font pixel.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, colour: [u8; 3]) {
    let mut cx = x;
    for ch in text.chars() {
        if let Some(g) = glyph(ch) {
            for (r, bits) in g.iter().enumerate() {
                for col in 0..3u32 {
                    if bits & (4 >> col) != 0 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                let (px, py) = (cx + col * scale + dx, y + r as u32 * scale + dy);
                                if px < img.width() && py < img.height() {
                                    img.put_pixel(px, py, Rgb(colour));
                                }
                            }
                        }
                    }
                }
            }
        }
        cx += 4 * scale;
    }
}

/// Draws a line segment (Bresenham), clipped to the image, `width` pixels thick.
pub fn draw_line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], colour: [u8; 3], width: i32) {
    let (mut x0, mut y0) = (a[0].round() as i64, a[1].round() as i64);
    let (x1, y1) = (b[0].round() as i64, b[1].round() as i64);
    // Far-away endpoints (points behind or beside the camera) are not drawn.
    let lim = 4 * (img.width().max(img.height()) as i64 + 16);
    if [x0, y0, x1, y1].iter().any(|v| v.abs() > lim) {
        return;
    }
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let mut err = dx + dy;
    let r = (width.max(1) - 1) / 2;
    loop {
        for oy in -r..=r {
            for ox in -r..=r {
                let (px, py) = (x0 + ox as i64, y0 + oy as i64);
                if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                    img.put_pixel(px as u32, py as u32, Rgb(colour));
                }
            }
        }
        if x0 == x1 && y0 == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x0 += sx;
        }
        if e2 <= dx {
            err += dx;
            y0 += sy;
        }
    }
}

/// Draws the 12 edges of an oriented box (`center`, unit `axes`, `half` extents) seen by
/// `camera`; edges with an endpoint behind the camera are skipped.
pub fn draw_box(
    img: &mut RgbImage,
    camera: &clipgrasp_core::Camera,
    center: [f32; 3],
    axes: [[f32; 3]; 3],
    half: [f32; 3],
    colour: [u8; 3],
) {
    let c = glam::Vec3::from_array(center);
    let ax = axes.map(glam::Vec3::from_array);
    let corner = |i: usize| {
        let s = |b: usize| if i & (1 << b) != 0 { 1.0 } else { -1.0 };
        c + ax[0] * half[0] * s(0) + ax[1] * half[1] * s(1) + ax[2] * half[2] * s(2)
    };
    for i in 0..8usize {
        for b in 0..3 {
            let j = i | (1 << b);
            if j == i {
                continue;
            }
            if let (Some((p, _)), Some((q, _))) =
                (camera.project(corner(i)), camera.project(corner(j)))
            {
                draw_line(img, p.to_array(), q.to_array(), colour, 2);
            }
        }
    }
}

/// Width in pixels of the colour-bar panel.
pub const BAR_PANEL: u32 = 48;

/// The overlay: `rgb` (row-major, `[0, 1]`) of `width x height`, relevancy `scores` per pixel,
/// with a colour-bar panel on the right (see [`blend_relevancy`] for the colours).
pub fn overlay(
    rgb: &[[f32; 3]],
    scores: &[f32],
    width: u32,
    height: u32,
    neutral: Option<f32>,
) -> RgbImage {
    let mut img = RgbImage::from_pixel(width + BAR_PANEL, height, Rgb([255, 255, 255]));
    let (lo, hi) = blend_into(&mut img, rgb, scores, width, height, neutral);
    // Colour bar: top = hi, bottom = lo.
    let (bx, bw) = (width + 6, 10u32);
    let (top, bottom) = (14u32, height.saturating_sub(14));
    for y in top..bottom {
        let t = 1.0 - (y - top) as f32 / (bottom - top).max(1) as f32;
        for x in bx..bx + bw {
            img.put_pixel(x, y, Rgb(turbo(t)));
        }
    }
    let fmt = |v: f32| format!("{v:.3}");
    draw_text(&mut img, width + 2, 3, &fmt(hi), 2, [0, 0, 0]);
    draw_text(
        &mut img,
        width + 2,
        height.saturating_sub(12),
        &fmt(lo),
        2,
        [0, 0, 0],
    );
    img
}

/// The relevancy blended over the render, without the colour bar: the image and the view's
/// range `(lo, hi)` the colours are normalised to. Pixels in the upper half of the range (and
/// above `neutral`, the score of "no better than the negatives": 0.5 for LERF, 0 for a raw
/// difference query) are blended 60/40 over the render in turbo colours, the rest show the
/// render dimmed.
pub fn blend_relevancy(
    rgb: &[[f32; 3]],
    scores: &[f32],
    width: u32,
    height: u32,
    neutral: Option<f32>,
) -> (RgbImage, f32, f32) {
    let mut img = RgbImage::new(width, height);
    let (lo, hi) = blend_into(&mut img, rgb, scores, width, height, neutral);
    (img, lo, hi)
}

fn blend_into(
    img: &mut RgbImage,
    rgb: &[[f32; 3]],
    scores: &[f32],
    width: u32,
    height: u32,
    neutral: Option<f32>,
) -> (f32, f32) {
    let lo = scores
        .iter()
        .copied()
        .filter(|s| s.is_finite())
        .fold(f32::INFINITY, f32::min);
    let hi = scores
        .iter()
        .copied()
        .filter(|s| s.is_finite())
        .fold(f32::NEG_INFINITY, f32::max);
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 0.0) };
    let span = (hi - lo).max(1e-12);
    for y in 0..height {
        for x in 0..width {
            let k = (y * width + x) as usize;
            let t = ((scores[k] - lo) / span).clamp(0.0, 1.0);
            let c = turbo(t);
            let base = rgb[k].map(|v| v.clamp(0.0, 1.0) * 255.0);
            let lit = t >= 0.5 && neutral.is_none_or(|n| scores[k] > n);
            let a = if lit { 0.6 } else { 0.0 };
            let dim = if lit { 1.0 } else { 0.6 };
            let px = [0, 1, 2].map(|i| (base[i] * dim * (1.0 - a) + c[i] as f32 * a).round() as u8);
            img.put_pixel(x, y, Rgb(px));
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlay_colours_the_top_of_the_range_and_draws_a_bar() {
        let (w, h) = (20u32, 40u32);
        let rgb = vec![[0.5f32; 3]; (w * h) as usize];
        let scores: Vec<f32> = (0..w * h)
            .map(|k| if k % w < 10 { 0.0 } else { 1.0 })
            .collect();
        let img = overlay(&rgb, &scores, w, h, None);
        assert_eq!(
            overlay(&rgb, &scores, w, h, Some(2.0)).get_pixel(15, 20).0,
            [77, 77, 77]
        );
        assert_eq!(img.dimensions(), (w + BAR_PANEL, h));
        // Left half: dimmed grey 0.5 * 255 * 0.6 = 76.5.
        assert_eq!(img.get_pixel(2, 20).0, [77, 77, 77]);
        // Right half: 0.4 * 127.5 + 0.6 * turbo(1), within rounding.
        let c = turbo(1.0);
        let got = img.get_pixel(15, 20).0;
        for i in 0..3 {
            let want = 127.5 * 0.4 + c[i] as f32 * 0.6;
            assert!((got[i] as f32 - want).abs() <= 1.0, "{got:?}");
        }
        // The bar's top is turbo(~1), its bottom turbo(~0).
        assert_ne!(img.get_pixel(w + 8, 15).0, img.get_pixel(w + 8, h - 15).0);
        let mut l = RgbImage::new(5, 5);
        draw_line(&mut l, [0.0, 0.0], [4.0, 4.0], [9, 9, 9], 1);
        assert!((0..5).all(|i| l.get_pixel(i, i).0 == [9, 9, 9]));
        assert_eq!(l.get_pixel(4, 0).0, [0, 0, 0]);
        let mut t = RgbImage::new(8, 6);
        draw_text(&mut t, 0, 0, "1", 1, [255, 0, 0]);
        assert_eq!(t.get_pixel(1, 0).0, [255, 0, 0]);
        assert_eq!(t.get_pixel(0, 0).0, [0, 0, 0]);
    }
}
