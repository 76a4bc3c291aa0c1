//! Parity with transformers (fixtures made by `fixtures/make_fixtures.py`, see its header):
//! the same random CLIP in the HF layout, image / text embeddings, MaskCLIP dense features,
//! preprocessing and tokenizer ids.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use clipgrasp_encoder::preprocess::load_rgb;
use clipgrasp_encoder::{Clip, ClipTokenizer};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn reference() -> std::collections::HashMap<String, Tensor> {
    candle_core::safetensors::load(fixtures().join("reference.safetensors"), &Device::Cpu).unwrap()
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn meta() -> serde_json::Value {
    let s = std::fs::read_to_string(fixtures().join("reference.json")).unwrap();
    serde_json::from_str(&s).unwrap()
}

fn clip() -> Clip {
    Clip::from_dir(&fixtures().join("tiny-clip"), "tiny-clip").unwrap()
}

#[test]
fn preprocessing_matches_clip_image_processor() {
    let r = reference();
    let c = clip();
    let m = meta();
    let names = m["images"].as_array().unwrap();
    let want: Vec<f32> = r["pixel_values"].flatten_all().unwrap().to_vec1().unwrap();
    let mut got = Vec::new();
    for n in names {
        let img = load_rgb(&fixtures().join("images").join(n.as_str().unwrap())).unwrap();
        c.preprocess.apply(&img, &mut got);
    }
    let d = max_abs(&got, &want);
    assert!(d <= 1e-5, "pixel values differ by {d}");
}

#[test]
fn image_embeddings_match() {
    let r = reference();
    let c = clip();
    let m = meta();
    let imgs: Vec<_> = m["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| load_rgb(&fixtures().join("images").join(n.as_str().unwrap())).unwrap())
        .collect();
    let got: Vec<f32> = c.embed_images(&imgs).unwrap().concat();
    let want: Vec<f32> = r["image_embeds"].flatten_all().unwrap().to_vec1().unwrap();
    let d = max_abs(&got, &want);
    assert!(d <= 1e-4, "image embeddings differ by {d}");
}

#[test]
fn text_embeddings_and_ids_match() {
    let r = reference();
    let c = clip();
    let m = meta();
    let want = r["text_embeds"].to_vec2::<f32>().unwrap();
    for (k, t) in m["texts"].as_array().unwrap().iter().enumerate() {
        let (ids, e) = c.embed_text(t.as_str().unwrap()).unwrap();
        let want_ids: Vec<u32> = m["text_ids"][k]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        assert_eq!(ids, want_ids, "ids of {t}");
        let d = max_abs(&e, &want[k]);
        assert!(d <= 1e-4, "text embedding of {t} differs by {d}");
    }
}

#[test]
fn dense_maskclip_matches() {
    let r = reference();
    let c = clip();
    let x = &r["dense_pixels"];
    let fm = c.dense_from_pixels(x, 56, 40).unwrap();
    assert_eq!((fm.h, fm.w, fm.dim), (5, 7, 24));
    let want: Vec<f32> = r["dense_features"]
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let d = max_abs(&fm.data, &want);
    assert!(d <= 1e-4, "dense features differ by {d}");
}

#[test]
fn tokenizer_matches_reference_cases() {
    let t = ClipTokenizer::bundled().unwrap();
    let s = std::fs::read_to_string(fixtures().join("tokenizer_cases.json")).unwrap();
    let cases: Vec<serde_json::Value> = serde_json::from_str(&s).unwrap();
    assert!(cases.len() >= 200);
    let mut bad = Vec::new();
    for c in &cases {
        let text = c["text"].as_str().unwrap();
        let want: Vec<u32> = c["ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        let got = t.encode(text).unwrap();
        if got != want {
            bad.push(format!("{text:?}: got {got:?} want {want:?}"));
        }
    }
    assert!(
        bad.is_empty(),
        "{} of {} differ:\n{}",
        bad.len(),
        cases.len(),
        bad.join("\n")
    );
}

/// The fused inference path (used by every model not built for autograd, so also by the
/// tests above against transformers) against candle's composed ops (`differentiable`), on a
/// batch of several images and of texts of different lengths, for each activation.
#[test]
fn fused_blocks_match_the_composed_ops() {
    use clipgrasp_encoder::{Activation, ClipModel, TensorStore};
    for act in [
        Activation::QuickGelu,
        Activation::Gelu,
        Activation::GeluTanh,
    ] {
        let mut cfg = clip().model.config.clone();
        cfg.vision.hidden_act = act;
        cfg.text.hidden_act = act;
        let map = ClipModel::random_tensors(&cfg, 7).unwrap();
        let build = |differentiable: bool| {
            let store = TensorStore::new(map.clone(), Path::new("<random>"))
                .unwrap()
                .differentiable(differentiable);
            ClipModel::from_store(cfg.clone(), &store).unwrap()
        };
        let (fused, composed) = (build(false), build(true));
        let side = cfg.vision.image_size;
        let x = Tensor::randn(0f32, 1f32, (3, 3, side, side), &Device::Cpu).unwrap();
        let flat = |t: Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let a = flat(fused.vision.forward(&x).unwrap());
        let b = flat(composed.vision.forward(&x).unwrap());
        assert!(
            a.iter().any(|v| v.abs() > 1e-3),
            "{act:?}: image embeddings all ~0"
        );
        let d = max_abs(&a, &b);
        assert!(d <= 1e-4, "{act:?}: image embeddings differ by {d}");
        let a = flat(fused.vision.forward_dense(&x).unwrap());
        let b = flat(composed.vision.forward_dense(&x).unwrap());
        let d = max_abs(&a, &b);
        assert!(d <= 1e-4, "{act:?}: dense features differ by {d}");
        let seqs = vec![
            vec![49406, 320, 1929, 49407],
            vec![49406, 49407],
            vec![49406, 5, 6, 7, 8, 49407],
        ];
        let a = flat(fused.text.forward_batch(&seqs).unwrap());
        let b = flat(composed.text.forward_batch(&seqs).unwrap());
        let d = max_abs(&a, &b);
        assert!(d <= 1e-4, "{act:?}: text embeddings differ by {d}");
        // a padded batch row equals the sequence alone (the causal mask hides the padding)
        let one = flat(fused.text.forward_ids(&seqs[1]).unwrap());
        let d = max_abs(&one, &a[one.len()..2 * one.len()]);
        assert!(
            d <= 1e-4,
            "{act:?}: batched text row differs from its sequence by {d}"
        );
    }
}
