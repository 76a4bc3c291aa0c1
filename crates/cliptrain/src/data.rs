//! Training and evaluation windows from generated scenes.
//!
//! Scenes come from `clipgrasp_synth::generate` and are rendered in memory (no files). A
//! window is cropped as the sliding-window encoder crops it (`crop_clamped`: top-left
//! `round(centre - side/2)`, pixels outside the view repeat the edge), resized to the model
//! input with the Pillow-exact bicubic filter and normalised with CLIP's mean/std; its label
//! is `describe_window` over the part of the window inside the view.
//!
//! A share of the samples are **region crops** instead (`Crop::Region`): the ground-truth mask
//! of an object, of one of its parts, or a piece of the table, cut as the region encoder cuts
//! a proposal (`clipgrasp_encoder::region_crop`: box plus 10 % context, square, at least
//! 16 px, pixels outside the mask blanked white) and labelled `describe_ids` of what it is. The
//! region encoder (`encode --mode regions`) shows the model exactly such crops; a part mask
//! is also the only crop in which a small part (a banana's stem, a chair's legs) is the
//! dominant thing.

use clipgrasp_encoder::preprocess::{normalize_to_slice, CLIP_MEAN, CLIP_STD};
use clipgrasp_encoder::resample::{resize, Filter};
use clipgrasp_encoder::{crop_clamped, region_crop, Region, RegionParams};
use clipgrasp_synth::{
    cameras, describe_ids, describe_window, generate, render_view, Description, SceneGt,
};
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
    /// The ground-truth regions a region crop may show: `(instance, part)` with `part` a
    /// non-main part id, or `None` for the whole object. Only those with at least
    /// [`MIN_REGION_PIXELS`] pixels in the view.
    pub regions: Vec<(u16, Option<u16>)>,
}

/// Smallest mask (pixels of the view) that a region crop is cut from.
pub const MIN_REGION_PIXELS: usize = 6;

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
                        let regions = view_regions(&gt, &vgt);
                        PoolView {
                            scene: k,
                            rgb,
                            gt: vgt,
                            part_pixels,
                            object_pixels,
                            regions,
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

/// What one training sample crops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Crop {
    /// A square window, as the sliding-window encoder cuts it.
    Window(Window),
    /// A ground-truth region of view `view`, as the region encoder cuts a proposal: the
    /// mask of object `instance` (its part `part` alone when given), or, for the table
    /// (`instance` 1), the table pixels inside `window`.
    Region {
        view: usize,
        instance: u16,
        part: Option<u16>,
        /// Table pieces only: the square the table mask is cut to.
        window: Option<Window>,
    },
}

impl Crop {
    /// The view the crop is cut from.
    pub fn view(&self) -> usize {
        match self {
            Crop::Window(w) => w.view,
            Crop::Region { view, .. } => *view,
        }
    }
}

/// The description of a region crop: the part `part` of object `instance`, or the whole
/// object (its main part) when `part` is `None`.
pub fn describe_region(scene: &SceneGt, instance: u16, part: Option<u16>) -> Description {
    let main = || {
        scene
            .object(instance)
            .and_then(|o| o.parts.iter().find(|p| p.main))
            .map_or(0, |p| p.id)
    };
    describe_ids(scene, instance, part.unwrap_or_else(main))
}

/// The `(instance, part)` regions of one view (see [`PoolView::regions`]).
fn view_regions(scene: &SceneGt, view: &ViewGt) -> Vec<(u16, Option<u16>)> {
    let mut counts: std::collections::BTreeMap<(u16, u16), usize> = Default::default();
    let mut per_instance: std::collections::BTreeMap<u16, usize> = Default::default();
    for (&i, &p) in view.instance.iter().zip(&view.part) {
        if i >= 2 {
            *counts.entry((i, p)).or_default() += 1;
            *per_instance.entry(i).or_default() += 1;
        }
    }
    let mut out = Vec::new();
    for (&i, &n) in &per_instance {
        if n >= MIN_REGION_PIXELS {
            out.push((i, None));
        }
    }
    for (&(i, p), &n) in &counts {
        let minor = scene
            .object(i)
            .and_then(|o| o.parts.iter().find(|q| q.id == p))
            .is_some_and(|q| !q.main);
        if minor && n >= MIN_REGION_PIXELS {
            out.push((i, Some(p)));
        }
    }
    out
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
    /// Centre labelling ([`centre_part`]) from this part share of the window; 0: off.
    pub part_centre: f32,
    /// Share of region crops (`Crop::Region`); the shares above split the rest.
    pub p_region: f32,
}

/// Centre labelling: the part at pixel `centre` of `view` when it is a non-main part (a
/// handle, a tail, a stem) and covers at least `min_share` of `win`'s pixels inside the
/// view; its description (`describe_ids`, `fraction` that share). `None` otherwise, and the
/// window is described by its dominant thing (`describe_window`).
///
/// The sliding-window encoder paints each window's embedding at the window's centre, so a
/// window labelled by its centre is what the feature map at that pixel should say. With the
/// dominant-thing label alone, a 24 px window around an airplane's tail or a banana's stem is
/// "a toy airplane" or "the table", and no training window teaches the part there.
pub fn centre_part(
    scene: &SceneGt,
    view: &ViewGt,
    win: Window,
    centre: (u32, u32),
    min_share: f32,
) -> Option<Description> {
    let (w, h) = (view.width(), view.height());
    let (cu, cv) = centre;
    if cu >= w || cv >= h {
        return None;
    }
    let k = (cv * w + cu) as usize;
    let (instance, part) = (view.instance[k], view.part[k]);
    let minor = scene
        .object(instance)
        .and_then(|o| o.parts.iter().find(|p| p.id == part))
        .is_some_and(|p| !p.main);
    if !minor {
        return None;
    }
    let clip = |a: i64, n: u32| a.clamp(0, n as i64) as u32;
    let (u0, u1) = (clip(win.x0, w), clip(win.x0 + win.side as i64, w));
    let (v0, v1) = (clip(win.y0, h), clip(win.y0 + win.side as i64, h));
    let total = ((u1 - u0) * (v1 - v0)) as usize;
    let mut n = 0usize;
    for v in v0..v1 {
        for u in u0..u1 {
            let j = (v * w + u) as usize;
            n += usize::from(view.instance[j] == instance && view.part[j] == part);
        }
    }
    let share = n as f32 / total.max(1) as f32;
    (share >= min_share).then(|| {
        let mut d = describe_ids(scene, instance, part);
        d.fraction = share;
        d
    })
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
    /// Draw one crop and its description with `rng`: a region crop with probability
    /// `p_region` (of an object, a part or a table piece), else a window
    /// ([`ScenePool::sample_window`]).
    pub fn sample(&self, s: &Sampling, rng: &mut Rng) -> Result<(Crop, Description)> {
        if rng.f32() < s.p_region {
            if let Some(r) = self.sample_region(s, rng) {
                return Ok(r);
            }
        }
        let (w, d) = self.sample_window(s, rng)?;
        Ok((Crop::Window(w), d))
    }

    /// A region crop: a part (half of the draws, when the view shows one), a whole object
    /// (most of the rest) or a piece of the table (one in six); `None` when the drawn mask has
    /// fewer than [`MIN_REGION_PIXELS`] pixels (a square with hardly any table in it), and the
    /// caller draws a window instead.
    fn sample_region(&self, s: &Sampling, rng: &mut Rng) -> Option<(Crop, Description)> {
        let view = rng.index(self.views.len());
        let v = &self.views[view];
        let scene = &self.scenes[v.scene];
        let parts: Vec<_> = v.regions.iter().filter(|r| r.1.is_some()).collect();
        let objects: Vec<_> = v.regions.iter().filter(|r| r.1.is_none()).collect();
        let r = rng.f32();
        let (instance, part, window) = if r < 0.5 && !parts.is_empty() {
            let &(i, p) = parts[rng.index(parts.len())];
            (i, p, None)
        } else if r < 0.84 && !objects.is_empty() {
            let &(i, p) = objects[rng.index(objects.len())];
            (i, p, None)
        } else {
            let side = s.window_min + rng.index((s.window_max - s.window_min + 1) as usize) as u32;
            let (w, h) = (v.gt.width() as f32, v.gt.height() as f32);
            let win = around(
                view,
                rng.range(0.0, w) as f64,
                rng.range(0.0, h) as f64,
                side,
            );
            (1, None, Some(win))
        };
        let crop = Crop::Region {
            view,
            instance,
            part,
            window,
        };
        if self.region_pixels(&crop).len() < MIN_REGION_PIXELS {
            return None;
        }
        Some((crop, describe_region(scene, instance, part)))
    }

    /// The pixels (`y * width + x`) of a region crop's mask.
    pub fn region_pixels(&self, crop: &Crop) -> Vec<u32> {
        let Crop::Region {
            view,
            instance,
            part,
            window,
        } = *crop
        else {
            return Vec::new();
        };
        let gt = &self.views[view].gt;
        let w = gt.width() as i64;
        let inside = |k: usize| match window {
            Some(win) => {
                let (x, y) = ((k as i64) % w, (k as i64) / w);
                x >= win.x0
                    && y >= win.y0
                    && x < win.x0 + win.side as i64
                    && y < win.y0 + win.side as i64
            }
            None => true,
        };
        (0..gt.instance.len())
            .filter(|&k| {
                gt.instance[k] == instance && part.is_none_or(|p| gt.part[k] == p) && inside(k)
            })
            .map(|k| k as u32)
            .collect()
    }

    /// Draw one window and its description with `rng` (up to 50 tries for one whose
    /// description covers at least `min_fraction`; the last try is kept otherwise).
    pub fn sample_window(&self, s: &Sampling, rng: &mut Rng) -> Result<(Window, Description)> {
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
            if s.part_centre > 0.0 {
                let centre = (cx.floor() as u32, cy.floor() as u32);
                if let Some(d) =
                    centre_part(&self.scenes[v.scene], &v.gt, win, centre, s.part_centre)
                {
                    return Ok((win, d));
                }
            }
            let d = self.label(view, win.x0, win.y0, win.side)?;
            if d.fraction >= s.min_fraction {
                return Ok((win, d));
            }
            last = Some((win, d));
        }
        last.ok_or_else(|| crate::error::TrainError::Config("empty scene pool".into()))
    }

    /// Crop, resize to `input` and normalise `crop` into `dst` (`3 * input * input` values)
    /// with CLIP's mean and std.
    pub fn prepare(&self, crop: &Crop, input: usize, dst: &mut [f32]) {
        self.prepare_with(crop, input, &CLIP_MEAN, &CLIP_STD, dst);
    }

    /// [`ScenePool::prepare`] with a model's own normalisation.
    pub fn prepare_with(
        &self,
        crop: &Crop,
        input: usize,
        mean: &[f32; 3],
        std: &[f32; 3],
        dst: &mut [f32],
    ) {
        let img = &self.views[crop.view()].rgb;
        match crop {
            Crop::Window(win) => prepare_crop(img, win, input, mean, std, dst),
            Crop::Region { .. } => {
                // context, smallest side and fill as the region encoder's defaults
                let p = RegionParams::default();
                let region = Region::from_pixels(self.region_pixels(crop), img.width(), 1.0);
                let c = region_crop(img, &region, p.context, p.min_side, p.fill);
                let r = if c.width() as usize == input && c.height() as usize == input {
                    c
                } else {
                    resize(&c, input, input, Filter::Bicubic)
                };
                normalize_to_slice(&r, 0, 0, input, input, mean, std, dst);
            }
        }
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
        resize(&crop, input, input, Filter::Bicubic)
    };
    normalize_to_slice(&r, 0, 0, input, input, mean, std, dst);
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn sampling(p_region: f32) -> Sampling {
        Sampling {
            window_min: 24,
            window_max: 48,
            p_object: 0.5,
            p_part: 0.3,
            min_fraction: 0.35,
            part_centre: 0.0,
            p_region,
        }
    }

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
        let s = sampling(0.0);
        let mut rng = Rng::new(1);
        for _ in 0..20 {
            let (w, d) = pool.sample_window(&s, &mut rng).unwrap();
            assert!((16..=48).contains(&w.side));
            assert_eq!(d, pool.label(w.view, w.x0, w.y0, w.side).unwrap());
        }
    }

    #[test]
    fn a_window_centred_on_a_part_is_labelled_by_that_part() {
        let pool = ScenePool::render(&[1000], (3, 3), 1, 64, 1).unwrap();
        let scene = &pool.scenes[0];
        // an object with a non-main part
        let (obj, part, main) = scene
            .objects
            .iter()
            .find_map(|o| {
                let minor = o.parts.iter().find(|p| !p.main)?;
                let main = o.parts.iter().find(|p| p.main)?;
                Some((o.id, minor.id, main.id))
            })
            .unwrap();
        // a hand-made view: all background (instance 0), a 10 x 10 window at (20, 20) with
        // the object's main part on its left half and a 4 x 4 block of the minor part at
        // its centre: 16 of 100 pixels
        let mut gt = pool.views[0].gt.clone();
        let w = gt.width();
        gt.instance.fill(0);
        gt.part.fill(0);
        let set = |gt: &mut ViewGt, u: u32, v: u32, p: u16| {
            let k = (v * w + u) as usize;
            gt.instance[k] = obj;
            gt.part[k] = p;
        };
        for v in 20..30 {
            for u in 20..25 {
                set(&mut gt, u, v, main);
            }
        }
        for v in 23..27 {
            for u in 23..27 {
                set(&mut gt, u, v, part);
            }
        }
        let win = Window {
            view: 0,
            x0: 20,
            y0: 20,
            side: 10,
        };
        let d = centre_part(scene, &gt, win, (25, 25), 0.15).unwrap();
        assert_eq!(d.part_id, part);
        assert_eq!(d.instance, obj);
        assert!((d.fraction - 0.16).abs() < 1e-6, "{}", d.fraction);
        assert_eq!(d.text, describe_ids(scene, obj, part).text);
        // the part covers less than asked
        assert!(centre_part(scene, &gt, win, (25, 25), 0.17).is_none());
        // the centre on the main part, on the background, outside the view
        assert!(centre_part(scene, &gt, win, (21, 21), 0.01).is_none());
        assert!(centre_part(scene, &gt, win, (29, 20), 0.01).is_none());
        assert!(centre_part(scene, &gt, win, (w, 0), 0.01).is_none());
        // a window partly outside the view counts its pixels inside the view only: a 2 x 2
        // block at the corner, a window of side 8 from (-4, -4): 4 of 4 x 4
        set(&mut gt, 0, 0, part);
        set(&mut gt, 1, 0, part);
        set(&mut gt, 0, 1, part);
        set(&mut gt, 1, 1, part);
        let corner = Window {
            view: 0,
            x0: -4,
            y0: -4,
            side: 8,
        };
        let d = centre_part(scene, &gt, corner, (0, 0), 0.25).unwrap();
        assert!((d.fraction - 0.25).abs() < 1e-6, "{}", d.fraction);
    }

    #[test]
    fn region_crops_cut_ground_truth_masks_as_the_region_encoder_does() {
        let pool = ScenePool::render(&[1000, 1001], (4, 4), 2, 128, 1).unwrap();
        let s = sampling(1.0);
        let mut rng = Rng::new(3);
        let (mut parts, mut objects, mut table) = (0, 0, 0);
        let (mut corners, mut white_corners, mut fallbacks) = (0usize, 0usize, 0usize);
        for _ in 0..200 {
            let (crop, d) = pool.sample(&s, &mut rng).unwrap();
            let Crop::Region {
                view,
                instance,
                part,
                window,
            } = crop
            else {
                // a table piece with too few table pixels falls back to a window
                fallbacks += 1;
                continue;
            };
            let v = &pool.views[view];
            let px = pool.region_pixels(&crop);
            assert!(px.len() >= MIN_REGION_PIXELS);
            // every mask pixel is what the label says
            for &k in &px {
                assert_eq!(v.gt.instance[k as usize], instance);
                if let Some(p) = part {
                    assert_eq!(v.gt.part[k as usize], p);
                }
            }
            match (instance, part) {
                (1, None) => {
                    table += 1;
                    assert!(window.is_some());
                    assert_eq!(d.text, "the table");
                }
                (_, Some(_)) => {
                    parts += 1;
                    assert_eq!(d.target, clipgrasp_synth::Target::Part, "{}", d.text);
                    assert_eq!(d.instance, instance);
                }
                (_, None) => {
                    objects += 1;
                    assert_eq!(d.target, clipgrasp_synth::Target::Object, "{}", d.text);
                }
            }
            // outside the mask the crop is white, as region_crop blanks it (the corner lies
            // outside the box of an object or part; resizing may blend in a mask pixel)
            let mut dst = vec![0f32; 3 * 32 * 32];
            pool.prepare(&crop, 32, &mut dst);
            let white = (1.0 - CLIP_MEAN[0]) / CLIP_STD[0];
            if instance >= 2 {
                corners += 1;
                white_corners += usize::from((dst[0] - white).abs() < 0.15);
            }
        }
        assert!(
            white_corners * 10 >= corners * 9,
            "{white_corners} of {corners}"
        );
        assert!(
            fallbacks <= 20,
            "{fallbacks} of 200 draws fell back to windows"
        );
        // parts about half, the table about one draw in six
        assert!(
            parts > 60 && objects > 40 && table > 10,
            "{parts} {objects} {table}"
        );
    }
}
