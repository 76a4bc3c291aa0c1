//! `clipgrasp train-clip`: a tiny run trains, exports, evaluates and resumes; bad input gives
//! one `error:` line and exit 2 without touching earlier output.

use std::path::Path;
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
}

fn assert_bad(o: Output, needle: &str) {
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(lines[0].contains(needle), "{needle:?} not in {e}");
    assert!(!e.contains("panicked"), "{e}");
}

const TINY: &str = r#"{"scenes": 2, "views_per_scene": 2, "view_px": 96, "window_max": 48,
  "batch": 16, "steps": 2, "checkpoint_every": 1,
  "model": {"image_size": 32, "patch_size": 16, "vision_width": 32, "vision_layers": 1,
            "vision_heads": 2, "text_width": 32, "text_layers": 1, "text_heads": 2,
            "context_length": 16, "projection_dim": 16}}"#;

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run clipgrasp")
}

#[test]
fn tiny_run_trains_exports_evaluates_and_resumes() {
    let d = tempfile::tempdir().expect("tempdir");
    let cfg = d.path().join("tiny.json");
    std::fs::write(&cfg, TINY).expect("write config");
    let out = d.path().join("m");
    let (c, o) = (cfg.to_str().expect("utf8"), out.to_str().expect("utf8"));
    let r = run(&[
        "train-clip",
        "--config",
        c,
        "--out",
        o,
        "--eval-seeds",
        "0..1",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for f in [
        "config.json",
        "model.safetensors",
        "preprocessor_config.json",
        "training_words.json",
        "train_config.json",
        "train_log.jsonl",
        "eval.json",
        "checkpoint/state.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(stdout.contains("all (scene)"), "{stdout}");
    let log = |p: &Path| std::fs::read_to_string(p).expect("log").lines().count();
    assert_eq!(log(&out.join("train_log.jsonl")), 2);
    // running again without --resume is refused and changes nothing
    let before = std::fs::read(out.join("model.safetensors")).expect("weights");
    assert_bad(
        run(&["train-clip", "--config", c, "--out", o]),
        "pass --resume",
    );
    assert_eq!(
        before,
        std::fs::read(out.join("model.safetensors")).expect("weights")
    );
    // --resume of a run killed before its first checkpoint (only its log is there) starts
    // it afresh and rewrites the log
    let fresh = d.path().join("fresh");
    std::fs::create_dir(&fresh).expect("mkdir");
    std::fs::write(fresh.join("train_log.jsonl"), "{\"step\":0}\n{\"st").expect("write");
    let f = fresh.to_str().expect("utf8");
    let r = run(&[
        "train-clip",
        "--config",
        c,
        "--out",
        f,
        "--resume",
        "--eval-seeds",
        "0..1",
    ]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{e}");
    assert!(e.contains("starting a new run"), "{e}");
    assert_eq!(log(&fresh.join("train_log.jsonl")), 2);
    // --resume with more steps continues from step 2
    let r = run(&[
        "train-clip",
        "--config",
        c,
        "--out",
        o,
        "--resume",
        "--steps",
        "3",
        "--eval-seeds",
        "0..1",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(log(&out.join("train_log.jsonl")), 3);
    // the exported model evaluates on its own and `clip text` warns about unknown words
    let r = run(&["train-clip", "--eval", o, "--eval-seeds", "3..4"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let r = run(&["clip", "text", "--model", o, "a red teapot"]);
    assert!(r.status.success());
    let e = String::from_utf8_lossy(&r.stderr);
    let w: Vec<&str> = e
        .lines()
        .filter(|l| l.starts_with("warning: words never seen in training: "))
        .collect();
    assert!(w.len() == 1 && w[0].ends_with("teapot"), "{e}");
}

#[test]
fn bad_input_exits_2() {
    let d = tempfile::tempdir().expect("tempdir");
    let o = d.path().join("x");
    let o = o.to_str().expect("utf8");
    assert_bad(
        run(&["train-clip", "--out", o, "--eval-seeds", "5..2"]),
        "empty range",
    );
    assert_bad(run(&["train-clip", "--out", o, "--batch", "1"]), "batch");
    // --resume where nothing can be resumed and the folder holds what is not ours
    std::fs::create_dir(d.path().join("x")).expect("mkdir");
    std::fs::write(d.path().join("x/notes.txt"), "keep").expect("write");
    assert_bad(
        run(&["train-clip", "--out", o, "--resume"]),
        "no checkpoint/state.json (but holds notes.txt)",
    );
    assert_eq!(
        std::fs::read_dir(d.path().join("x")).expect("dir").count(),
        1,
        "nothing written"
    );
    std::fs::remove_dir_all(d.path().join("x")).expect("rm");
    assert_bad(
        run(&[
            "train-clip",
            "--eval",
            "models/clipgrasp-tiny",
            "--eval-seeds",
            "999..1001",
        ]),
        "training range",
    );
    assert!(!d.path().join("x").exists(), "nothing written");
    std::fs::write(d.path().join("f.txt"), "keep").expect("write");
    assert_bad(
        run(&[
            "train-clip",
            "--out",
            d.path().to_str().expect("utf8"),
            "--steps",
            "1",
        ]),
        "not empty",
    );
}
