//! The `train rgb` / `render` / `eval rgb` command line: bad input gives one line and exit 2
//! without touching earlier output; a SIGKILLed training resumes from its checkpoint.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
}

fn lego_dir() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/lego");
    if p.join("transforms_train.json").exists() {
        Some(p)
    } else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must provide ../shared/data/lego"
        );
        None
    }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts exit code 2 and a single `error:` line mentioning `needle`.
fn assert_bad(o: Output, needle: &str) {
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(lines[0].contains(needle), "{needle:?} not in {e}");
    assert!(!e.contains("panicked"), "{e}");
    // The cause reads once: no part of the message after a ": " comes again.
    let parts: Vec<&str> = lines[0].split(": ").filter(|p| p.len() > 3).collect();
    for (i, p) in parts.iter().enumerate() {
        assert!(!parts[i + 1..].contains(p), "{p:?} repeated in {e}");
    }
}

fn write_png(p: &Path, w: u32, h: u32) {
    image::RgbaImage::from_pixel(w, h, image::Rgba([9, 99, 199, 255]))
        .save(p)
        .expect("png");
}

const POSE: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";

#[test]
fn bad_datasets_exit_2_with_one_line() {
    let d = tempfile::tempdir().expect("tmp");
    let dir = d.path();
    write_png(&dir.join("a.png"), 8, 8);
    write_png(&dir.join("b.png"), 9, 8);
    let png = std::fs::read(dir.join("a.png")).expect("png");
    std::fs::write(dir.join("cut.png"), &png[..png.len() / 2]).expect("cut");
    let frame = |f: &str| format!(r#"{{"file_path": "{f}", "transform_matrix": {POSE}}}"#);
    let cases: Vec<(&str, String, &str)> = vec![
        ("malformed.json", "{ \"frames\": [".into(), "malformed JSON"),
        ("empty.json", r#"{"camera_angle_x": 0.7, "frames": []}"#.into(), "empty"),
        (
            "missing.json",
            format!(r#"{{"camera_angle_x": 0.7, "frames": [{}]}}"#, frame("nope")),
            "nope.png",
        ),
        (
            "sizes.json",
            format!(
                r#"{{"camera_angle_x": 0.7, "frames": [{}, {}]}}"#,
                frame("a"),
                frame("b")
            ),
            "b.png",
        ),
        (
            "truncated.json",
            format!(r#"{{"camera_angle_x": 0.7, "frames": [{}]}}"#, frame("cut")),
            "cut.png",
        ),
        (
            "skew.json",
            r#"{"camera_angle_x": 0.7, "frames": [{"file_path": "a", "transform_matrix": [[1,0.1,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#.into(),
            "orthonormal",
        ),
    ];
    for (name, json, needle) in cases {
        let p = dir.join(name);
        std::fs::write(&p, json).expect("write");
        let out = dir.join(format!("run-{name}"));
        let o = bin()
            .args(["train", "rgb", "--data"])
            .arg(&p)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run");
        assert_bad(o, needle);
        assert!(
            !out.exists(),
            "{name}: a failed start must not create the run folder"
        );
    }
}

#[test]
fn not_a_run_and_existing_run_are_refused() {
    let d = tempfile::tempdir().expect("tmp");
    let o = bin()
        .args(["render", "--run"])
        .arg(d.path())
        .arg("--transforms")
        .arg(d.path().join("t.json"))
        .arg("--out")
        .arg(d.path().join("o"))
        .output()
        .expect("run");
    assert_bad(o, "not a clipgrasp run folder");
    let o = bin()
        .args(["eval", "rgb", "--run"])
        .arg(d.path())
        .arg("--transforms")
        .arg(d.path().join("t.json"))
        .output()
        .expect("run");
    assert_bad(o, "not a clipgrasp run folder");
    // An existing run is never overwritten by a new training.
    let run = d.path().join("run");
    std::fs::create_dir(&run).expect("mkdir");
    std::fs::write(run.join("rgb_config.json"), "precious").expect("write");
    let o = bin()
        .args(["train", "rgb", "--data", "whatever.json", "--out"])
        .arg(&run)
        .output()
        .expect("run");
    assert_bad(o, "already holds a run");
    assert_eq!(
        std::fs::read_to_string(run.join("rgb_config.json")).expect("read"),
        "precious"
    );
}

#[test]
fn sigkill_then_resume_continues_from_the_checkpoint() {
    let Some(lego) = lego_dir() else { return };
    let d = tempfile::tempdir().expect("tmp");
    let run = d.path().join("run");
    let cfg = d.path().join("cfg.json");
    std::fs::write(
        &cfg,
        r#"{"max_steps": 100000, "batch_rays": 512, "coarse_points": 4096, "coarse_steps": 20,
            "fine_points": [32768], "fine_at": [0.0], "checkpoint_every_s": 0.2, "log_every": 10}"#,
    )
    .expect("write");
    let mut child = bin()
        .args(["train", "rgb", "--downscale", "16", "--data"])
        .arg(lego.join("transforms_train.json"))
        .arg("--out")
        .arg(&run)
        .arg("--config")
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    // Wait for a checkpoint past the coarse stage, then kill -9.
    let start = Instant::now();
    let ckpt = run.join("rgb.safetensors");
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let fine = ckpt.exists()
            && std::fs::read(run.join("train_log.jsonl"))
                .map(|b| String::from_utf8_lossy(&b).contains("\"stage\":1"))
                .unwrap_or(false);
        if fine && start.elapsed() > Duration::from_secs(2) {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
    }
    child.kill().expect("SIGKILL");
    child.wait().expect("wait");
    let o = bin()
        .args(["train", "rgb", "--resume", "--max-steps", "1", "--out"])
        .arg(&run)
        .output()
        .expect("resume");
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    let resumed: u64 = e
        .lines()
        .find_map(|l| l.strip_prefix("resumed from step "))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no resume line in {e}"));
    assert!(
        resumed > 20,
        "resumed past the coarse stage, at step {resumed}"
    );
    // `--max-steps 1` is already exceeded: the run stops at once and keeps its step count.
    assert!(e.contains(&format!("done: {resumed} steps")), "{e}");
    // The resumed field renders.
    let o = bin()
        .args(["render", "--run"])
        .arg(&run)
        .arg("--transforms")
        .arg(lego.join("transforms_train.json"))
        .arg("--out")
        .arg(d.path().join("r"))
        .output()
        .expect("render");
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["r_1.png", "r_1_depth.png", "r_1_opacity.png"] {
        assert!(d.path().join("r").join(f).exists(), "{f}");
    }
}
