//! The encoding stage: per-pixel CLIP feature maps of every frame of a dataset, as the
//! paper's sliding-window "CLIP feature encoder" ([`EncodeMode::Window`]), dense MaskCLIP
//! ([`EncodeMode::Dense`]), or from the ground truth of a generated scene
//! ([`EncodeMode::Oracle`]). Maps are cached as f16 safetensors keyed by image content +
//! model + mode + settings (done frames are skipped on a rerun), and listed in the folder's
//! `index.json` ([`clipgrasp_encoder::FeatureIndex`]). Also [`heatmap2d`], the paper's
//! window-size comparison (Fig. 3).
//!
//! Oracle maps isolate the 3D part of the pipeline from the encoder's quality: cell `(i, j)`
//! on the stride grid gets the description of what its centre pixel shows
//! (`clipgrasp_synth::describe_pixel`), and its feature is the normalised mean of the text
//! embeddings of that description's phrasings ("a red mug", "the red mug", "a mug", "a red
//! object"), so that a class, a colour + class and a colour-alone query all find it.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use clipgrasp_core::Progress;
use clipgrasp_encoder::{
    cache_file_name, heatmap_overlay, load_feature_map, save_feature_levels, save_feature_map,
    save_region_features, sha256_hex, side_by_side, Clip, DenseParams, FeatureIndex, FeatureMap,
    Felzenszwalb, FelzenszwalbParams, IndexFrame, LevelInfo, RegionParams, RegionProposer,
    SamParams, SamProposer, WindowParams, FEATURE_FORMAT, GRID_DOC,
};
use clipgrasp_synth::{describe_pixel, read_scene, read_view};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::error::{create_dir, invalid, read, PipelineError, Result};

/// How feature maps are made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EncodeMode {
    /// Sliding window (the paper): one CLIP forward per grid cell.
    Window,
    /// MaskCLIP dense features: one forward per image.
    Dense,
    /// Ground truth of a generated scene: the text embeddings of each cell's description.
    Oracle,
    /// Region proposals (several levels): each region encoded once, painted on its pixels.
    Regions,
}

impl EncodeMode {
    /// The name written in `index.json` and the cache key.
    pub fn name(self) -> &'static str {
        match self {
            EncodeMode::Window => "window",
            EncodeMode::Dense => "dense",
            EncodeMode::Oracle => "oracle",
            EncodeMode::Regions => "regions",
        }
    }
}

/// What to encode and how.
#[derive(Clone, Debug)]
pub struct EncodeOptions {
    /// Dataset `transforms.json` (Blender or nerfstudio); window and dense modes.
    pub data: Option<PathBuf>,
    /// Generated scene folder (with `scene.json`); oracle mode, every view is encoded.
    pub scene: Option<PathBuf>,
    /// Model folder (Hugging Face layout) or hub id.
    pub model: String,
    pub mode: EncodeMode,
    /// Window mode: window sides, stride, batch, input size. Oracle mode: the stride.
    pub window: WindowParams,
    /// Dense mode.
    pub dense: DenseParams,
    /// Regions mode: crops and the sampling grid.
    pub regions: RegionParams,
    /// Regions mode: who proposes the regions.
    pub proposer: Proposer,
    /// Output folder (feature files + `index.json`).
    pub out: PathBuf,
}

/// The region proposer of regions mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Proposer {
    /// Graph segmentation at several scales (weight-free, the default).
    Felzenszwalb(FelzenszwalbParams),
    /// Segment Anything from a weights file, its three multimask outputs as levels.
    Sam(SamParams),
}

impl Default for Proposer {
    fn default() -> Self {
        Proposer::Felzenszwalb(FelzenszwalbParams::default())
    }
}

impl Proposer {
    fn build(&self) -> Result<Box<dyn RegionProposer>> {
        Ok(match self {
            Proposer::Felzenszwalb(p) => Box::new(Felzenszwalb { params: p.clone() }),
            Proposer::Sam(p) => Box::new(SamProposer::load(p)?),
        })
    }
}

/// What [`encode`] did.
#[derive(Clone, Debug)]
pub struct EncodeOutcome {
    /// The folder's `index.json`.
    pub index: PathBuf,
    pub frames: usize,
    /// Frames whose maps were computed now (the others were cached).
    pub encoded: usize,
}

/// Decodes an image with alpha composited on white (the NeRF-synthetic convention).
pub fn load_on_white(path: &Path) -> Result<RgbImage> {
    let img = image::open(path).map_err(|cause| PipelineError::Image {
        path: path.to_path_buf(),
        cause,
    })?;
    if !img.color().has_alpha() {
        return Ok(img.to_rgb8());
    }
    let rgba = img.to_rgba8();
    Ok(RgbImage::from_fn(rgba.width(), rgba.height(), |x, y| {
        let p = rgba.get_pixel(x, y).0;
        let a = p[3] as u32;
        let c = |v: u8| ((v as u32 * a + 255 * (255 - a) + 127) / 255) as u8;
        image::Rgb([c(p[0]), c(p[1]), c(p[2])])
    }))
}

/// Metadata stored in every feature file.
fn file_meta(
    model: &str,
    mode: EncodeMode,
    settings: &str,
    sha: &str,
    image: &Path,
) -> HashMap<String, String> {
    [
        ("model", model.to_string()),
        ("mode", mode.name().to_string()),
        ("settings", settings.to_string()),
        ("image_sha256", sha.to_string()),
        ("image", image.display().to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// Encodes every frame (see the module header); returns where the index went.
pub fn encode(o: &EncodeOptions, progress: &dyn Progress) -> Result<EncodeOutcome> {
    if o.mode == EncodeMode::Oracle {
        return encode_oracle(o, progress);
    }
    let Some(data) = o.data.as_deref() else {
        return Err(invalid!(
            "--data <transforms.json> is required in {} mode (--scene is for oracle mode)",
            o.mode.name()
        ));
    };
    let frames: Vec<(String, PathBuf)> = clipgrasp_data::load_transforms(data)?
        .frames
        .into_iter()
        .map(|f| (f.file_path, f.image_path))
        .collect();
    if let Some((_, p)) = frames.iter().find(|(_, p)| !p.is_file()) {
        return Err(invalid!("frame image {} does not exist", p.display()));
    }
    let wp = &o.window;
    match o.mode {
        EncodeMode::Window if wp.stride == 0 || wp.batch == 0 || wp.windows().contains(&0) => {
            return Err(invalid!(
                "--window/--scales, --stride and --batch must be > 0"
            ));
        }
        EncodeMode::Dense if o.dense.size == 0 => {
            return Err(invalid!("--dense-size must be > 0"));
        }
        EncodeMode::Regions if o.regions.stride == 0 || o.regions.batch == 0 => {
            return Err(invalid!("--stride and --batch must be > 0"));
        }
        _ => {}
    }
    let proposer = match o.mode {
        EncodeMode::Regions => Some(o.proposer.build()?),
        _ => None,
    };
    let settings = match o.mode {
        EncodeMode::Window => serde_json::to_value(wp),
        EncodeMode::Regions => serde_json::to_value(serde_json::json!({
            "regions": &o.regions,
            "proposer": &o.proposer,
        })),
        _ => serde_json::to_value(&o.dense),
    }
    .map_err(|e| invalid!("settings: {e}"))?;
    let levels: Vec<LevelInfo> = match (o.mode, &proposer) {
        (EncodeMode::Regions, Some(p)) => p.levels(),
        (EncodeMode::Window, _) if wp.level_count() > 1 => wp
            .windows()
            .iter()
            .map(|w| LevelInfo {
                name: format!("window-{w}"),
                description: format!("{w} px windows"),
            })
            .collect(),
        _ => Vec::new(),
    };
    let settings_s = settings.to_string();
    let clip = Clip::load(&o.model)?;
    create_dir(&o.out)?;

    // The cache key names the weights by their content, not by where they lie: new weights
    // in the same folder (a newer bundled model written into a demo's folder) are encoded
    // again, and a demo folder that was moved (its model folder with it) still hits its
    // cache. An in-memory model has no weights file: its id is the key. The crops'
    // normalisation (`preprocessor_config.json`'s mean and std) is part of the key too, so two
    // folders with the same weights but other preprocessing do not share maps.
    let weights_key = match &clip.weights_sha256 {
        Some(h) => format!("sha256:{h}"),
        None => clip.model_id.clone(),
    };
    let model_key = format!(
        "{weights_key}|mean {:?}|std {:?}",
        clip.preprocess.mean, clip.preprocess.std
    );
    // Hash every frame first: the progress bar counts only the work left.
    let mut todo = Vec::new();
    let mut index_frames = Vec::new();
    for (fp, p) in &frames {
        let sha = sha256_hex(&read(p)?);
        let name = cache_file_name(&sha, &model_key, o.mode.name(), &settings_s);
        let dst = o.out.join(&name);
        let done = dst.is_file()
            && load_feature_map(&dst)
                .map(|l| l.meta.get("image_sha256") == Some(&sha))
                .unwrap_or(false);
        if !done {
            todo.push((p.clone(), sha.clone(), dst));
        }
        index_frames.push(IndexFrame {
            file_path: fp.clone(),
            image: p.clone(),
            features: name,
            sha256: sha,
        });
    }
    progress.log(&format!(
        "{} frames, {} cached, {} to encode ({} mode)",
        frames.len(),
        frames.len() - todo.len(),
        todo.len(),
        o.mode.name()
    ));
    let (total, unit) = match o.mode {
        EncodeMode::Regions => (todo.len() as u64, "images"),
        EncodeMode::Window => {
            let mut n = 0u64;
            for (p, _, _) in &todo {
                let (w, h) = image::image_dimensions(p).map_err(|cause| PipelineError::Image {
                    path: p.clone(),
                    cause,
                })?;
                n += ((w as usize / wp.stride) * (h as usize / wp.stride) * wp.windows().len())
                    as u64;
            }
            (n, "crops")
        }
        _ => (todo.len() as u64, "images"),
    };
    progress.begin("encoding", total, unit);
    let mut regions_total = 0usize;
    for (done, (p, sha, dst)) in todo.iter().enumerate() {
        let img = load_on_white(p)?;
        let meta = file_meta(&clip.model_id, o.mode, &settings_s, sha, p);
        match (o.mode, &proposer) {
            (EncodeMode::Regions, Some(prop)) => {
                let levels = prop.propose(&img)?;
                let rf =
                    clip.region_features(&img, &levels, &o.regions, &clipgrasp_core::Silent)?;
                progress.advance(1);
                regions_total += rf.rows();
                progress.status(&format!(
                    "{}/{} images, {:.0} regions encoded per image",
                    done + 1,
                    todo.len(),
                    regions_total as f64 / (done + 1) as f64
                ));
                save_region_features(dst, &rf, &meta)?;
            }
            (EncodeMode::Window, _) if wp.level_count() > 1 => {
                let maps = clip.window_levels(&img, wp, progress)?;
                save_feature_levels(dst, &maps, &meta)?;
            }
            (EncodeMode::Window, _) => {
                let fm = clip.window_features(&img, wp, progress)?;
                save_feature_map(dst, &fm, &meta)?;
            }
            _ => {
                let f = clip.dense_features(&img, &o.dense)?;
                progress.advance(1);
                save_feature_map(dst, &f, &meta)?;
            }
        }
    }
    progress.end();
    if o.mode == EncodeMode::Regions && !todo.is_empty() {
        progress.log(&format!(
            "{regions_total} regions encoded in {} images ({:.0} per image, {} levels)",
            todo.len(),
            regions_total as f64 / todo.len() as f64,
            levels.len()
        ));
    }
    let index = FeatureIndex {
        format: FEATURE_FORMAT.into(),
        model: clip.model_id.clone(),
        model_sha256: clip.weights_sha256.clone(),
        mode: o.mode.name().into(),
        settings,
        dim: clip.model.dim(),
        grid: GRID_DOC.into(),
        data: data.to_path_buf(),
        descriptions: None,
        levels,
        frames: index_frames,
    };
    Ok(EncodeOutcome {
        index: index.write(&o.out)?,
        frames: frames.len(),
        encoded: todo.len(),
    })
}

/// Oracle mode (see the module header): every view of the generated scene `o.scene`.
fn encode_oracle(o: &EncodeOptions, progress: &dyn Progress) -> Result<EncodeOutcome> {
    let Some(scene_dir) = o.scene.as_deref() else {
        return Err(invalid!(
            "--mode oracle needs --scene <generated scene folder>"
        ));
    };
    let stride = o.window.stride;
    if stride == 0 {
        return Err(invalid!("--stride must be > 0"));
    }
    let gt = read_scene(scene_dir)?;
    if gt.views.is_empty() {
        return Err(invalid!("{}: the scene has no views", scene_dir.display()));
    }
    let model_id = match Path::new(&o.model).canonicalize() {
        Ok(p) if p.is_dir() => p.display().to_string(),
        _ => o.model.clone(),
    };
    let clip = Clip::load(&o.model)?;
    create_dir(&o.out)?;
    let settings = serde_json::json!({ "stride": stride });
    let settings_s = settings.to_string();
    let mut cache: HashMap<(u16, u16), Vec<f32>> = HashMap::new();
    let mut texts: HashMap<String, Vec<f32>> = HashMap::new();
    let dim = clip.model.dim();
    let mut index_frames = Vec::new();
    progress.begin("encoding", gt.views.len() as u64, "views");
    for (k, entry) in gt.views.iter().enumerate() {
        let view = read_view(scene_dir, &gt, k)?;
        let img_path = scene_dir.join(&entry.rgb);
        let sha = sha256_hex(&read(&img_path)?);
        let (w, h) = (view.width() as usize, view.height() as usize);
        let (gw, gh) = (w / stride, h / stride);
        if gw == 0 || gh == 0 {
            return Err(invalid!(
                "--stride {stride} is larger than the {w}x{h} views"
            ));
        }
        let mut data = Vec::with_capacity(gw * gh * dim);
        for i in 0..gh {
            for j in 0..gw {
                let u = ((j as f32 + 0.5) * stride as f32) as u32;
                let v = ((i as f32 + 0.5) * stride as f32) as u32;
                let kpx = (v as usize) * w + u as usize;
                let key = (view.instance[kpx], view.part[kpx]);
                if let std::collections::hash_map::Entry::Vacant(slot) = cache.entry(key) {
                    let d = describe_pixel(&gt, &view, u, v)?;
                    let mut mean = vec![0.0f32; dim];
                    for t in &d.phrasings {
                        if !texts.contains_key(t) {
                            let (_, e) = clip.embed_text(t)?;
                            texts.insert(t.clone(), e);
                        }
                        for (m, x) in mean.iter_mut().zip(&texts[t]) {
                            *m += x;
                        }
                    }
                    let n = mean.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
                    mean.iter_mut().for_each(|x| *x /= n);
                    slot.insert(mean);
                }
                data.extend_from_slice(&cache[&key]);
            }
        }
        let fm = FeatureMap {
            h: gh,
            w: gw,
            dim,
            data,
            image_width: w,
            image_height: h,
            cell_w: stride as f32,
            cell_h: stride as f32,
        };
        let name = cache_file_name(&sha, &model_id, "oracle", &settings_s);
        let meta = file_meta(&model_id, EncodeMode::Oracle, &settings_s, &sha, &img_path);
        save_feature_map(&o.out.join(&name), &fm, &meta)?;
        index_frames.push(IndexFrame {
            file_path: entry.rgb.clone(),
            image: img_path,
            features: name,
            sha256: sha,
        });
        progress.advance(1);
    }
    progress.end();
    progress.log(&format!(
        "{} views, {} distinct descriptions, {} phrasings embedded",
        gt.views.len(),
        cache.len(),
        texts.len()
    ));
    let index = FeatureIndex {
        format: FEATURE_FORMAT.into(),
        model: model_id,
        model_sha256: clip.weights_sha256.clone(),
        mode: "oracle".into(),
        settings,
        dim,
        grid: GRID_DOC.into(),
        data: scene_dir.join("transforms.json"),
        descriptions: Some(texts.len()),
        levels: Vec::new(),
        frames: index_frames,
    };
    Ok(EncodeOutcome {
        index: index.write(&o.out)?,
        frames: gt.views.len(),
        encoded: gt.views.len(),
    })
}

/// The window-size comparison of one image for one text (the paper's Fig. 3): the image and
/// one relevancy overlay per window side, side by side, written as a PNG to `out`.
pub fn heatmap2d(
    model: &str,
    image: &Path,
    windows: &[usize],
    stride: usize,
    text: &str,
    out: &Path,
) -> Result<()> {
    if text.trim().is_empty() {
        return Err(invalid!("empty text: nothing to encode"));
    }
    if windows.is_empty() || windows.contains(&0) || stride == 0 {
        return Err(invalid!("--windows and --stride must be > 0"));
    }
    let img = clipgrasp_encoder::preprocess::load_rgb(image)?;
    let clip = Clip::load(model)?;
    let (_, te) = clip.embed_text(text)?;
    let mut panels = vec![img.clone()];
    for &w in windows {
        let wp = WindowParams {
            window: w,
            stride,
            ..WindowParams::default()
        };
        let fm = clip.window_features(&img, &wp, &clipgrasp_core::Silent)?;
        panels.push(heatmap_overlay(&img, &fm, &te));
    }
    crate::render::save_png(&side_by_side(&panels), out)
}
