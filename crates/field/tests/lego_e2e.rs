//! End-to-end: train on a few real lego views at low resolution and check held-out PSNR.
//! Run in release mode (`cargo test --release`); takes a few seconds there.

use std::path::PathBuf;

use clipgrasp_data::load_transforms;
use clipgrasp_field::metrics::psnr;
use clipgrasp_field::{laplacian_energy, render_view, RgbConfig, TrainImages, Trainer};

fn lego() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/lego/transforms_train.json");
    if p.exists() {
        Some(p)
    } else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must provide ../shared/data/lego"
        );
        eprintln!("skipping: {} not found", p.display());
        None
    }
}

/// 24 training views and 3 held-out ones of lego at 100x100 (downscale 8).
fn small_lego(path: &std::path::Path) -> (clipgrasp_data::Dataset, Vec<clipgrasp_data::Frame>) {
    let mut ds = load_transforms(path).expect("lego parses");
    let all = std::mem::take(&mut ds.frames);
    let held: Vec<_> = all.iter().skip(5).step_by(29).cloned().collect();
    ds.frames = all
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 29 != 5)
        .map(|(_, f)| f.clone())
        .step_by(3)
        .collect();
    assert!(ds.frames.len() >= 20 && held.len() == 3);
    (ds, held)
}

fn small_config() -> RgbConfig {
    RgbConfig {
        max_steps: 500,
        batch_rays: 2048,
        coarse_points: 32 * 32 * 32,
        coarse_steps: 100,
        fine_points: vec![64 * 64 * 64],
        fine_at: vec![0.0],
        ..RgbConfig::default()
    }
}

fn train(ds: &clipgrasp_data::Dataset, cfg: RgbConfig) -> Trainer {
    let images = ds.load_images_rgba(8).expect("images load");
    let mut t = Trainer::new(cfg, TrainImages::new(images), ds.default_aabb()).expect("trainer");
    while !t.done() {
        t.step().expect("step");
    }
    t
}

#[test]
fn small_lego_training_reaches_psnr_threshold() {
    let Some(path) = lego() else { return };
    let (ds, held) = small_lego(&path);
    let t = train(&ds, small_config());
    assert_eq!(
        t.state.stage, 1,
        "went through the coarse stage into the fine grid"
    );
    let test = clipgrasp_data::Dataset { frames: held, ..ds };
    let gt = test.load_images([1.0; 3], 8).expect("held-out images");
    let mut scores = vec![];
    for (cam, img) in &gt {
        let v = render_view(&t.field, t.occupancy(), cam, &t.march_params());
        scores.push(psnr(&v.rgb, &img.pixels));
    }
    let mean = scores.iter().sum::<f64>() / scores.len() as f64;
    eprintln!("held-out PSNR {scores:?}, mean {mean:.2}");
    assert!(mean > 26.0, "held-out PSNR {mean:.2} dB");
}

#[test]
fn smoothness_prior_smooths_the_trained_grids() {
    let Some(path) = lego() else { return };
    let (ds, _) = small_lego(&path);
    let cfg = RgbConfig {
        max_steps: 300,
        ..small_config()
    };
    let plain = train(&ds, cfg.clone());
    let smooth = train(
        &ds,
        RgbConfig {
            tv_density: 1e-2,
            tv_sh: 1e-2,
            ..cfg
        },
    );
    let energy = |t: &Trainer| {
        let f = &t.field;
        (
            laplacian_energy(&f.geom, &f.density, 1, 1.0),
            laplacian_energy(&f.geom, &f.sh, f.channels(), 1.0),
        )
    };
    let (e_plain, e_smooth) = (energy(&plain), energy(&smooth));
    eprintln!("prior energy (density, sh): without {e_plain:?}, with {e_smooth:?}");
    assert!(
        e_smooth.0 < 0.8 * e_plain.0 && e_smooth.1 < 0.8 * e_plain.1,
        "the prior did not smooth the grids: without {e_plain:?}, with {e_smooth:?}"
    );
}
