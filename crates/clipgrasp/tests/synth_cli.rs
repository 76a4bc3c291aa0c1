//! End-to-end tests of `clipgrasp synth`: a small scene is written and re-written, bad
//! arguments exit with code 2 and a one-line error, foreign folders are left untouched.

use std::path::Path;
use std::process::{Command, Output};

fn synth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
        .arg("synth")
        .args(args)
        .output()
        .expect("run clipgrasp")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn writes_a_scene_and_rewrites_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("scene");
    let o = out.to_str().expect("utf-8 path");
    let r = synth(&["--seed", "4", "--out", o, "--views", "3", "--size", "32"]);
    assert!(r.status.success(), "{}", stderr(&r));
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(
        stdout.contains("5 objects") && stdout.contains("3 views 32x32"),
        "{stdout}"
    );
    for f in [
        "scene.json",
        "transforms.json",
        "transforms_train.json",
        "transforms_test.json",
        "images/frame_0002.png",
        "depth/frame_0002.png",
        "instance/frame_0002.png",
        "class/frame_0002.png",
        "part/frame_0002.png",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let first = std::fs::read(out.join("scene.json")).expect("scene");
    // A previous synth output may be overwritten; fewer views leave no stale frames.
    let r = synth(&["--seed", "4", "--out", o, "--views", "2", "--size", "32"]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(!out.join("images/frame_0002.png").exists());
    assert_ne!(first, std::fs::read(out.join("scene.json")).expect("scene"));
    let scene: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("scene.json")).expect("scene"))
            .expect("json");
    assert_eq!(scene["views"].as_array().map(|v| v.len()), Some(2));
}

fn assert_bad(args: &[&str], needle: &str, out: &Path) {
    let r = synth(args);
    assert_eq!(r.status.code(), Some(2), "{args:?}: {}", stderr(&r));
    let e = stderr(&r);
    assert!(e.contains(needle), "{args:?}: {e}");
    assert!(!e.contains("panicked"), "{e}");
    assert!(!out.join("scene.json").exists(), "{args:?} wrote output");
}

#[test]
fn bad_arguments_exit_2_with_a_clear_error() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("never");
    let o = out.to_str().expect("utf-8 path");
    assert_bad(&["--out", o, "--views", "0"], "views", &out);
    assert_bad(&["--out", o, "--size", "0"], "size", &out);
    assert_bad(
        &["--out", o, "--classes", "mug,teapot"],
        "unknown class \"teapot\"",
        &out,
    );
    assert_bad(&["--out", o, "--classes", "teapot"], "banana", &out);
    assert_bad(&["--out", o, "--spp", "0"], "samples_per_pixel", &out);
    assert_bad(&["--out", o, "--objects", "500"], "objects", &out);
    assert_bad(&["--views", "3"], "--out", &out);
    assert_bad(
        &[
            "--out",
            o,
            "--objects",
            "16",
            "--classes",
            "airplane",
            "--views",
            "1",
        ],
        "could not place 16 objects",
        &out,
    );
    assert!(!out.exists(), "bad arguments created the output folder");
}

#[test]
fn refuses_a_foreign_non_empty_folder_unless_forced() {
    let dir = tempfile::tempdir().expect("tmp");
    std::fs::write(dir.path().join("notes.txt"), "mine").expect("write");
    let o = dir.path().to_str().expect("utf-8 path");
    assert_bad(
        &["--out", o, "--views", "1", "--size", "16"],
        "--force",
        dir.path(),
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("notes.txt")).expect("kept"),
        "mine"
    );
    let r = synth(&["--out", o, "--views", "1", "--size", "16", "--force"]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(dir.path().join("scene.json").is_file());
    assert!(dir.path().join("notes.txt").is_file());
}
