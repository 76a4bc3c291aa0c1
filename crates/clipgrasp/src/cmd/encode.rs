//! `clipgrasp encode`: per-pixel CLIP feature maps of every frame of a dataset (the paper's
//! sliding-window "CLIP feature encoder", or dense MaskCLIP), cached as f16 safetensors keyed
//! by image content + model + mode + settings (done frames are skipped on a rerun), plus an
//! `index.json`; and `clipgrasp heatmap2d`: the paper's window-size comparison (Fig. 3).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use clipgrasp_encoder::cache::{cache_file_name, sha256_hex, write_atomic};
use clipgrasp_encoder::features::DenseParams;
use clipgrasp_encoder::heatmap::{heatmap_overlay, side_by_side};
use clipgrasp_encoder::preprocess::load_rgb;
use clipgrasp_encoder::{load_feature_map, save_feature_map, Clip, WindowParams};
use image::RgbImage;
use indicatif::{ProgressBar, ProgressStyle};

/// Encoder mode.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum Mode {
    /// Sliding window (the paper): one CLIP forward per grid cell.
    Window,
    /// MaskCLIP dense features: one forward per image.
    Dense,
    /// Ground truth of a generated scene (`--scene`): each cell gets the normalised mean of
    /// the text embeddings of its ground-truth description's phrasings.
    Oracle,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Window => "window",
            Mode::Dense => "dense",
            Mode::Oracle => "oracle",
        }
    }
}

/// `clipgrasp encode`
#[derive(Args, Debug)]
pub struct EncodeArgs {
    /// Dataset `transforms.json` (Blender or nerfstudio layout); window and dense modes.
    #[arg(long, required_unless_present = "scene")]
    pub data: Option<PathBuf>,
    /// Generated scene folder (with `scene.json`); oracle mode, every view is encoded.
    #[arg(long, conflicts_with = "data")]
    pub scene: Option<PathBuf>,
    /// Model folder (HF layout) or hub id.
    #[arg(long)]
    pub model: String,
    /// window (paper), dense (MaskCLIP) or oracle (ground truth of a generated scene).
    #[arg(long, value_enum, default_value = "window")]
    pub mode: Mode,
    /// Window side in pixels.
    #[arg(long, default_value_t = 40)]
    pub window: usize,
    /// Grid stride in pixels.
    #[arg(long, default_value_t = 8)]
    pub stride: usize,
    /// Multi-scale window sides, comma separated (overrides --window).
    #[arg(long, value_delimiter = ',')]
    pub scales: Vec<usize>,
    /// Crops per forward pass.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Network input side per crop (default: the model's image_size).
    #[arg(long)]
    pub input_size: Option<usize>,
    /// Dense mode: shortest side of the network input.
    #[arg(long, default_value_t = 448)]
    pub dense_size: usize,
    /// Output folder (feature files + index.json).
    #[arg(long)]
    pub out: PathBuf,
}

/// Frame image paths of a Blender or nerfstudio `transforms.json`, relative to its folder.
/// Blender `file_path`s have no extension: `.png` is appended when the path as given is not a
/// file. (Private stop-gap until the dataset crate's loader is used.)
/// `(file_path as written, resolved image path)` of every frame of a transforms file.
fn frame_paths(data: &Path) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let ds = clipgrasp_data::load_transforms(data)?;
    Ok(ds
        .frames
        .into_iter()
        .map(|f| (f.file_path, f.image_path))
        .collect())
}

/// Decode with alpha composited on white (the NeRF-synthetic convention).
pub(crate) fn load_on_white(path: &Path) -> anyhow::Result<RgbImage> {
    let img =
        image::open(path).with_context(|| format!("{}: cannot read image", path.display()))?;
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

pub fn run_encode(a: EncodeArgs) -> anyhow::Result<()> {
    if a.mode == Mode::Oracle {
        return super::oracle::run(&a);
    }
    let Some(data) = a.data.clone() else {
        bail!(
            "--data <transforms.json> is required in {} mode (--scene is for oracle mode)",
            a.mode.name()
        );
    };
    let frames = frame_paths(&data)?;
    for (_, p) in &frames {
        if !p.is_file() {
            bail!("frame image {} does not exist", p.display());
        }
    }
    let wp = WindowParams {
        window: a.window,
        stride: a.stride,
        scales: a.scales.clone(),
        batch: a.batch,
        input_size: a.input_size,
    };
    let dp = DenseParams { size: a.dense_size };
    if a.mode == Mode::Window && (a.stride == 0 || a.batch == 0 || wp.windows().contains(&0)) {
        bail!("--window/--scales, --stride and --batch must be > 0");
    }
    if a.mode == Mode::Dense && a.dense_size == 0 {
        bail!("--dense-size must be > 0");
    }
    let settings = match a.mode {
        Mode::Window => serde_json::to_value(&wp)?,
        Mode::Dense | Mode::Oracle => serde_json::to_value(&dp)?,
    };
    let settings_s = settings.to_string();
    let clip = Clip::load(&a.model).with_context(|| format!("loading CLIP from {}", a.model))?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    // hash every frame first: the progress bar counts only the work left
    let mut todo = Vec::new();
    let mut index_frames = Vec::new();
    for (fp, p) in &frames {
        let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
        let sha = sha256_hex(&bytes);
        let name = cache_file_name(&sha, &clip.model_id, a.mode.name(), &settings_s);
        let dst = a.out.join(&name);
        let done = dst.is_file()
            && load_feature_map(&dst)
                .map(|l| l.meta.get("image_sha256") == Some(&sha))
                .unwrap_or(false);
        if !done {
            todo.push((p.clone(), sha.clone(), dst.clone()));
        }
        index_frames.push(serde_json::json!({
            "file_path": fp, "image": p.display().to_string(), "features": name, "sha256": sha,
        }));
    }
    tracing::info!(
        "{} frames, {} cached, {} to encode ({} mode)",
        frames.len(),
        frames.len() - todo.len(),
        todo.len(),
        a.mode.name()
    );
    let imgs_wh: Vec<(u32, u32)> = todo
        .iter()
        .map(|(p, _, _)| image::image_dimensions(p).with_context(|| format!("{}", p.display())))
        .collect::<anyhow::Result<_>>()?;
    let total: u64 = match a.mode {
        Mode::Window => imgs_wh
            .iter()
            .map(|&(w, h)| {
                ((w as usize / a.stride) * (h as usize / a.stride) * wp.windows().len()) as u64
            })
            .sum(),
        Mode::Dense | Mode::Oracle => todo.len() as u64,
    };
    let pb = ProgressBar::new(total);
    pb.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}, {per_sec}]",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_message(if a.mode == Mode::Window {
        "crops"
    } else {
        "images"
    });
    for (p, sha, dst) in &todo {
        let img = load_on_white(p)?;
        let fm = match a.mode {
            Mode::Window => clip.window_features(&img, &wp, Some(&pb))?,
            Mode::Dense | Mode::Oracle => {
                let f = clip.dense_features(&img, &dp)?;
                pb.inc(1);
                f
            }
        };
        let mut meta = HashMap::new();
        meta.insert("model".to_string(), clip.model_id.clone());
        meta.insert("mode".to_string(), a.mode.name().to_string());
        meta.insert("settings".to_string(), settings_s.clone());
        meta.insert("image_sha256".to_string(), sha.clone());
        meta.insert("image".to_string(), p.display().to_string());
        save_feature_map(dst, &fm, &meta)?;
    }
    pb.finish_and_clear();
    let index = serde_json::json!({
        "format": clipgrasp_encoder::cache::FORMAT,
        "model": clip.model_id,
        "mode": a.mode.name(),
        "settings": settings,
        "dim": clip.model.dim(),
        "grid": "feature cell (i, j) (row, column) of a file is centred at pixel \
                 ((j + 0.5) * cell_w, (i + 0.5) * cell_h); cell_w, cell_h in each file's metadata \
                 (window mode: cell = stride)",
        "data": data.display().to_string(),
        "frames": index_frames,
    });
    write_atomic(
        &a.out.join("index.json"),
        serde_json::to_string_pretty(&index)?.as_bytes(),
    )?;
    println!("{}", a.out.join("index.json").display());
    Ok(())
}

/// `clipgrasp heatmap2d`
#[derive(Args, Debug)]
pub struct Heatmap2dArgs {
    /// Model folder (HF layout) or hub id.
    #[arg(long)]
    pub model: String,
    /// Image to encode.
    #[arg(long)]
    pub image: PathBuf,
    /// Window sides to compare, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "20,30,40,50")]
    pub windows: Vec<usize>,
    /// Grid stride in pixels.
    #[arg(long, default_value_t = 8)]
    pub stride: usize,
    /// The text query.
    pub text: String,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run_heatmap2d(a: Heatmap2dArgs) -> anyhow::Result<()> {
    if a.text.trim().is_empty() {
        bail!("empty text: nothing to encode");
    }
    if a.windows.is_empty() || a.windows.contains(&0) || a.stride == 0 {
        bail!("--windows and --stride must be > 0");
    }
    let img = load_rgb(&a.image)?;
    let clip = Clip::load(&a.model).with_context(|| format!("loading CLIP from {}", a.model))?;
    let (_, te) = clip.embed_text(&a.text)?;
    let mut panels = vec![img.clone()];
    for &w in &a.windows {
        let wp = WindowParams {
            window: w,
            stride: a.stride,
            ..WindowParams::default()
        };
        let fm = clip.window_features(&img, &wp, None)?;
        panels.push(heatmap_overlay(&img, &fm, &te));
    }
    let out = side_by_side(&panels);
    let mut buf = std::io::Cursor::new(Vec::new());
    out.write_to(&mut buf, image::ImageFormat::Png)?;
    write_atomic(&a.out, buf.get_ref())?;
    println!("{}", a.out.display());
    Ok(())
}
