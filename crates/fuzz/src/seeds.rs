//! Seed corpora: valid files of every parsed format, generated in code with the project's own
//! writers where there is one (a generated scene, COLMAP models, feature files, a planned
//! grasp), so that mutation starts from inputs that pass every check.

use std::collections::HashMap;
use std::path::Path;

use clipgrasp_core::Silent;
use clipgrasp_grasp::nalgebra::{self, Isometry3, Translation3, UnitQuaternion, Vector3};
use safetensors::{tensor::TensorView, Dtype};
use serde_json::json;

use crate::input::{FileInput, Input};

type Res<T> = Result<T, String>;

fn err<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> String + '_ {
    move |e| format!("{what}: {e}")
}

fn json_file(name: &str, v: &serde_json::Value) -> FileInput {
    FileInput::new(name, serde_json::to_vec_pretty(v).unwrap_or_default())
}

fn json_input(name: &str, v: &serde_json::Value) -> Input {
    Input {
        files: vec![json_file(name, v)],
    }
}

/// A tiny generated scene (16 px, 3 views, 2 objects) in `dir`; returns the folder.
pub(crate) fn synth_scene(dir: &Path) -> Res<std::path::PathBuf> {
    let out = dir.join("scene");
    let cfg = clipgrasp_synth::SynthConfig {
        seed: 3,
        objects: 2,
        views: 3,
        size: 16,
        samples_per_pixel: 1,
        ..Default::default()
    };
    clipgrasp_synth::write_dataset(&cfg, &out, true, &Silent).map_err(err("synth scene"))?;
    Ok(out)
}

/// The transforms file of a folder (`transforms.json` or `transforms_train.json`).
fn transforms_in(dir: &Path) -> Res<std::path::PathBuf> {
    ["transforms.json", "transforms_train.json"]
        .iter()
        .map(|n| dir.join(n))
        .find(|p| p.is_file())
        .ok_or_else(|| format!("{}: no transforms file", dir.display()))
}

/// A `transforms.json` bundle: the file and every image it names.
fn transforms_bundle(json_path: &Path) -> Res<Input> {
    let text = std::fs::read_to_string(json_path).map_err(err("transforms"))?;
    let root = json_path.parent().unwrap_or(Path::new("."));
    let ds = clipgrasp_data::load_transforms(json_path).map_err(err("seed transforms"))?;
    let mut files = vec![FileInput::new("transforms.json", text)];
    for f in &ds.frames {
        let rel = f
            .image_path
            .strip_prefix(root)
            .map_err(err("image outside the dataset"))?;
        let bytes = std::fs::read(&f.image_path).map_err(err("seed image"))?;
        files.push(FileInput::new(
            rel.to_string_lossy().replace('\\', "/"),
            bytes,
        ));
    }
    Ok(Input { files })
}

fn rgba_png(w: u32, h: u32, seed: u8) -> Res<Vec<u8>> {
    let img = image::RgbaImage::from_fn(w, h, |x, y| {
        image::Rgba([
            (x * 31) as u8 ^ seed,
            (y * 17) as u8,
            seed,
            if (x + y) % 3 == 0 { 0 } else { 255 },
        ])
    });
    encode(
        image::DynamicImage::ImageRgba8(img),
        image::ImageFormat::Png,
    )
}

fn encode(img: image::DynamicImage, f: image::ImageFormat) -> Res<Vec<u8>> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, f)
        .map_err(err("encode seed image"))?;
    Ok(out.into_inner())
}

/// Blender (a generated scene) and nerfstudio (per-frame intrinsics, distortion, a JPEG).
pub(crate) fn transforms(dir: &Path) -> Res<Vec<Input>> {
    let scene = synth_scene(dir)?;
    let blender = transforms_bundle(&transforms_in(&scene)?)?;
    let ns = dir.join("nerfstudio");
    std::fs::create_dir_all(ns.join("images")).map_err(err("seed folder"))?;
    let rows = |tx: f32| {
        json!([
            [1.0, 0.0, 0.0, tx],
            [0.0, 0.0, -1.0, -3.0],
            [0.0, 1.0, 0.0, 0.5],
            [0.0, 0.0, 0.0, 1.0]
        ])
    };
    let j = json!({
        "camera_model": "OPENCV",
        "fl_x": 10.0, "fl_y": 10.5, "cx": 6.0, "cy": 4.0, "w": 12, "h": 8,
        "k1": 0.01, "k2": -0.001, "p1": 0.0005, "p2": 0.0,
        "scene_aabb": [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]],
        "frames": [
            {"file_path": "images/frame_00001.png", "transform_matrix": rows(0.0)},
            {"file_path": "images/frame_00002.jpg", "transform_matrix": rows(0.2),
             "fl_x": 11.0, "w": 12, "h": 8},
        ]
    });
    std::fs::write(ns.join("images/frame_00001.png"), rgba_png(12, 8, 1)?)
        .map_err(err("seed image"))?;
    let jpg = image::DynamicImage::ImageRgba8(image::RgbaImage::from_pixel(
        12,
        8,
        image::Rgba([200, 30, 60, 255]),
    ))
    .to_rgb8();
    std::fs::write(
        ns.join("images/frame_00002.jpg"),
        encode(jpg.into(), image::ImageFormat::Jpeg)?,
    )
    .map_err(err("seed image"))?;
    std::fs::write(ns.join("transforms.json"), j.to_string()).map_err(err("seed"))?;
    Ok(vec![
        blender,
        transforms_bundle(&ns.join("transforms.json"))?,
    ])
}

/// PNGs (RGBA, RGB, 16-bit grey, a generated render) and a JPEG.
pub(crate) fn images(_dir: &Path) -> Res<Vec<Input>> {
    let rgb = image::RgbImage::from_fn(9, 7, |x, y| image::Rgb([x as u8 * 20, y as u8 * 30, 7]));
    let grey16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(6, 6, |x, y| {
        image::Luma([(x * 9000 + y * 700) as u16])
    });
    Ok(vec![
        Input::single("image.png", rgba_png(8, 6, 3)?),
        Input::single(
            "image.png",
            encode(rgb.clone().into(), image::ImageFormat::Png)?,
        ),
        Input::single(
            "image.png",
            encode(
                image::DynamicImage::ImageLuma16(grey16),
                image::ImageFormat::Png,
            )?,
        ),
        Input::single("image.jpg", encode(rgb.into(), image::ImageFormat::Jpeg)?),
    ])
}

/// COLMAP models written by `ColmapModel::write_text` / `write_binary`: the cameras of a
/// generated scene (PINHOLE) and of a distorted camera (OPENCV), with points.
pub(crate) fn colmap(dir: &Path) -> Res<Vec<Input>> {
    let scene = synth_scene(dir)?;
    let ds = clipgrasp_data::load_transforms(&transforms_in(&scene)?).map_err(err("seed"))?;
    let mut frames: Vec<(String, clipgrasp_core::Camera)> = ds
        .frames
        .iter()
        .map(|f| (format!("{}.png", f.stem), f.camera))
        .collect();
    let mut distorted = frames[0].1;
    distorted.distortion = Some(clipgrasp_core::Distortion {
        k1: 0.01,
        k2: -0.002,
        p1: 0.001,
        p2: 0.0,
    });
    frames.push(("sub dir/distorted.png".into(), distorted));
    let mut model = clipgrasp_data::ColmapModel::from_cameras(&frames);
    model.points = (0..4)
        .map(|i| clipgrasp_data::ColmapPoint {
            id: i + 1,
            xyz: [i as f64 * 0.1, -0.2, 0.05 * i as f64],
            rgb: [10 * i as u8, 100, 200],
            error: 0.5,
        })
        .collect();
    let mut out = Vec::new();
    for (name, text) in [("text", true), ("bin", false)] {
        let d = dir.join("colmap").join(name);
        if text {
            model.write_text(&d).map_err(err("seed"))?;
        } else {
            model.write_binary(&d).map_err(err("seed"))?;
        }
        out.push(Input::read_dir(&d).map_err(err("seed"))?);
    }
    Ok(out)
}

/// The text/vision shapes of the small CLIP of the seeds.
fn small_clip_config(vocab: usize) -> serde_json::Value {
    json!({
        "architectures": ["CLIPModel"], "model_type": "clip",
        "projection_dim": 8, "logit_scale_init_value": 2.6592,
        "text_config": {
            "hidden_size": 8, "intermediate_size": 16, "num_attention_heads": 2,
            "num_hidden_layers": 1, "max_position_embeddings": 77, "vocab_size": vocab,
            "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5,
            "bos_token_id": vocab - 2, "eos_token_id": vocab - 1, "pad_token_id": 1
        },
        "vision_config": {
            "hidden_size": 8, "intermediate_size": 16, "num_attention_heads": 2,
            "num_hidden_layers": 1, "image_size": 16, "patch_size": 8, "num_channels": 3,
            "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5
        }
    })
}

/// The `config.json` of the bundled model (when the checkout has it), the bag-of-words
/// test CLIP's, the seeds' small one, and the empty object (ViT-B/32 defaults).
pub(crate) fn clip_config(dir: &Path) -> Res<Vec<Input>> {
    let bow = dir.join("bow");
    clipgrasp_query::testing::write_bag_of_words_clip(&bow, 8, 1).map_err(|e| e.to_string())?;
    let mut out = vec![
        Input::single(
            "config.json",
            std::fs::read(bow.join("config.json")).map_err(err("seed"))?,
        ),
        Input::single("config.json", small_clip_config(600).to_string()),
        Input::single("config.json", "{}"),
    ];
    let bundled =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/clipgrasp-tiny/config.json");
    if let Ok(b) = std::fs::read(bundled) {
        out.push(Input::single("config.json", b));
    }
    Ok(out)
}

/// GPT-2's byte-to-symbol table (printable bytes stand for themselves, the others for
/// code points from 256 on), as CLIP's BPE vocabulary spells bytes.
fn byte_symbols() -> Vec<char> {
    let printable = |b: u32| {
        (b'!' as u32..=b'~' as u32).contains(&b)
            || (0xA1..=0xAC).contains(&b)
            || (0xAE..=0xFF).contains(&b)
    };
    let mut n = 0;
    (0u32..256)
        .map(|b| {
            if printable(b) {
                char::from_u32(b).unwrap_or('?')
            } else {
                n += 1;
                char::from_u32(255 + n).unwrap_or('?')
            }
        })
        .collect()
}

/// A small CLIP folder: config.json, model.safetensors (random weights of the small shapes),
/// a tokenizer of the bytes plus a few merges (as `vocab.json` + `merges.txt`, or as
/// `tokenizer.json`), `preprocessor_config.json` and `training_words.json`.
pub(crate) fn clip_folder(dir: &Path) -> Res<Vec<Input>> {
    let mut vocab: serde_json::Map<String, serde_json::Value> = serde_json::Map::new();
    for c in byte_symbols() {
        for s in [c.to_string(), format!("{c}</w>")] {
            let id = vocab.len();
            vocab.insert(s, id.into());
        }
    }
    let merges = ["m u", "mu g</w>", "r e", "re d</w>", "a</w> </w>"];
    for m in &merges[..4] {
        let id = vocab.len();
        vocab.insert(m.replace(' ', ""), id.into());
    }
    let n = vocab.len() + 2;
    vocab.insert("<|startoftext|>".into(), (n - 2).into());
    vocab.insert("<|endoftext|>".into(), (n - 1).into());
    let config = small_clip_config(n);
    let cfg = clipgrasp_encoder::ClipConfig::from_json_str(&config.to_string(), Path::new("seed"))
        .map_err(err("seed config"))?;
    let tensors = clipgrasp_encoder::ClipModel::random_tensors(&cfg, 5).map_err(err("seed"))?;
    let st_path = dir.join("model.safetensors");
    candle_core::safetensors::save(&tensors, &st_path).map_err(err("seed safetensors"))?;
    let st = std::fs::read(&st_path).map_err(err("seed safetensors"))?;
    let pre = json!({"size": {"shortest_edge": 16}, "crop_size": {"height": 16, "width": 16},
        "image_mean": [0.48145466, 0.4578275, 0.40821073], "image_std": [0.26862954, 0.26130258, 0.27577711]});
    let common = |extra: Vec<FileInput>| {
        let mut files = vec![
            json_file("config.json", &config),
            FileInput::new("model.safetensors", st.clone()),
            json_file("preprocessor_config.json", &pre),
            json_file("training_words.json", &json!(["a red mug", "the handle"])),
        ];
        files.extend(extra);
        Input { files }
    };
    let tokenizer = json!({
        "model": {"type": "BPE", "vocab": vocab.clone(), "merges": merges},
        "added_tokens": [{"id": n - 2, "content": "<|startoftext|>"}, {"id": n - 1, "content": "<|endoftext|>"}]
    });
    Ok(vec![
        common(vec![
            json_file("vocab.json", &serde_json::Value::Object(vocab)),
            FileInput::new(
                "merges.txt",
                format!("#version: 0.2\n{}\n", merges.join("\n")),
            ),
        ]),
        common(vec![json_file("tokenizer.json", &tokenizer)]),
    ])
}

fn feature_index_value(levels: bool) -> serde_json::Value {
    let index = clipgrasp_encoder::FeatureIndex {
        format: clipgrasp_encoder::FEATURE_FORMAT.into(),
        model: "models/clipgrasp-tiny".into(),
        model_sha256: None,
        mode: "window".into(),
        settings: json!({"window": 40, "stride": 8, "scales": [1.0, 2.0]}),
        dim: 8,
        grid: clipgrasp_encoder::GRID_DOC.into(),
        data: "/data/scene/transforms_train.json".into(),
        descriptions: Some(3),
        levels: vec![],
        frames: vec![clipgrasp_encoder::IndexFrame {
            file_path: "./train/r_0".into(),
            image: "/data/scene/train/r_0.png".into(),
            features: "abc-window.safetensors".into(),
            sha256: "ab".repeat(32),
        }],
    };
    let mut v = serde_json::to_value(&index).unwrap_or_default();
    if levels {
        // Levels as the window encoder writes them (their own type: only as JSON here).
        v["levels"] =
            json!([{"name": "window 40", "scale": 40.0}, {"name": "window 80", "scale": 80.0}]);
    }
    v
}

/// `index.json` as `FeatureIndex::write` writes it (one level; two levels).
pub(crate) fn feature_index(dir: &Path) -> Res<Vec<Input>> {
    let mut out = Vec::new();
    for levels in [false, true] {
        let v = feature_index_value(levels);
        let d = dir.join(format!("index-{levels}"));
        std::fs::create_dir_all(&d).map_err(err("seed"))?;
        std::fs::write(d.join("index.json"), v.to_string()).map_err(err("seed"))?;
        if clipgrasp_encoder::FeatureIndex::read(&d).is_ok() {
            out.push(Input::single("index.json", v.to_string()));
        }
    }
    // Without the levels (in case their JSON form differs): the plain index always reads.
    if out.is_empty() {
        return Err("no feature index seed reads back".into());
    }
    Ok(out)
}

/// Feature files as the encoder saves them: one map, levels, a region table.
pub(crate) fn feature_file(dir: &Path) -> Res<Vec<Input>> {
    let fm = |k: usize| clipgrasp_encoder::FeatureMap {
        h: 2,
        w: 3,
        dim: 4,
        data: (0..24).map(|v| (v + k) as f32 / 10.0 - 1.0).collect(),
        image_width: 24,
        image_height: 16,
        cell_w: 8.0,
        cell_h: 8.0,
    };
    let meta: HashMap<String, String> = [("model".to_string(), "m".to_string())].into();
    let p = |n: &str| dir.join(n);
    clipgrasp_encoder::save_feature_map(&p("map.safetensors"), &fm(0), &meta)
        .map_err(err("seed"))?;
    clipgrasp_encoder::save_feature_levels(&p("levels.safetensors"), &[fm(0), fm(1)], &meta)
        .map_err(err("seed"))?;
    let rf = clipgrasp_encoder::RegionFeatures {
        table: (0..12).map(|v| v as f32 / 12.0).collect(),
        dim: 4,
        index: vec![0, 1, 2, 0, 1, 2, 2, 2, 1, 1, 0, 0],
        levels: 2,
        grid: clipgrasp_encoder::FeatureMap {
            data: Vec::new(),
            ..fm(0)
        },
    };
    clipgrasp_encoder::save_region_features(&p("regions.safetensors"), &rf, &meta)
        .map_err(err("seed"))?;
    ["map", "levels", "regions"]
        .iter()
        .map(|n| {
            let b = std::fs::read(p(&format!("{n}.safetensors"))).map_err(err("seed"))?;
            Ok(Input::single("features.safetensors", b))
        })
        .collect()
}

/// Serialises f32 tensors and metadata as safetensors.
fn safetensors_bytes(
    tensors: &[(&str, Vec<usize>, Vec<f32>)],
    meta: &[(&str, String)],
) -> Res<Vec<u8>> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((n, s, _), b)| {
            TensorView::new(Dtype::F32, s.clone(), b)
                .map(|v| (n.to_string(), v))
                .map_err(err("seed tensor"))
        })
        .collect::<Res<Vec<_>>>()?;
    let meta: HashMap<String, String> = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    safetensors::serialize(views, Some(meta)).map_err(err("seed safetensors"))
}

/// A run folder with both fields on a 3x3x3 grid: `rgb_config.json`, `rgb.safetensors`
/// (SH degree 0 and 1), `feature_config.json` and `feature.safetensors` (one and two
/// levels), in the layouts `save_field` / `save_feature_field` write.
pub(crate) fn run_folder(_dir: &Path) -> Res<Vec<Input>> {
    let res = [3usize, 3, 3];
    let cells = res.iter().product::<usize>();
    let run_config = clipgrasp_field::RunConfig {
        format: clipgrasp_field::RUN_FORMAT.into(),
        data: "/data/scene/transforms_train.json".into(),
        downscale: 1,
        scene_aabb: clipgrasp_core::Aabb::cube(0.5),
        rgb: clipgrasp_field::RgbConfig::default(),
    };
    let rgb = |deg: u32| -> Res<Vec<u8>> {
        let ch = 3 * (deg as usize + 1).pow(2);
        safetensors_bytes(
            &[
                (
                    "density",
                    res.to_vec(),
                    (0..cells).map(|i| i as f32 * 0.3 - 2.0).collect(),
                ),
                (
                    "sh",
                    vec![3, 3, 3, ch],
                    (0..cells * ch).map(|i| (i % 7) as f32 * 0.1).collect(),
                ),
            ],
            &[
                ("format", "clipgrasp-rgb-v1".into()),
                ("aabb_min", "-0.5 -0.5 -0.5".into()),
                ("voxel", "0.5".into()),
                ("sh_degree", deg.to_string()),
                ("density_shift", "-4".into()),
                ("ref_len", "0.5".into()),
                ("step", "100".into()),
                ("train_seconds", "1.5".into()),
                ("stage", "1".into()),
            ],
        )
    };
    let feature = |levels: usize| -> Res<Vec<u8>> {
        let (dim, clip_dim) = (4usize, 6usize);
        let mut t = vec![
            (
                "params",
                vec![3, 3, 3, dim + 1],
                (0..cells * (dim + 1))
                    .map(|i| (i % 5) as f32 * 0.2 - 0.4)
                    .collect(),
            ),
            ("background", vec![dim], vec![0.1; dim]),
        ];
        let mut meta: Vec<(&str, String)> = vec![
            ("format", "clipgrasp-feature-field-v1".into()),
            ("aabb_min", "-0.5 -0.5 -0.5".into()),
            ("voxel", "0.5".into()),
            ("dim", dim.to_string()),
            ("clip_dim", clip_dim.to_string()),
            ("density_shift", "-4".into()),
            ("ref_len", "0.5".into()),
            ("levels", levels.to_string()),
            ("step", "10".into()),
            ("train_seconds", "0.5".into()),
        ];
        let comps = dim / levels;
        let names: Vec<[String; 6]> = (0..levels)
            .map(|k| {
                let p = if k == 0 {
                    "pca".to_string()
                } else {
                    format!("pca{k}")
                };
                [
                    format!("{p}_mean"),
                    format!("{p}_basis"),
                    format!("{p}_variance"),
                    format!("{p}_explained"),
                    format!("{p}_scale"),
                    format!("{p}_components"),
                ]
            })
            .collect();
        for n in &names {
            t.push((&n[0], vec![clip_dim], vec![0.0; clip_dim]));
            t.push((
                &n[1],
                vec![comps, clip_dim],
                (0..comps * clip_dim)
                    .map(|i| (i % 3) as f32 - 1.0)
                    .collect(),
            ));
            t.push((&n[2], vec![comps], vec![1.0; comps]));
            meta.push((&n[3], "0.9".into()));
            meta.push((&n[4], "1".into()));
            meta.push((&n[5], comps.to_string()));
        }
        safetensors_bytes(&t, &meta)
    };
    let feature_config = json!({
        "format": clipgrasp_field::FEATURE_RUN_FORMAT,
        "rgb_run": "",
        "data": "/data/scene/transforms_train.json",
        "features": "/data/features",
        "model": "models/clipgrasp-tiny",
        "encoder_mode": "window",
        "clip_dim": 6,
        "image_sha256": ["ab".repeat(32)],
        "frames": 1,
        "feature": serde_json::to_value(clipgrasp_field::FeatureConfig::default()).unwrap_or_default(),
    });
    let rc = serde_json::to_value(&run_config).map_err(err("seed"))?;
    let mut out = Vec::new();
    for (deg, levels) in [(0, 1), (1, 2)] {
        let mut fc = feature_config.clone();
        if levels == 2 {
            fc["levels"] = json!(["window 40", "window 80"]);
        }
        out.push(Input {
            files: vec![
                json_file("rgb_config.json", &rc),
                FileInput::new("rgb.safetensors", rgb(deg)?),
                json_file("feature_config.json", &fc),
                FileInput::new("feature.safetensors", feature(levels)?),
            ],
        });
    }
    Ok(out)
}

/// The radiance-field half of [`run_folder`]: `rgb_config.json` and `rgb.safetensors`.
pub(crate) fn rgb_folder(dir: &Path) -> Res<Vec<Input>> {
    let mut out = run_folder(dir)?;
    for i in &mut out {
        i.files.retain(|f| f.name.starts_with("rgb"));
    }
    Ok(out)
}

/// `grounding.json`: the example of ARCHITECTURE.md, one with levels and `within`, a
/// ground-truth grounding, and the smallest hand-written file.
pub(crate) fn grounding(_dir: &Path) -> Res<Vec<Input>> {
    let obb = json!({"center": [0.1, 0.0, 0.05], "axes": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "half_extents": [0.01, 0.02, 0.03]});
    let full = json!({
        "query": "the handle of the mug", "minus": "a mug", "negatives": ["object", "things", "stuff", "texture"],
        "score": "lerf", "opacity": "product", "frame": "world",
        "best": {"point": [0.1, 0.0, 0.05], "relevancy": 0.71},
        "clusters": [{"centroid": [0.1, 0.0, 0.05], "score": 0.71, "mean_score": 0.62, "points": 3, "obb": obb}],
        "points": [[0.1, 0.0, 0.05, 0.7], [0.105, 0.01, 0.06, 0.6], [0.3, 0.3, 0.3, 0.5]],
        "relevancy_range": [0.1, 0.71], "surface_points": 40000,
        "timing_ms": {"text": 1.5, "ground": 2.0}
    });
    let gt = json!({
        "query": "a red mug", "score": null, "opacity": null, "frame": "world",
        "clusters": [{"centroid": [0.1, 0.0, 0.05], "score": 1.0, "mean_score": 1.0, "points": 1, "obb": obb}],
        "points": [[0.1, 0.0, 0.05, 1.0]],
        "ground_truth": {"object": 1, "part": null, "views": 4, "pixels_seen": 120}
    });
    let minimal = json!({"clusters": [{"centroid": [0, 0, 0], "obb": obb}]});
    let mut out = Vec::new();
    for v in [full, gt, minimal] {
        let text = v.to_string();
        // Round trip through the type: the seed is what the writer writes.
        let g = clipgrasp_query::Grounding::from_json_str(&text, Path::new("seed"))
            .map_err(err("seed grounding"))?;
        let written = serde_json::to_string_pretty(&g).map_err(err("seed"))?;
        out.push(Input::single("grounding.json", text));
        out.push(Input::single("grounding.json", written));
    }
    Ok(out)
}

/// Calibrations in every accepted form, and a generated scene's `scene.json`.
pub(crate) fn calibration(dir: &Path) -> Res<Vec<Input>> {
    let scene = synth_scene(dir)?;
    let rows = json!([
        [0.0, -1.0, 0.0, 0.3],
        [1.0, 0.0, 0.0, -0.1],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0]
    ]);
    Ok(vec![
        Input::single(
            "calibration.json",
            json!({
                "world_from_nerf": {"scale": 0.25, "rotation_xyzw": [0.0, 0.0, 0.3826834, 0.9238795], "translation": [0.1, 0.2, 0.0]},
                "world_from_base": {"matrix": rows},
                "table_height": 0.0
            })
            .to_string(),
        ),
        Input::single(
            "calibration.json",
            json!({"calibration": {"world_from_base": rows, "world_from_nerf": {"matrix": [[2.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 2.0, 0.0], [0.0, 0.0, 0.0, 1.0]]}, "table_height": 0.01}})
                .to_string(),
        ),
        Input::single(
            "calibration.json",
            std::fs::read(scene.join("scene.json")).map_err(err("seed"))?,
        ),
    ])
}

/// Queries derived from a generated scene's ground truth, as a list and wrapped.
pub(crate) fn eval_queries(dir: &Path) -> Res<Vec<Input>> {
    let scene = synth_scene(dir)?;
    let gt = clipgrasp_synth::read_scene(&scene).map_err(err("seed"))?;
    let q = clipgrasp_eval::derive_queries(&gt);
    let list = serde_json::to_string_pretty(&q).map_err(err("seed"))?;
    let wrapped = json!({"queries": serde_json::to_value(&q).map_err(err("seed"))?}).to_string();
    Ok(vec![
        Input::single("queries.json", list),
        Input::single("queries.json", wrapped),
    ])
}

/// Query messages of the ROS node: plain text and JSON.
pub(crate) fn ros_query(_dir: &Path) -> Res<Vec<Input>> {
    Ok(vec![
        Input::single("query.json", "grasp the red mug by the handle"),
        Input::single(
            "query.json",
            r#"{"query": "the handle", "minus": "a mug", "level": 1}"#,
        ),
        Input::single(
            "query.json",
            r#"{"query": "the handle", "within": "a mug"}"#,
        ),
        Input::single("query.json", r#"{"query": "pick up the blue can"}"#),
    ])
}

fn calib() -> clipgrasp_grasp::Calibration {
    clipgrasp_grasp::Calibration {
        world_from_nerf: Default::default(),
        world_from_base: Isometry3::from_parts(
            Translation3::new(-0.45, 0.0, 0.0),
            UnitQuaternion::identity(),
        ),
    }
}

/// A `grasp.json` of a real plan (a can on the table) and of the same plan without its
/// optional keys.
pub(crate) fn grasp_plan(_dir: &Path) -> Res<Vec<Input>> {
    use clipgrasp_grasp::{AnalyticScene, PickConfig, PickPlanFile, Shape, TargetPoint};
    let can = Shape::Cylinder {
        base: nalgebra::Point3::new(0.12, 0.0, 0.0),
        radius: 0.03,
        height: 0.10,
    };
    let scene = AnalyticScene {
        shapes: vec![can],
        table_z: Some(0.0),
        names: vec!["can".into()],
    };
    let target: Vec<TargetPoint> = can
        .surface_points(0.01)
        .into_iter()
        .map(|p| TargetPoint {
            position: p,
            relevancy: 1.0,
        })
        .collect();
    let plan = clipgrasp_grasp::plan_pick(&scene, &target, &calib(), &PickConfig::default())
        .map_err(err("seed plan"))?;
    let mut file = PickPlanFile::new(&plan, "a can", None);
    // Few grasps and trajectory points keep the seed small.
    file.grasps.truncate(file.chosen + 2);
    file.trajectory.points.truncate(6);
    let full = serde_json::to_value(&file).map_err(err("seed"))?;
    let mut bare = full.clone();
    if let Some(m) = bare.as_object_mut() {
        for k in [
            "target_points",
            "geometry",
            "timing_ms",
            "skipped",
            "minus",
            "query",
        ] {
            m.remove(k);
        }
    }
    Ok(vec![
        json_input("grasp.json", &full),
        json_input("grasp.json", &bare),
    ])
}

fn pose(t: [f64; 3], axis: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(axis[0], axis[1], axis[2])),
    )
}

/// Hand-eye files as `HandEye::save` writes them and in the matrix forms.
pub(crate) fn hand_eye(_dir: &Path) -> Res<Vec<Input>> {
    let x = pose([0.05, 0.0, 0.04], [0.0, 0.0, -0.785]);
    let saved = clipgrasp_grasp::HandEye::new(x).to_json();
    let m = clipgrasp_grasp::Similarity::from_isometry(&x).to_matrix();
    let rows: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| m[(r, c)]).collect())
        .collect();
    Ok(vec![
        json_input("hand_eye.json", &saved),
        json_input(
            "hand_eye.json",
            &json!({"camera_convention": "opengl", "flange_from_camera": {"matrix": rows}}),
        ),
        json_input("hand_eye.json", &json!({"flange_from_camera": rows})),
    ])
}

/// Pairs files: joints and poses.
pub(crate) fn hand_eye_pairs(_dir: &Path) -> Res<Vec<Input>> {
    let q = clipgrasp_grasp::panda::Q_READY;
    let camera = |k: f64| {
        let p = pose([0.1 * k, 0.02, 0.5], [0.1 * k, -0.2, 0.05]);
        let s = clipgrasp_grasp::SimilarityJson::from_similarity(
            &clipgrasp_grasp::Similarity::from_isometry(&p),
        );
        serde_json::to_value(s).unwrap_or_default()
    };
    let pairs: Vec<serde_json::Value> = (0..4)
        .map(|k| {
            let mut qk = q;
            qk[0] += 0.1 * k as f64;
            qk[5] -= 0.05 * k as f64;
            json!({"joints": qk.to_vec(), "target_from_camera": camera(k as f64)})
        })
        .collect();
    let flange = serde_json::to_value(clipgrasp_grasp::SimilarityJson::from_similarity(
        &clipgrasp_grasp::Similarity::from_isometry(&pose([0.3, 0.0, 0.5], [3.1, 0.0, 0.0])),
    ))
    .unwrap_or_default();
    Ok(vec![
        json_input("pairs.json", &serde_json::Value::Array(pairs.clone())),
        json_input(
            "pairs.json",
            &json!({"pairs": [
                {"base_from_flange": flange, "target_from_camera": camera(0.0)},
                pairs[1].clone(),
            ]}),
        ),
    ])
}

/// Analytic scene geometry files (`grasp --geometry`) and a `PickConfig`.
pub(crate) fn geometry(_dir: &Path) -> Res<Vec<Input>> {
    let scene = json!({
        "shapes": [
            {"cylinder": {"base": [0.12, 0.0, 0.0], "radius": 0.03, "height": 0.1}},
            {"box": {"center": [-0.1, 0.1, 0.05], "half": [0.03, 0.02, 0.05], "yaw": 0.4}}
        ],
        "table_z": 0.0,
        "names": ["red can", "blue box"]
    });
    // The serde form of `Shape` is whatever the type writes: round-trip through it.
    let typed: clipgrasp_grasp::AnalyticScene = match serde_json::from_value(scene.clone()) {
        Ok(s) => s,
        Err(_) => clipgrasp_grasp::AnalyticScene {
            shapes: vec![
                clipgrasp_grasp::Shape::Cylinder {
                    base: nalgebra::Point3::new(0.12, 0.0, 0.0),
                    radius: 0.03,
                    height: 0.1,
                },
                clipgrasp_grasp::Shape::Box {
                    center: nalgebra::Point3::new(-0.1, 0.1, 0.05),
                    half: Vector3::new(0.03, 0.02, 0.05),
                    yaw: 0.4,
                },
            ],
            table_z: Some(0.0),
            names: vec!["red can".into(), "blue box".into()],
        },
    };
    let pick = serde_json::to_value(clipgrasp_grasp::PickConfig::default()).map_err(err("seed"))?;
    Ok(vec![Input {
        files: vec![
            json_file(
                "geometry.json",
                &serde_json::to_value(&typed).map_err(err("seed"))?,
            ),
            json_file("pick.json", &pick),
        ],
    }])
}
