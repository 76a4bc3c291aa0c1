//! Training and evaluation windows from generated scenes.
//!
//! Scenes come from `clipgrasp_synth::generate` and are rendered in memory (no files). A
//! window is cropped as the sliding-window encoder crops it (`crop_clamped`: top-left
//! `round(centre - side/2)`, pixels outside the view repeat the edge), resized to the model
//! input with the Pillow-exact bicubic filter and normalised with CLIP's mean/std; its label
//! is `describe_window` over the part of the window inside the view.

use clipgrasp_encoder::crop_clamped;
use clipgrasp_encoder::preprocess::{normalize_to_slice, resize_bicubic_pil, CLIP_MEAN, CLIP_STD};
use clipgrasp_synth::{cameras, describe_window, generate, render_view, Description, SceneGt};
use clipgrasp_synth::{scene_gt, Rng};
use clipgrasp_synth::{SynthConfig, ViewGt};
use image::RgbImage;
use rayon::prelude::*;

use crate::error::Result;

/// One rendered view: RGB and the instance / part maps (depth and class maps are dropped to
/// save memory; `describe_window` does not read them).
pub struct PoolView {
    /// Index of its scene in [`ScenePool::scenes`].
    pub scene: usize,
    /// sRGB image.
    pub rgb: RgbImage,
    /// Ground truth (instance and part maps).
    pub gt: ViewGt,
    /// Pixel indices (`v * width + u`) of non-main parts (handles, caps, ...).
    pub part_pixels: Vec<u32>,
    /// Pixel indices of objects (instance >= 2).
    pub object_pixels: Vec<u32>,
}

/// Rendered scenes, in memory.
pub struct ScenePool {
    /// Ground truth of each scene.
    pub scenes: Vec<SceneGt>,
    /// All views of all scenes.
    pub views: Vec<PoolView>,
}

/// The synth config of scene `k` of a pool starting at `seed0`.
pub fn scene_config(seed: u64, objects: usize, views: u32, size: u32, spp: u32) -> SynthConfig {
    SynthConfig {
        seed,
        objects,
        views,
        size,
        samples_per_pixel: spp,
        ..SynthConfig::default()
    }
}

impl ScenePool {
    /// Render scenes with the given seeds; the object count of seed index `k` is
    /// `objects_min + k % (objects_max - objects_min + 1)` (one fewer, down to 1, while the
    /// generator finds no layout). Views render in parallel.
    pub fn render(
        seeds: &[u64],
        objects: (usize, usize),
        views: u32,
        size: u32,
        spp: u32,
    ) -> Result<Self> {
        let span = objects.1 - objects.0 + 1;
        let per_scene: Vec<(SceneGt, Vec<PoolView>)> = seeds
            .par_iter()
            .enumerate()
            .map(|(k, &seed)| {
                // a crowded table may find no layout: fewer objects, same seed
                let mut n = objects.0 + k % span;
                let (cfg, scene) = loop {
                    let cfg = scene_config(seed, n, views, size, spp);
                    match generate(&cfg) {
                        Ok(s) => break (cfg, s),
                        Err(_) if n > 1 => n -= 1,
                        Err(e) => return Err(e.into()),
                    }
                };
                let cams = cameras(&cfg);
                let gt = scene_gt(&scene, &cfg, &cams);
                let minor: Vec<u16> = gt
                    .objects
                    .iter()
                    .flat_map(|o| o.parts.iter().filter(|p| !p.main).map(|p| p.id))
                    .collect();
                let pv = cams
                    .iter()
                    .enumerate()
                    .map(|(vi, cam)| {
                        let r = render_view(&scene, cam, spp, vi as u32);
                        let rgb = RgbImage::from_raw(r.width, r.height, r.rgb.clone())
                            .unwrap_or_default();
                        let mut vgt = ViewGt::from_render(&r, *cam);
                        vgt.depth = Vec::new();
                        vgt.class = Vec::new();
                        let part_pixels = (0..vgt.part.len() as u32)
                            .filter(|&i| minor.contains(&vgt.part[i as usize]))
                            .collect();
                        let object_pixels = (0..vgt.instance.len() as u32)
                            .filter(|&i| vgt.instance[i as usize] >= 2)
                            .collect();
                        PoolView {
                            scene: k,
                            rgb,
                            gt: vgt,
                            part_pixels,
                            object_pixels,
                        }
                    })
                    .collect();
                Ok((gt, pv))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut scenes = Vec::with_capacity(per_scene.len());
        let mut all = Vec::new();
        for (g, v) in per_scene {
            scenes.push(g);
            all.extend(v);
        }
        Ok(Self { scenes, views: all })
    }

    /// The description of the window with top-left `(x0, y0)` (may be outside the view) and
    /// side `win`: `describe_window` over its part inside the view.
    pub fn label(&self, view: usize, x0: i64, y0: i64, win: u32) -> Result<Description> {
        let v = &self.views[view];
        let (w, h) = (v.gt.width() as i64, v.gt.height() as i64);
        let u0 = x0.clamp(0, w - 1);
        let v0 = y0.clamp(0, h - 1);
        let u1 = (x0 + win as i64).clamp(u0 + 1, w);
        let v1 = (y0 + win as i64).clamp(v0 + 1, h);
        Ok(describe_window(
            &self.scenes[v.scene],
            &v.gt,
            u0 as u32,
            v0 as u32,
            (u1 - u0) as u32,
            (v1 - v0) as u32,
        )?)
    }
}

/// A window to crop: view, top-left (may lie outside), side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// Index into [`ScenePool::views`].
    pub view: usize,
    /// Left column of the window.
    pub x0: i64,
    /// Top row of the window.
    pub y0: i64,
    /// Side in view pixels.
    pub side: u32,
}

/// Sampling of training windows (from `TrainClipConfig`).
#[derive(Clone, Copy, Debug)]
pub struct Sampling {
    /// Smallest side.
    pub window_min: u32,
    /// Largest side.
    pub window_max: u32,
    /// Share centred on an object pixel.
    pub p_object: f32,
    /// Share centred on a non-main part pixel (sides 16..=32 px).
    pub p_part: f32,
    /// Re-draw windows whose description covers less than this share.
    pub min_fraction: f32,
}

/// A window at `centre` (continuous pixel coordinates) with side `side`, top-left rounded as
/// `window_crop` rounds it.
pub fn around(view: usize, cx: f64, cy: f64, side: u32) -> Window {
    Window {
        view,
        x0: (cx - side as f64 / 2.0).round() as i64,
        y0: (cy - side as f64 / 2.0).round() as i64,
        side,
    }
}

impl ScenePool {
    /// Draw one window and its description with `rng` (up to 50 tries for one whose
    /// description covers at least `min_fraction`; the last try is kept otherwise).
    pub fn sample(&self, s: &Sampling, rng: &mut Rng) -> Result<(Window, Description)> {
        let mut last = None;
        for _ in 0..50 {
            let view = rng.index(self.views.len());
            let v = &self.views[view];
            let (w, h) = (v.gt.width(), v.gt.height());
            let mut side =
                s.window_min + rng.index((s.window_max - s.window_min + 1) as usize) as u32;
            let r = rng.f32();
            let centre = if r < s.p_part && !v.part_pixels.is_empty() {
                // small enough for a handle or a cap to cover half of it
                side = 16 + rng.index(17) as u32;
                Some(v.part_pixels[rng.index(v.part_pixels.len())])
            } else if r < s.p_part + s.p_object && !v.object_pixels.is_empty() {
                Some(v.object_pixels[rng.index(v.object_pixels.len())])
            } else {
                None
            };
            let (cx, cy) = match centre {
                Some(i) => ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5),
                None => (
                    rng.range(0.0, w as f32) as f64,
                    rng.range(0.0, h as f32) as f64,
                ),
            };
            let win = around(view, cx, cy, side);
            let d = self.label(view, win.x0, win.y0, win.side)?;
            if d.fraction >= s.min_fraction {
                return Ok((win, d));
            }
            last = Some((win, d));
        }
        last.ok_or_else(|| crate::error::TrainError::Config("empty scene pool".into()))
    }

    /// Crop, resize to `input` and normalise `win` into `dst` (`3 * input * input` values).
    pub fn prepare(&self, win: &Window, input: usize, dst: &mut [f32]) {
        prepare_crop(
            &self.views[win.view].rgb,
            win,
            input,
            &CLIP_MEAN,
            &CLIP_STD,
            dst,
        );
    }
}

/// As the sliding-window encoder: clamped crop, Pillow bicubic resize, CLIP normalisation.
pub fn prepare_crop(
    img: &RgbImage,
    win: &Window,
    input: usize,
    mean: &[f32; 3],
    std: &[f32; 3],
    dst: &mut [f32],
) {
    let crop = crop_clamped(img, win.x0, win.y0, win.side as usize);
    let r = if win.side as usize == input {
        crop
    } else {
        resize_bicubic_pil(&crop, input, input)
    };
    normalize_to_slice(&r, 0, 0, input, input, mean, std, dst);
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn labels_match_describe_window_and_windows_match_the_encoder() {
        let pool = ScenePool::render(&[1000], (3, 3), 2, 96, 1).unwrap();
        assert_eq!(pool.views.len(), 2);
        let v = &pool.views[0];
        // a window partly outside the view is labelled by its inside part
        let d = pool.label(0, -10, -10, 30).unwrap();
        let want = describe_window(&pool.scenes[0], &v.gt, 0, 0, 20, 20).unwrap();
        assert_eq!(d, want);
        // the crop equals the encoder's window_crop of the same cell
        let (i, j, s, side) = (3usize, 5usize, 8usize, 40u32);
        let c = ((s * j) as f64 + 4.0, (s * i) as f64 + 4.0);
        let win = around(0, c.0, c.1, side);
        let a = clipgrasp_encoder::window_crop(&v.rgb, i, j, s, side as usize);
        let b = crop_clamped(&v.rgb, win.x0, win.y0, side as usize);
        assert_eq!(a, b);
        let s = Sampling {
            window_min: 24,
            window_max: 48,
            p_object: 0.5,
            p_part: 0.3,
            min_fraction: 0.35,
        };
        let mut rng = Rng::new(1);
        for _ in 0..20 {
            let (w, d) = pool.sample(&s, &mut rng).unwrap();
            assert!((16..=48).contains(&w.side));
            assert_eq!(d, pool.label(w.view, w.x0, w.y0, w.side).unwrap());
        }
    }
}
