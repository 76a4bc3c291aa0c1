//! SAM as a region proposer: plumbing on random weights (MobileSAM's tiny shape), the errors of
//! bad weights files, and parity of candle's prompt encoder + mask decoder with the reference
//! `segment_anything` (fixture by `fixtures/sam/make_decoder_fixture.py`, see its header).

#![allow(clippy::unwrap_used)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use candle_transformers::models::segment_anything::mask_decoder::MaskDecoder;
use candle_transformers::models::segment_anything::prompt_encoder::PromptEncoder;
use clipgrasp_encoder::{EncoderError, Region, RegionProposer, SamParams, SamProposer, SamVariant};
use image::RgbImage;

fn tiny_weights(dir: &Path) -> PathBuf {
    let path = dir.join("sam-tiny-random.safetensors");
    SamVariant::Tiny.write_random_weights(&path).unwrap();
    path
}

/// Permissive settings: every filter off, so random weights give regions.
fn open_params(weights: PathBuf) -> SamParams {
    SamParams {
        weights,
        variant: SamVariant::Tiny,
        points_per_side: 2,
        points_per_batch: 3, // 4 points: batches of 3 and 1
        pred_iou_thresh: 0.0,
        stability_score_thresh: 0.0,
        min_region_fraction: 0.0,
        ..SamParams::default()
    }
}

fn test_image() -> RgbImage {
    RgbImage::from_fn(96, 64, |x, y| {
        if (20..50).contains(&x) && (10..40).contains(&y) {
            image::Rgb([220, 30, 30])
        } else {
            image::Rgb([(x * 2) as u8, (y * 3) as u8, 128])
        }
    })
}

fn box_iou(a: [u32; 4], b: [u32; 4]) -> f64 {
    let area = |r: [u32; 4]| (r[2] - r[0]) as f64 * (r[3] - r[1]) as f64;
    let iw = a[2].min(b[2]).saturating_sub(a[0].max(b[0])) as f64;
    let ih = a[3].min(b[3]).saturating_sub(a[1].max(b[1])) as f64;
    iw * ih / (area(a) + area(b) - iw * ih)
}

#[test]
fn random_tiny_sam_plumbing_and_filters() {
    let dir = tempfile::tempdir().unwrap();
    let weights = tiny_weights(dir.path());
    let img = test_image();
    let (w, h) = (img.width(), img.height());

    let params = open_params(weights.clone());
    let sam = SamProposer::load(&params).unwrap();
    let names: Vec<String> = sam.levels().into_iter().map(|l| l.name).collect();
    assert_eq!(names, ["subpart", "part", "whole"]);
    let levels = sam.propose(&img).unwrap();
    assert_eq!(levels.len(), 3);
    let mut total = 0;
    for level in &levels {
        assert_eq!((level.width, level.height), (w, h));
        total += level.regions.len();
        for r in &level.regions {
            assert!(!r.pixels.is_empty());
            assert!(r.pixels.windows(2).all(|p| p[0] < p[1]), "sorted, unique");
            assert!(*r.pixels.last().unwrap() < w * h, "inside the image");
            let again = Region::from_pixels(r.pixels.clone(), w, r.score);
            assert_eq!(again.bbox, r.bbox, "bbox of the pixels");
            assert!(r.bbox[2] <= w && r.bbox[3] <= h);
            assert!(r.score.is_finite());
        }
        // NMS: no two kept boxes of a level overlap by more than box_nms_thresh.
        for (i, a) in level.regions.iter().enumerate() {
            for b in &level.regions[i + 1..] {
                assert!(box_iou(a.bbox, b.bbox) <= params.box_nms_thresh as f64 + 1e-6);
            }
            // Highest predicted IoU first.
            if i > 0 {
                assert!(level.regions[i - 1].score >= a.score);
            }
        }
    }
    assert!(
        total > 0,
        "with every filter off, random weights give regions"
    );

    // The same network with other filters (shares the image embedding: decoding only).
    let with = |p: SamParams| sam.with_params(&p).unwrap().propose(&img).unwrap();

    // Stability with offset 0 is 1 for every non-empty mask: a threshold of 1 keeps them all.
    let stable = with(SamParams {
        stability_score_offset: 0.0,
        stability_score_thresh: 1.0,
        ..params.clone()
    });
    assert_eq!(stable, levels);

    // An offset beyond any logit: the stability score is 0, so a positive threshold drops all.
    let unstable = with(SamParams {
        stability_score_offset: 1e30,
        stability_score_thresh: 0.01,
        ..params.clone()
    });
    assert!(unstable.iter().all(|l| l.regions.is_empty()));

    // Predicted IoU: only masks scoring above the threshold; above the best score, none. (The
    // IoU head is linear: random weights can predict more than 1.)
    let mut scores: Vec<f32> = levels
        .iter()
        .flat_map(|l| l.regions.iter().map(|r| r.score))
        .collect();
    scores.sort_by(f32::total_cmp);
    let best = *scores.last().unwrap();
    let none = sam
        .with_params(&SamParams {
            pred_iou_thresh: best.max(1.0),
            ..params.clone()
        })
        .unwrap();
    assert!(none
        .propose(&img)
        .unwrap()
        .iter()
        .all(|l| l.regions.is_empty()));
    let mid = scores[scores.len() / 2];
    if mid > 0.0 {
        let some = with(SamParams {
            pred_iou_thresh: mid,
            ..params.clone()
        });
        assert!(some.iter().flat_map(|l| &l.regions).all(|r| r.score > mid));
    }

    // Smallest kept region: at least min_region_fraction of the image.
    let frac = 0.3;
    for level in with(SamParams {
        min_region_fraction: frac,
        ..params.clone()
    }) {
        for r in &level.regions {
            assert!(r.area() as f32 >= frac * (w * h) as f32);
        }
    }

    // NMS off (threshold 1): at least as many regions per level.
    let all = with(SamParams {
        box_nms_thresh: 1.0,
        ..params.clone()
    });
    for (a, l) in all.iter().zip(&levels) {
        assert!(a.regions.len() >= l.regions.len());
    }

    // Other weights through with_params: refused.
    assert!(sam
        .with_params(&SamParams {
            variant: SamVariant::VitB,
            ..params.clone()
        })
        .is_err());

    // The cache key names the variant and changes with the settings, not with the path.
    assert!(sam.id().starts_with("sam:tiny:"));
    assert_ne!(sam.id(), none.id());
    let moved = dir.path().join("moved.safetensors");
    std::fs::copy(&weights, &moved).unwrap();
    let same = SamProposer::load(&SamParams {
        weights: moved,
        ..params.clone()
    })
    .unwrap();
    assert_eq!(same.id(), sam.id());
}

#[test]
fn bad_weights_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let load = |path: &Path, variant: SamVariant| {
        SamProposer::load(&SamParams {
            weights: path.to_path_buf(),
            variant,
            ..SamParams::default()
        })
        .err()
        .unwrap()
    };

    // No file given.
    let e = SamProposer::load(&SamParams::default()).err().unwrap();
    assert!(e.to_string().contains("weights"), "{e}");

    // Missing file.
    let missing = dir.path().join("nope.safetensors");
    let e = load(&missing, SamVariant::VitB);
    assert!(matches!(e, EncoderError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("nope.safetensors"), "{e}");

    // Not safetensors.
    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"this is not a safetensors file at all").unwrap();
    let e = load(&garbage, SamVariant::Tiny);
    assert!(e.to_string().contains("garbage.safetensors"), "{e}");
    assert!(e.to_string().contains("not a readable safetensors"), "{e}");
    // Empty file too.
    let empty = dir.path().join("empty.safetensors");
    std::fs::write(&empty, b"").unwrap();
    assert!(load(&empty, SamVariant::Tiny)
        .to_string()
        .contains("empty.safetensors"));

    // Safetensors with other tensors.
    let other = dir.path().join("other.safetensors");
    let t: HashMap<String, Tensor> = [(
        "foo.weight".to_string(),
        Tensor::zeros((2, 3), DType::F32, &Device::Cpu).unwrap(),
    )]
    .into_iter()
    .collect();
    candle_core::safetensors::save(&t, &other).unwrap();
    let e = load(&other, SamVariant::Tiny);
    assert!(matches!(e, EncoderError::MissingTensors { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(
        msg.contains("other.safetensors") && msg.contains("image_encoder."),
        "{msg}"
    );

    // Tiny weights read as ViT-B: one message saying so.
    let tiny = tiny_weights(dir.path());
    let e = load(&tiny, SamVariant::VitB);
    let msg = e.to_string();
    assert!(msg.contains("sam-tiny-random.safetensors"), "{msg}");
    assert!(msg.contains("holds SAM tiny weights"), "{msg}");

    // One tensor of the wrong shape: named, with both shapes.
    let mut map = candle_core::safetensors::load(&tiny, &Device::Cpu).unwrap();
    map.insert(
        "mask_decoder.iou_token.weight".into(),
        Tensor::zeros((1, 128), DType::F32, &Device::Cpu).unwrap(),
    );
    let reshaped = dir.path().join("reshaped.safetensors");
    candle_core::safetensors::save(&map, &reshaped).unwrap();
    let e = load(&reshaped, SamVariant::Tiny);
    assert!(matches!(e, EncoderError::WeightShape { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(
        msg.contains("reshaped.safetensors")
            && msg.contains("mask_decoder.iou_token.weight")
            && msg.contains("[1, 256]")
            && msg.contains("[1, 128]"),
        "{msg}"
    );

    // Bad settings are refused before the file is read.
    let e = SamProposer::load(&SamParams {
        weights: tiny,
        variant: SamVariant::Tiny,
        points_per_side: 0,
        ..SamParams::default()
    })
    .err()
    .unwrap();
    assert!(e.to_string().contains("points_per_side"), "{e}");
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> (f32, f32) {
    assert_eq!(a.dims(), b.dims());
    let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let diff = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max);
    let scale = b.iter().map(|y| y.abs()).fold(0.0, f32::max);
    (diff, scale)
}

#[test]
fn mask_decoder_matches_the_reference() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/sam/decoder_fixture.safetensors");
    let fx = candle_core::safetensors::load(&path, &Device::Cpu).unwrap();
    let get = |k: &str| {
        fx.get(k)
            .unwrap_or_else(|| panic!("fixture lacks {k}"))
            .clone()
    };
    let vb = VarBuilder::from_tensors(fx.clone(), DType::F32, &Device::Cpu);
    // Sizes of the fixture (see the script's header).
    let (dim, grid, input) = (64, 16, 256);
    let prompt = PromptEncoder::new(
        dim,
        (grid, grid),
        (input, input),
        16,
        vb.pp("prompt_encoder"),
    )
    .unwrap();
    let decoder = MaskDecoder::new(dim, 3, 3, 64, vb.pp("mask_decoder")).unwrap();

    let points = get("in.points");
    let labels = get("in.labels");
    let emb = get("in.image_embeddings");
    let (sparse, dense) = prompt
        .forward(Some((&points, &labels)), None, None)
        .unwrap();
    let pe = prompt.get_dense_pe().unwrap();
    let mut report = Vec::new();
    for (name, ours, theirs) in [
        ("sparse", &sparse, get("out.sparse")),
        ("dense", &dense, get("out.dense")),
        ("dense_pe", &pe, get("out.dense_pe")),
    ] {
        let (d, s) = max_abs_diff(ours, &theirs);
        report.push(format!("{name}: max |diff| {d:.3e} (max |ref| {s:.3})"));
        assert!(d <= 1e-4 * s.max(1.0), "{name}: {d} (scale {s})");
    }
    for multi in [true, false] {
        let tag = if multi { "multi" } else { "single" };
        let (masks, iou) = decoder.forward(&emb, &pe, &sparse, &dense, multi).unwrap();
        // Tight against the reference with the tanh GELU (what candle computes).
        for (what, ours) in [("masks", &masks), ("iou", &iou)] {
            let (d, s) = max_abs_diff(ours, &get(&format!("out_tanh.{what}_{tag}")));
            report.push(format!(
                "{what}_{tag} vs reference (tanh GELU): max |diff| {d:.3e} (max |ref| {s:.3})"
            ));
            assert!(
                d <= 1e-4 * s.max(1.0),
                "{what}_{tag} (tanh): {d} (scale {s})"
            );
            // Against the reference as shipped (exact GELU): the approximation's error only.
            let (d, s) = max_abs_diff(ours, &get(&format!("out.{what}_{tag}")));
            report.push(format!(
                "{what}_{tag} vs reference (exact GELU): max |diff| {d:.3e} (max |ref| {s:.3})"
            ));
            assert!(
                d <= 2e-3 * s.max(1.0),
                "{what}_{tag} (exact): {d} (scale {s})"
            );
        }
    }
    println!("{}", report.join("\n"));
}
