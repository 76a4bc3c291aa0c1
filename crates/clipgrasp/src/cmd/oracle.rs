//! `clipgrasp encode --mode oracle --scene <DIR> --model <ID|DIR> --out <DIR>`: feature maps
//! from the ground truth of a generated scene, which isolate the 3D part of the pipeline from
//! the encoder's quality. Cell `(i, j)` on the stride grid (centre `((j + 0.5) s, (i + 0.5) s)`
//! px) gets the description of what its centre pixel shows (`clipgrasp_synth::describe`), and
//! its feature is the normalised mean of the text embeddings of that description's phrasings
//! ("a red mug", "the red mug", "a mug", "a red object"), so that a class, a colour + class
//! and a colour-alone query all find it. Same files and `index.json` as the other modes.

use std::collections::HashMap;

use anyhow::{bail, Context};
use clipgrasp_encoder::cache::{cache_file_name, sha256_hex, write_atomic, FORMAT};
use clipgrasp_encoder::features::FeatureMap;
use clipgrasp_encoder::{save_feature_map, Clip};
use clipgrasp_synth::describe::describe_pixel;
use clipgrasp_synth::io::{read_scene, read_view};
use indicatif::{ProgressBar, ProgressStyle};

use super::encode::EncodeArgs;

pub fn run(a: &EncodeArgs) -> anyhow::Result<()> {
    let Some(scene_dir) = a.scene.as_ref() else {
        bail!("--mode oracle needs --scene <generated scene folder>");
    };
    if a.stride == 0 {
        bail!("--stride must be > 0");
    }
    let gt = read_scene(scene_dir)?;
    if gt.views.is_empty() {
        bail!("{}: the scene has no views", scene_dir.display());
    }
    let model_id = match std::path::Path::new(&a.model).canonicalize() {
        Ok(p) if p.is_dir() => p.display().to_string(),
        _ => a.model.clone(),
    };
    let clip = Clip::load(&a.model).with_context(|| format!("loading CLIP from {}", a.model))?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let settings = serde_json::json!({ "stride": a.stride });
    let settings_s = settings.to_string();
    let mut cache: HashMap<(u16, u16), Vec<f32>> = HashMap::new();
    let mut texts: HashMap<String, Vec<f32>> = HashMap::new();
    let pb = ProgressBar::new(gt.views.len() as u64);
    pb.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} views [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let dim = clip.model.dim();
    let mut index_frames = Vec::new();
    for (k, entry) in gt.views.iter().enumerate() {
        let view = read_view(scene_dir, &gt, k)?;
        let img_path = scene_dir.join(&entry.rgb);
        let bytes =
            std::fs::read(&img_path).with_context(|| format!("reading {}", img_path.display()))?;
        let sha = sha256_hex(&bytes);
        let (w, h) = (view.width() as usize, view.height() as usize);
        let (gw, gh) = (w / a.stride, h / a.stride);
        if gw == 0 || gh == 0 {
            bail!("--stride {} is larger than the {w}x{h} views", a.stride);
        }
        let mut data = Vec::with_capacity(gw * gh * dim);
        for i in 0..gh {
            for j in 0..gw {
                let u = ((j as f32 + 0.5) * a.stride as f32) as u32;
                let v = ((i as f32 + 0.5) * a.stride as f32) as u32;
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
            cell_w: a.stride as f32,
            cell_h: a.stride as f32,
        };
        let name = cache_file_name(&sha, &model_id, "oracle", &settings_s);
        let mut meta = HashMap::new();
        meta.insert("model".to_string(), model_id.clone());
        meta.insert("mode".to_string(), "oracle".to_string());
        meta.insert("settings".to_string(), settings_s.clone());
        meta.insert("image_sha256".to_string(), sha.clone());
        meta.insert("image".to_string(), img_path.display().to_string());
        save_feature_map(&a.out.join(&name), &fm, &meta)?;
        index_frames.push(serde_json::json!({
            "file_path": entry.rgb, "image": img_path.display().to_string(),
            "features": name, "sha256": sha,
        }));
        pb.inc(1);
    }
    pb.finish_and_clear();
    let index = serde_json::json!({
        "format": FORMAT,
        "model": model_id,
        "mode": "oracle",
        "settings": settings,
        "dim": dim,
        "grid": "feature cell (i, j) (row, column) of a file is centred at pixel \
                 ((j + 0.5) * cell_w, (i + 0.5) * cell_h); cell = stride",
        "data": scene_dir.join("transforms.json").display().to_string(),
        "descriptions": texts.len(),
        "frames": index_frames,
    });
    write_atomic(
        &a.out.join("index.json"),
        serde_json::to_string_pretty(&index)?.as_bytes(),
    )?;
    tracing::info!(
        "{} views, {} distinct descriptions, {} phrasings embedded",
        gt.views.len(),
        cache.len(),
        texts.len()
    );
    println!("{}", a.out.join("index.json").display());
    Ok(())
}
