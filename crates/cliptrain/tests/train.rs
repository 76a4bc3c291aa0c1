//! Training on a tiny configuration: the loss falls, checkpoints resume exactly, the exported
//! model round-trips through `Clip::load`, the batched text path equals the per-text path.

#![allow(clippy::unwrap_used)]

use clipgrasp_cliptrain::ScenePool;
use clipgrasp_cliptrain::{export_model, ModelShape, TrainClipConfig, Trainer};
use clipgrasp_encoder::Clip;

fn tiny() -> TrainClipConfig {
    TrainClipConfig {
        scenes: 3,
        views_per_scene: 2,
        view_px: 96,
        window_min: 24,
        window_max: 48,
        batch: 24,
        steps: 40,
        warmup_steps: 5,
        lr: 3e-3,
        model: ModelShape {
            image_size: 32,
            patch_size: 16,
            vision_width: 32,
            vision_layers: 1,
            vision_heads: 2,
            text_width: 32,
            text_layers: 1,
            text_heads: 2,
            context_length: 16,
            projection_dim: 16,
        },
        ..TrainClipConfig::default()
    }
}

fn pool(c: &TrainClipConfig) -> ScenePool {
    let seeds: Vec<u64> = (c.scene_seed_start..c.scene_seed_start + c.scenes as u64).collect();
    ScenePool::render(&seeds, (3, 4), c.views_per_scene, c.view_px, 1).unwrap()
}

/// The tiny configuration with f32 export, its pool and a trainer after three steps.
fn three_f32_steps() -> (TrainClipConfig, ScenePool, Trainer) {
    let c = TrainClipConfig {
        steps: 3,
        export_f16: false,
        ..tiny()
    };
    let p = pool(&c);
    let mut t = Trainer::new(c.clone()).unwrap();
    for _ in 0..3 {
        t.train_step(&p).unwrap();
    }
    (c, p, t)
}

/// Every parameter of `a` equals `b`'s, bit for bit.
fn assert_same_tensors(a: &Trainer, b: &Trainer) {
    let (x, y) = (a.tensors().unwrap(), b.tensors().unwrap());
    assert_eq!(x.len(), y.len());
    for (n, tx) in &x {
        let vx: Vec<f32> = tx.flatten_all().unwrap().to_vec1().unwrap();
        let vy: Vec<f32> = y[n].flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(max_diff(&vx, &vy), 0.0, "{n}");
    }
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn a_few_steps_decrease_the_loss() {
    let c = tiny();
    let p = pool(&c);
    let mut t = Trainer::new(c.clone()).unwrap();
    // a fixed probe batch (of a step index never trained on)
    let probe = t.batch(&p, 10_000).unwrap();
    let before = t.loss(&probe).unwrap();
    let mut first = Vec::new();
    for _ in 0..c.steps {
        first.push(t.train_step(&p).unwrap().loss);
    }
    let after = t.loss(&probe).unwrap();
    println!(
        "probe loss {before:.4} -> {after:.4}; train loss {:.4} -> {:.4}",
        first[0],
        first[first.len() - 1]
    );
    assert!(before.is_finite() && after.is_finite());
    assert!(after < 0.9 * before, "probe loss {before} -> {after}");
    assert!(!t.words.is_empty() && t.words.contains("the"));
}

#[test]
fn resume_continues_exactly() {
    let c = TrainClipConfig { steps: 4, ..tiny() };
    let p = pool(&c);
    let mut straight = Trainer::new(c.clone()).unwrap();
    for _ in 0..4 {
        straight.train_step(&p).unwrap();
    }
    let d = tempfile::tempdir().unwrap();
    let mut a = Trainer::new(c.clone()).unwrap();
    a.train_step(&p).unwrap();
    a.train_step(&p).unwrap();
    a.save_checkpoint(d.path()).unwrap();
    let mut b = Trainer::resume(d.path(), c.clone()).unwrap();
    assert_eq!(b.step, 2);
    b.train_step(&p).unwrap();
    b.train_step(&p).unwrap();
    assert_same_tensors(&straight, &b);
    // another configuration is refused
    let other = TrainClipConfig { lr: 1e-4, ..c };
    let e = Trainer::resume(d.path(), other).err().unwrap().to_string();
    assert!(e.contains("different configuration"), "{e}");
}

#[test]
fn export_round_trips_through_clip_load() {
    let (c, p, t) = three_f32_steps();
    let mem = t.clip().unwrap();
    let d = tempfile::tempdir().unwrap();
    export_model(&t, d.path()).unwrap();
    let loaded = Clip::load(&d.path().to_string_lossy()).unwrap();
    let texts = ["a red mug", "the handle of a mug", "the table"];
    for s in texts {
        let (ia, a) = mem.embed_text(s).unwrap();
        let (ib, b) = loaded.embed_text(s).unwrap();
        assert_eq!(ia, ib);
        assert!(max_diff(&a, &b) < 1e-6, "{s}: {}", max_diff(&a, &b));
    }
    let imgs: Vec<_> = p.views.iter().map(|v| v.rgb.clone()).collect();
    let ea = mem.embed_images(&imgs).unwrap();
    let eb = loaded.embed_images(&imgs).unwrap();
    for (a, b) in ea.iter().zip(&eb) {
        assert!(max_diff(a, b) < 1e-5, "{}", max_diff(a, b));
    }
    // the trained vocabulary comes along; unknown words are listed
    assert_eq!(loaded.training_words, mem.training_words);
    assert_eq!(loaded.unknown_words("the teapot"), ["teapot"]);
    // batched texts equal one-by-one texts; the differentiable forward equals the fused one
    let ids: Vec<Vec<u32>> = texts.iter().map(|s| t.ids(s).unwrap()).collect();
    let m = t.model(false).unwrap();
    let md = t.model(true).unwrap();
    let batch: Vec<Vec<f32>> = md.text.forward_batch(&ids).unwrap().to_vec2().unwrap();
    for (k, i) in ids.iter().enumerate() {
        let one: Vec<f32> = m.text.forward_ids(i).unwrap().to_vec1().unwrap();
        assert!(
            max_diff(&one, &batch[k]) < 1e-5,
            "{}",
            max_diff(&one, &batch[k])
        );
    }
    // f16 export: same directions up to half-precision rounding
    let c16 = TrainClipConfig {
        export_f16: true,
        ..c
    };
    let mut t16 = Trainer::new(c16).unwrap();
    t16.train_step(&p).unwrap();
    let d16 = tempfile::tempdir().unwrap();
    export_model(&t16, d16.path()).unwrap();
    let l16 = Clip::load(&d16.path().to_string_lossy()).unwrap();
    let a = t16.clip().unwrap().embed_text("a red mug").unwrap().1;
    let b = l16.embed_text("a red mug").unwrap().1;
    let cos: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    assert!(cos > 0.999, "f16 cos {cos}");
}

#[test]
fn init_from_an_export_starts_where_it_ended_and_refuses_other_shapes() {
    let (c, _, t) = three_f32_steps();
    let d = tempfile::tempdir().unwrap();
    export_model(&t, d.path()).unwrap();
    // another seed would give other random weights: the init replaces all of them
    let ft = Trainer::new(TrainClipConfig {
        seed: 7,
        init: Some(d.path().to_path_buf()),
        ..c.clone()
    })
    .unwrap();
    assert_same_tensors(&t, &ft);
    assert_eq!(ft.words, t.words);
    // a model of another shape names the tensor and both shapes
    let mut wide = c.clone();
    wide.model.vision_width = 48;
    wide.init = Some(d.path().to_path_buf());
    let e = Trainer::new(wide).err().unwrap().to_string();
    assert!(
        e.contains("model.safetensors") && e.contains("[32]") && e.contains("[48]"),
        "{e}"
    );
}
