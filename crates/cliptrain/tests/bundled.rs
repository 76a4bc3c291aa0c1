//! The committed model `models/clipgrasp-tiny` loads and ranks the right description first
//! for most windows of evaluation scenes (seeds below 1000, never trained on).

#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use clipgrasp_cliptrain::{eval_windows, EvalConfig};
use clipgrasp_encoder::Clip;

fn bundled() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/clipgrasp-tiny")
}

/// Windows and region crops of two evaluation scenes, two views each.
fn eval_small(clip: &Clip) -> clipgrasp_cliptrain::EvalReport {
    let cfg = EvalConfig {
        seeds: vec![7, 8],
        views: 2,
        cells_per_view: 30,
        ..EvalConfig::default()
    };
    eval_windows(clip, &cfg).unwrap()
}

#[test]
fn bundled_model_ranks_the_right_description_first() {
    let dir = bundled();
    let clip = Clip::load(&dir.to_string_lossy()).unwrap();
    assert!(
        clip.training_words.is_some(),
        "training_words.json is missing"
    );
    let r = eval_small(&clip);
    for t in &r.tasks {
        println!(
            "{:<22} {:5.1} % ({}/{})",
            t.task,
            100.0 * t.accuracy,
            t.correct,
            t.windows
        );
    }
    let all = r.task("all (scene)").unwrap();
    assert!(all.windows >= 50, "only {} windows", all.windows);
    assert!(
        all.accuracy >= 0.6,
        "top-1 among the scene's descriptions: {:.1} % of {} windows",
        100.0 * all.accuracy,
        all.windows
    );
    // what the model card says it knows: colours, and objects within a scene
    let colour = r.task("colour").unwrap();
    assert!(
        colour.windows >= 10 && colour.accuracy >= 0.6,
        "colour: {colour:?}"
    );
    let cc = r.task("colour+class (scene)").unwrap();
    assert!(
        cc.windows >= 10 && cc.accuracy >= 0.5,
        "colour+class: {cc:?}"
    );
    // and shape classes without their colour (trained by the anchor cross-entropy; the
    // first bundled model, without it, had 18.8 % on seeds 0..20)
    let class = r.task("class").unwrap();
    assert!(
        class.windows >= 10 && class.accuracy >= 0.5,
        "class: {class:?}"
    );
}

#[test]
fn bundled_model_knows_its_words_only() {
    let clip = Clip::load(&bundled().to_string_lossy()).unwrap();
    assert!(clip.unknown_words("The red mug, the table").is_empty());
    // the model card: handles were seen, banana stems never
    assert!(clip.unknown_words("the handle of a red mug").is_empty());
    assert_eq!(clip.unknown_words("the stem of a banana"), ["stem"]);
    assert_eq!(
        clip.unknown_words("a red teapot on the table"),
        ["teapot", "on"]
    );
}

/// The fine-tuned model `models/clipgrasp-tiny-regions` (its model card): trained on region
/// crops too, it ranks region crops right, and it knows every part word of the generator.
#[test]
fn region_model_ranks_region_crops_and_knows_every_part() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/clipgrasp-tiny-regions");
    let clip = Clip::load(&dir.to_string_lossy()).unwrap();
    let r = eval_small(&clip);
    // the window-only bundled model ranks 1 % of object crops and 2 % of part crops right
    let rc = r.task("class (region crops)").unwrap();
    assert!(
        rc.windows >= 10 && rc.accuracy >= 0.6,
        "class (region crops): {rc:?}"
    );
    let rp = r.task("part (world, region crops)").unwrap();
    assert!(
        rp.windows >= 10 && rp.accuracy >= 0.6,
        "part (world, region crops): {rp:?}"
    );
    let class = r.task("class").unwrap();
    assert!(class.accuracy >= 0.5, "class: {class:?}");
    assert!(clip.unknown_words("the stem of a banana").is_empty());
    assert!(clip.unknown_words("the legs of a chair").is_empty());
}

/// The bundled model `models/clipgrasp-tiny-parts` (its model card): the region model
/// fine-tuned with centre-labelled part windows (`--part-centre 0.1`). It keeps the region
/// model's skills and ranks part windows right more often than the region model does.
#[test]
fn parts_model_ranks_part_windows_better_than_the_region_model() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models");
    let parts = Clip::load(&root.join("clipgrasp-tiny-parts").to_string_lossy()).unwrap();
    let regions = Clip::load(&root.join("clipgrasp-tiny-regions").to_string_lossy()).unwrap();
    let (rp, rr) = (eval_small(&parts), eval_small(&regions));
    for t in &rp.tasks {
        let o = rr.task(&t.task).map_or(f64::NAN, |o| 100.0 * o.accuracy);
        println!(
            "{:<28} parts {:5.1} % regions {:5.1} % ({} windows)",
            t.task,
            100.0 * t.accuracy,
            o,
            t.windows
        );
    }
    for task in ["class", "colour+class (scene)", "class (region crops)"] {
        let t = rp.task(task).unwrap();
        assert!(t.windows >= 10 && t.accuracy >= 0.5, "{task}: {t:?}");
    }
    let (p, r) = (
        rp.task("part (world)").unwrap(),
        rr.task("part (world)").unwrap(),
    );
    assert_eq!(p.windows, r.windows);
    assert!(
        p.correct > r.correct,
        "part windows: parts model {}/{}, region model {}/{}",
        p.correct,
        p.windows,
        r.correct,
        r.windows
    );
    assert!(parts.unknown_words("the stem of a banana").is_empty());
}
