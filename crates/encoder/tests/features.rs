//! Feature maps on the committed tiny random CLIP: the sliding window equals whole-image CLIP
//! on the crop, geometry and normalisation hold, multi-scale averages, dense maps have the patch
//! grid; loader errors name what is wrong.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use clipgrasp_encoder::preprocess::load_rgb;
use clipgrasp_encoder::{window_crop, DenseParams};
use clipgrasp_encoder::{Clip, EncoderError, WindowParams};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn clip() -> Clip {
    Clip::from_dir(&fixtures().join("tiny-clip"), "tiny-clip").unwrap()
}

#[test]
fn window_cell_is_clip_of_its_crop() {
    let c = clip();
    let img = load_rgb(&fixtures().join("images/blocks_100x75.png")).unwrap();
    let p = WindowParams {
        window: 30,
        stride: 16,
        batch: 5,
        ..WindowParams::default()
    };
    let fm = c
        .window_features(&img, &p, &clipgrasp_core::Silent)
        .unwrap();
    assert_eq!((fm.h, fm.w, fm.dim), (75 / 16, 100 / 16, 24));
    assert_eq!(fm.centre(1, 2), (40.0, 24.0));
    for (i, j) in [(0, 0), (1, 3), (3, 5)] {
        let crop = window_crop(&img, i, j, 16, 30);
        let e = &c.embed_images(&[crop]).unwrap()[0];
        let d = fm
            .cell(i, j)
            .iter()
            .zip(e)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(d < 1e-5, "cell ({i},{j}) differs from its crop by {d}");
        let n: f32 = fm.cell(i, j).iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-4);
    }
    // cells at different places differ (the map is not constant)
    assert_ne!(fm.cell(0, 0), fm.cell(3, 5));
}

#[test]
fn multiscale_is_normalised_mean_of_scales() {
    let c = clip();
    let img = load_rgb(&fixtures().join("images/noise_48x40.png")).unwrap();
    let one = |w| {
        c.window_features(
            &img,
            &WindowParams {
                window: w,
                stride: 16,
                ..WindowParams::default()
            },
            &clipgrasp_core::Silent,
        )
        .unwrap()
    };
    let (a, b) = (one(20), one(40));
    let ms = c
        .window_features(
            &img,
            &WindowParams {
                scales: vec![20, 40],
                stride: 16,
                ..WindowParams::default()
            },
            &clipgrasp_core::Silent,
        )
        .unwrap();
    let (x, y, z) = (a.cell(1, 2), b.cell(1, 2), ms.cell(1, 2));
    let s: Vec<f32> = x.iter().zip(y).map(|(p, q)| p + q).collect();
    let n = s.iter().map(|v| v * v).sum::<f32>().sqrt();
    for (k, v) in z.iter().enumerate() {
        assert!((v - s[k] / n).abs() < 1e-5);
    }
}

#[test]
fn dense_grid_follows_patches() {
    let c = clip();
    let img = load_rgb(&fixtures().join("images/blocks_100x75.png")).unwrap();
    let fm = c.dense_features(&img, &DenseParams { size: 48 }).unwrap();
    // short side 75 -> 48 (6 patches of 8); long side 100 * 48 / 75 = 64 -> 8 patches
    assert_eq!((fm.h, fm.w), (6, 8));
    assert!((fm.cell_w - 12.5).abs() < 1e-6 && (fm.cell_h - 12.5).abs() < 1e-6);
    for i in 0..fm.h {
        for j in 0..fm.w {
            let n: f32 = fm.cell(i, j).iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-4);
        }
    }
}

#[test]
fn bad_models_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let src = fixtures().join("tiny-clip");
    std::fs::copy(
        src.join("model.safetensors"),
        dir.path().join("model.safetensors"),
    )
    .unwrap();
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("config.json")).unwrap()).unwrap();
    // one vision layer more than the checkpoint has: its 16 tensors are missing
    let mut more = cfg.clone();
    more["vision_config"]["num_hidden_layers"] = 4.into();
    std::fs::write(dir.path().join("config.json"), more.to_string()).unwrap();
    match Clip::from_dir(dir.path(), "x") {
        Err(EncoderError::MissingTensors { count, names, .. }) => {
            assert_eq!(count, 16);
            assert!(
                names.contains("vision_model.encoder.layers.3.mlp.fc1.weight"),
                "{names}"
            );
        }
        other => panic!("expected MissingTensors, got {other:?}"),
    }
    // a wider projection than the checkpoint has: shape error naming the tensor
    let mut wide = cfg;
    wide["projection_dim"] = 32.into();
    std::fs::write(dir.path().join("config.json"), wide.to_string()).unwrap();
    match Clip::from_dir(dir.path(), "x") {
        Err(EncoderError::Shape {
            name,
            expected,
            found,
        }) => {
            assert!(name.ends_with("projection.weight"), "{name}");
            assert_eq!(expected[0], 32);
            assert_eq!(found[0], 24);
        }
        other => panic!("expected Shape, got {other:?}"),
    }
    std::fs::remove_file(dir.path().join("model.safetensors")).unwrap();
    assert!(matches!(
        Clip::from_dir(dir.path(), "x"),
        Err(EncoderError::NoWeights { .. })
    ));
}
