//! The encoder's CLI end to end on the committed tiny random CLIP: `clip text|image` JSON,
//! `encode` (window and dense, cache reuse, index.json), `heatmap2d`, and bad input -> exit 2.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../encoder/fixtures")
}

fn model() -> String {
    fixtures().join("tiny-clip").display().to_string()
}

#[test]
fn clip_text_and_image_print_normalised_json() {
    let o = bin()
        .args([
            "clip",
            "text",
            "--model",
            &model(),
            "a red mug",
            "the handle",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0]["text"], "a red mug");
    let e: Vec<f64> = serde_json::from_value(lines[0]["embedding"].clone()).unwrap();
    assert_eq!(e.len(), 24);
    assert!((e.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-4);
    assert_eq!(lines[0]["ids"][0], 49406);

    let img = fixtures().join("images/noise_48x40.png");
    let o = bin()
        .args(["clip", "image", "--model", &model()])
        .arg(&img)
        .output()
        .unwrap();
    assert!(o.status.success());
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["width"], 48);
}

fn exit2(args: &[&str], needle: &str) {
    let o = bin().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_input_exits_2_with_a_clear_line() {
    let m = model();
    exit2(&["clip", "text", "--model", &m, ""], "empty");
    exit2(
        &["clip", "text", "--model", "/no/such/dir", "x"],
        "no such folder",
    );
    let not_img = fixtures().join("reference.json");
    exit2(
        &["clip", "image", "--model", &m, not_img.to_str().unwrap()],
        "cannot read image",
    );
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("config.json"), "{}").unwrap();
    std::fs::write(dir.path().join("model.safetensors"), b"garbage").unwrap();
    exit2(
        &["clip", "text", "--model", dir.path().to_str().unwrap(), "x"],
        "safetensors",
    );
}

#[test]
fn encode_window_and_dense_with_cache_and_heatmap() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir_all(d.join("train")).unwrap();
    for (k, n) in ["noise_48x40.png", "blocks_100x75.png"].iter().enumerate() {
        std::fs::copy(
            fixtures().join("images").join(n),
            d.join(format!("train/r_{k}.png")),
        )
        .unwrap();
    }
    // Blender layout: file paths without extension
    let tj = serde_json::json!({"camera_angle_x": 0.7, "frames": [
        {"file_path": "./train/r_0", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]},
        {"file_path": "./train/r_1", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]});
    std::fs::write(d.join("transforms.json"), tj.to_string()).unwrap();
    let data = d.join("transforms.json");
    let out = d.join("feat");
    let run = |mode: &str| {
        let o = bin()
            .args([
                "encode",
                "--model",
                &model(),
                "--mode",
                mode,
                "--stride",
                "16",
            ])
            .args(["--window", "24", "--dense-size", "32"])
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let first = run("window");
    assert!(first.contains("0 cached, 2 to encode"), "{first}");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("index.json")).unwrap()).unwrap();
    assert_eq!(index["mode"], "window");
    let f1 = index["frames"][1]["features"].as_str().unwrap().to_string();
    let fm = clipgrasp_encoder::load_feature_map(&out.join(&f1)).unwrap();
    assert_eq!((fm.map.h, fm.map.w, fm.map.dim), (75 / 16, 100 / 16, 24));
    assert_eq!(fm.meta["mode"], "window");
    let second = run("window");
    assert!(second.contains("2 cached, 0 to encode"), "{second}");

    // New weights in the same model folder are not taken for the old ones: the maps are
    // encoded again (the cache key holds the weights' sha256, and so does index.json).
    let copy = d.join("model-copy");
    std::fs::create_dir_all(&copy).unwrap();
    for e in std::fs::read_dir(model()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), copy.join(e.file_name())).unwrap();
    }
    let out2 = d.join("feat-copy");
    let encode_copy = || {
        let o = bin()
            .args([
                "encode", "--mode", "window", "--stride", "16", "--window", "24",
            ])
            .arg("--model")
            .arg(&copy)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(&out2)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let index: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out2.join("index.json")).unwrap())
                .unwrap();
        (String::from_utf8_lossy(&o.stderr).to_string(), index)
    };
    let (log, before) = encode_copy();
    assert!(log.contains("0 cached, 2 to encode"), "{log}");
    let (log, _) = encode_copy();
    assert!(log.contains("2 cached, 0 to encode"), "{log}");
    // Nudge the lowest mantissa byte of the weights file's last value.
    let weights = copy.join("model.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let at = bytes.len() - 4;
    bytes[at] ^= 1;
    std::fs::write(&weights, bytes).unwrap();
    let (log, after) = encode_copy();
    assert!(log.contains("0 cached, 2 to encode"), "{log}");
    assert!(before["model_sha256"].is_string(), "{before}");
    assert_ne!(before["model_sha256"], after["model_sha256"]);
    assert_eq!(before["model"], after["model"]);
    run("dense");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("index.json")).unwrap()).unwrap();
    let fd = index["frames"][1]["features"].as_str().unwrap();
    assert_ne!(fd, f1);
    let dm = clipgrasp_encoder::load_feature_map(&out.join(fd)).unwrap();
    assert_eq!((dm.map.h, dm.map.w), (4, 5));

    let png = d.join("heat.png");
    let o = bin()
        .args([
            "heatmap2d",
            "--model",
            &model(),
            "--windows",
            "16,24",
            "--stride",
            "8",
        ])
        .arg("--image")
        .arg(d.join("train/r_1.png"))
        .arg("--out")
        .arg(&png)
        .arg("a red block")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let im = image::open(&png).unwrap();
    assert_eq!(im.width(), 3 * 100 + 2 * 4);
}

/// `encode --mode regions`: the graph proposer writes a region table with index maps; a
/// missing or broken SAM weights file is one clear line, exit 2, and nothing is created.
#[test]
fn encode_regions_and_bad_sam_weights() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir_all(d.join("train")).unwrap();
    std::fs::copy(
        fixtures().join("images/blocks_100x75.png"),
        d.join("train/r_0.png"),
    )
    .unwrap();
    let tj = serde_json::json!({"camera_angle_x": 0.7, "frames": [
        {"file_path": "./train/r_0", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]});
    std::fs::write(d.join("transforms.json"), tj.to_string()).unwrap();
    let data = d.join("transforms.json").display().to_string();
    let out = d.join("feat");
    let o = bin()
        .args([
            "encode",
            "--model",
            &model(),
            "--mode",
            "regions",
            "--data",
            &data,
        ])
        .args(["--fh-scales", "50,500", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("index.json")).unwrap()).unwrap();
    assert_eq!(index["mode"], "regions");
    assert_eq!(index["levels"].as_array().unwrap().len(), 2);
    let file = out.join(index["frames"][0]["features"].as_str().unwrap());
    let l = clipgrasp_encoder::load_feature_levels(&file).unwrap();
    assert_eq!(l.levels.len(), 2);
    assert_eq!((l.levels[0].h, l.levels[0].w), (75 / 4, 100 / 4));

    let bad = d.join("feat_sam");
    for weights in [d.join("no_such.safetensors"), d.join("transforms.json")] {
        let o = bin()
            .args([
                "encode",
                "--model",
                &model(),
                "--mode",
                "regions",
                "--data",
                &data,
            ])
            .args(["--proposer", "sam", "--sam-weights"])
            .arg(&weights)
            .arg("--out")
            .arg(&bad)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(
            err.contains(weights.file_name().unwrap().to_str().unwrap()),
            "{err}"
        );
        assert!(!bad.exists(), "nothing written for a bad weights file");
    }
}
