//! Kill tests (issue 19): every long stage (encode, train rgb, train feature, train-clip, and
//! the demo) is SIGKILLed at random moments, then rerun with the same command (plus `--resume`
//! where the stage has one), again and again; after the last kill the stage runs to its end.
//!
//! What is checked:
//! - no rerun ever fails on what a killed run left behind (such a failure is a "corrupt run");
//! - the work lost to a kill is bounded by the checkpoint interval (training stages: what the
//!   last log line before the kill had done, minus what the rerun resumed from);
//! - the final result matches an uninterrupted run of the same command within noise (encode:
//!   byte-identical maps; the fields: the same final step, held-out PSNR or final loss within
//!   a tolerance, a training log without repeated steps; train-clip: the same loss step for
//!   step; the demo: the same grounding table within a query).
//!
//! `CLIPGRASP_KILLS` sets the kills per stage (default 3, to keep CI short); the campaign of
//! `docs/BENCHMARKS.md` ("Kill tests") is `bench/kill.sh`: 20 kills per stage, the demo
//! included (it is `#[ignore]`d here: its reference run alone takes minutes).
//! `CLIPGRASP_KILL_SEED` picks the kill moments (default 1).

mod common;

use std::path::{Path, PathBuf};

use common::safetensors_parts;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_clipgrasp"))
}

fn model() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models/clipgrasp-tiny")
        .display()
        .to_string()
}

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn kills() -> usize {
    env_or("CLIPGRASP_KILLS", 3) as usize
}

/// SplitMix64: the kill moments, reproducible from `CLIPGRASP_KILL_SEED`.
struct Rng(u64);

impl Rng {
    fn for_stage(stage: u64) -> Rng {
        Rng(env_or("CLIPGRASP_KILL_SEED", 1).wrapping_mul(1000) + stage)
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        lo + (hi - lo) * (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// One run of a command.
struct Attempt {
    /// We SIGKILLed it.
    killed: bool,
    success: bool,
    stderr: String,
    seconds: f64,
}

/// Runs `args` in `cwd`, SIGKILLing it after `kill_after` seconds when it is still running.
fn attempt(cwd: &Path, args: &[String], kill_after: Option<f64>, log: &Path) -> Attempt {
    let err = std::fs::File::create(log).expect("stderr file");
    let start = Instant::now();
    let mut child = Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .expect("spawn clipgrasp");
    let deadline = kill_after.map(Duration::from_secs_f64);
    let status = loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            break Some(s);
        }
        if deadline.is_some_and(|d| start.elapsed() >= d) {
            child.kill().expect("SIGKILL");
            child.wait().expect("wait");
            break None;
        }
        assert!(
            start.elapsed() < Duration::from_secs(900),
            "{args:?} ran for 15 min"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    Attempt {
        killed: status.is_none(),
        success: status.is_some_and(|s| s.success()),
        stderr: std::fs::read_to_string(log).unwrap_or_default(),
        seconds: start.elapsed().as_secs_f64(),
    }
}

/// Reads from a rerun's stderr the work it resumed from.
type ResumedFrom = dyn Fn(&str) -> Option<f64>;

/// A stage under test.
struct Stage<'a> {
    name: &'a str,
    /// Working folder of the campaign (the commands' relative paths start here).
    cwd: &'a Path,
    /// The command of a fresh run, and of every rerun.
    first: Vec<String>,
    again: Vec<String>,
    /// Kill moments are uniform in this range of seconds after the start.
    window: (f64, f64),
    /// Work done so far (train seconds or steps), read from the run's files right after a
    /// kill (its log's last line). `None`: the loss is not measured this way.
    done_after_kill: Option<&'a dyn Fn() -> f64>,
    /// The work a rerun resumed from, read from its stderr: 0 for a fresh start, `None`
    /// while the rerun has not said yet (killed before it decided).
    resumed_from: Option<&'a ResumedFrom>,
    /// Removes the campaign's output: a run that finished before its kill is started afresh,
    /// so that every kill lands in unfinished work.
    reset: &'a dyn Fn(),
}

/// What a campaign saw.
#[derive(Debug, Default)]
struct Campaign {
    kills: usize,
    attempts: usize,
    /// Runs that finished before their kill (then the output was reset).
    finished_early: usize,
    /// Reruns that failed on their own: a killed run left something a rerun could not use.
    corrupt: Vec<String>,
    /// Work lost to each kill (train seconds or steps).
    lost: Vec<f64>,
    /// Wall seconds of the final, uninterrupted rerun.
    final_s: f64,
}

fn run_campaign(s: &Stage, kills: usize, rng: &mut Rng) -> Campaign {
    let logs = s.cwd.join(format!("{}-logs", s.name));
    std::fs::create_dir_all(&logs).expect("log dir");
    let mut c = Campaign::default();
    let mut fresh = true;
    // Work done when the last kill hit, until a rerun says where it resumed.
    let mut pending: Option<f64> = None;
    let settle = |c: &mut Campaign, pending: &mut Option<f64>, stderr: &str, last: bool| {
        if let (Some(before), Some(f)) = (*pending, s.resumed_from) {
            let from = f(stderr).or(last.then_some(0.0));
            if let Some(from) = from {
                // The log lags the checkpoints by up to a log interval: never below 0.
                c.lost.push((before - from).max(0.0));
                *pending = None;
            }
        }
    };
    while c.kills < kills {
        let args = if fresh { &s.first } else { &s.again };
        let at = rng.uniform(s.window.0, s.window.1);
        let a = attempt(
            s.cwd,
            args,
            Some(at),
            &logs.join(format!("{:03}.log", c.attempts)),
        );
        c.attempts += 1;
        settle(&mut c, &mut pending, &a.stderr, false);
        if a.killed {
            c.kills += 1;
            fresh = false;
            if let Some(f) = s.done_after_kill {
                // A rerun killed before it decided did no work: the earlier figure stands.
                let now = f();
                pending = Some(pending.map_or(now, |p| p.max(now)));
            }
        } else if a.success {
            c.finished_early += 1;
            pending = None;
            (s.reset)();
            fresh = true;
        } else {
            c.corrupt.push(format!(
                "attempt {} ({}, {:.2}s): {}",
                c.attempts,
                args.join(" "),
                a.seconds,
                a.stderr.trim()
            ));
            fresh = false;
        }
    }
    let a = attempt(s.cwd, &s.again, None, &logs.join("final.log"));
    settle(&mut c, &mut pending, &a.stderr, true);
    c.final_s = a.seconds;
    if !a.success {
        c.corrupt.push(format!("final rerun: {}", a.stderr.trim()));
    }
    let max_lost = c.lost.iter().copied().fold(0.0f64, f64::max);
    println!(
        "kill campaign {}: {} kills in {} attempts ({} finished before their kill), {} corrupt \
         runs, work lost per kill max {:.2} mean {:.2} ({} measured), final rerun {:.1}s",
        s.name,
        c.kills,
        c.attempts,
        c.finished_early,
        c.corrupt.len(),
        max_lost,
        c.lost.iter().sum::<f64>() / c.lost.len().max(1) as f64,
        c.lost.len(),
        c.final_s
    );
    c
}

fn assert_clean(c: &Campaign, kills: usize, max_lost: f64) {
    assert!(c.kills >= kills, "{c:?}");
    assert!(c.corrupt.is_empty(), "corrupt runs: {:#?}", c.corrupt);
    for &l in &c.lost {
        assert!(
            l <= max_lost,
            "a kill lost {l:.2} (bound {max_lost}): {:?}",
            c.lost
        );
    }
}

fn run_ok(cwd: &Path, args: &[&str]) -> String {
    let o = Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run clipgrasp");
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{args:?}: {e}");
    e
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// Runs `args` to its end and returns its wall seconds.
fn timed(cwd: &Path, args: &[String]) -> f64 {
    let t = Instant::now();
    run_ok(cwd, &args.iter().map(String::as_str).collect::<Vec<_>>());
    t.elapsed().as_secs_f64()
}

/// A generated scene of `views` views at `size` px in `dir/scene`.
fn scene(dir: &Path, views: u32, size: u32) {
    let (views, size) = (views.to_string(), size.to_string());
    run_ok(
        dir,
        &[
            "synth",
            "--seed",
            "3",
            "--objects",
            "3",
            "--out",
            "scene",
            "--views",
            &views,
            "--size",
            &size,
        ],
    );
}

fn json(p: &Path) -> serde_json::Value {
    let bytes = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The lines of a JSON-lines log; every line must be whole JSON.
fn log_lines(p: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}: {l:?}", p.display())))
        .collect()
}

/// `key` of the last complete line of a JSON-lines log (0 without one): a killed run may
/// leave a half line, which does not count.
fn last_logged(log: &Path, key: &str) -> f64 {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v.get(key).and_then(serde_json::Value::as_f64))
        .next_back()
        .unwrap_or(0.0)
}

/// The `X` of a rerun's "resumed from step N (Xs trained)" line; 0 after "nothing to resume".
fn resumed_seconds(stderr: &str) -> Option<f64> {
    if stderr.contains("nothing to resume") {
        return Some(0.0);
    }
    stderr
        .lines()
        .find_map(|l| l.split("resumed from step ").nth(1))
        .and_then(|r| r.split('(').nth(1))
        .and_then(|r| r.split('s').next())
        .and_then(|n| n.parse().ok())
}

/// A training log after kills and resumes: its steps are `every, 2 every, ..` up to `last`,
/// each once (the lines of lost work, done again, were cut on resume).
fn assert_log_steps(log: &Path, every: u64, last: u64) {
    let steps: Vec<u64> = log_lines(log)
        .iter()
        .map(|v| v["step"].as_u64().expect("step"))
        .collect();
    let want: Vec<u64> = (1..=last / every).map(|k| k * every).collect();
    assert_eq!(steps, want, "{}", log.display());
}

#[test]
fn encode_survives_kills() {
    let d = tempfile::tempdir().expect("tmp");
    let cwd = d.path();
    scene(cwd, 48, 128);
    let m = model();
    let cmd = |out: &str| {
        strings(&[
            "encode",
            "--data",
            "scene/transforms.json",
            "--model",
            &m,
            "--out",
            out,
        ])
    };
    let full_s = timed(cwd, &cmd("ref"));
    let reset = || {
        let _ = std::fs::remove_dir_all(cwd.join("feats"));
    };
    let stage = Stage {
        name: "encode",
        cwd,
        first: cmd("feats"),
        again: cmd("feats"),
        window: (0.0, (full_s / 3.0).max(0.3)),
        done_after_kill: None,
        resumed_from: None,
        reset: &reset,
    };
    let n = kills();
    let c = run_campaign(&stage, n, &mut Rng::for_stage(1));
    assert_clean(&c, n, f64::INFINITY);
    // The maps match an uninterrupted encoding byte for byte.
    let (a, b) = (
        json(&cwd.join("ref/index.json")),
        json(&cwd.join("feats/index.json")),
    );
    assert_eq!(a["frames"], b["frames"], "same frames and files");
    let frames = a["frames"].as_array().expect("frames");
    assert_eq!(frames.len(), 48);
    for f in frames {
        let file = f["features"].as_str().expect("file name");
        assert!(
            safetensors_parts(&cwd.join("ref").join(file))
                == safetensors_parts(&cwd.join("feats").join(file)),
            "{file} differs from the uninterrupted encoding"
        );
    }
}

const RGB_CFG: &str = r#"{"checkpoint_every_s": 0.5, "log_every": 5}"#;

/// `eval rgb`'s mean held-out PSNR of a run and the step it evaluated.
fn test_psnr(cwd: &Path, run: &str) -> (f64, u64) {
    run_ok(
        cwd,
        &[
            "eval",
            "rgb",
            "--run",
            run,
            "--transforms",
            "scene/transforms_test.json",
        ],
    );
    let v = json(&cwd.join(run).join("eval_rgb_transforms_test.json"));
    (
        v["mean_psnr"].as_f64().expect("mean_psnr"),
        v["step"].as_u64().expect("step"),
    )
}

fn rgb_cmd(out: &str, steps: u64, resume: bool) -> Vec<String> {
    let mut a = strings(&[
        "train",
        "rgb",
        "--data",
        "scene/transforms_train.json",
        "--out",
        out,
        "--config",
        "rgb.json",
        "--seed",
        "7",
    ]);
    a.extend(["--max-steps".into(), steps.to_string()]);
    if resume {
        a.push("--resume".into());
    }
    a
}

#[test]
fn train_rgb_survives_kills() {
    let d = tempfile::tempdir().expect("tmp");
    let cwd = d.path();
    scene(cwd, 24, 128);
    std::fs::write(cwd.join("rgb.json"), RGB_CFG).expect("config");
    let steps = 300;
    let full_s = timed(cwd, &rgb_cmd("ref", steps, false));
    let log = cwd.join("run/train_log.jsonl");
    let done = || last_logged(&log, "train_seconds");
    let reset = || {
        let _ = std::fs::remove_dir_all(cwd.join("run"));
    };
    let stage = Stage {
        name: "train-rgb",
        cwd,
        first: rgb_cmd("run", steps, false),
        again: rgb_cmd("run", steps, true),
        window: (0.0, (full_s / 8.0).max(1.0)),
        done_after_kill: Some(&done),
        resumed_from: Some(&resumed_seconds),
        reset: &reset,
    };
    let n = kills();
    let c = run_campaign(&stage, n, &mut Rng::for_stage(2));
    // A kill loses at most the checkpoint interval (0.5 s) plus a step and the write.
    assert_clean(&c, n, 1.5);
    let ((p_ref, s_ref), (p, s)) = (test_psnr(cwd, "ref"), test_psnr(cwd, "run"));
    println!(
        "train-rgb: held-out PSNR uninterrupted {p_ref:.2} dB, killed {} times {p:.2} dB",
        c.kills
    );
    assert_eq!((s_ref, s), (steps, steps), "both runs end at the last step");
    assert!((p - p_ref).abs() < 1.0, "{p} vs {p_ref}");
    assert_log_steps(&log, 5, steps);
}

/// A small feature field: a coarse grid, so that a checkpoint is a few MB.
const FEATURE_CFG: &str =
    r#"{"checkpoint_every_s": 0.5, "log_every": 5, "grid_points": 200000, "components": 8}"#;

fn feature_cmd(out: &str, steps: u64, resume: bool) -> Vec<String> {
    let mut a = strings(&[
        "train",
        "feature",
        "--features",
        "feats",
        "--rgb",
        "rgb",
        "--out",
        out,
        "--config",
        "feat.json",
        "--seed",
        "5",
    ]);
    a.extend(["--max-steps".into(), steps.to_string()]);
    if resume {
        a.push("--resume".into());
    }
    a
}

#[test]
fn train_feature_survives_kills() {
    let d = tempfile::tempdir().expect("tmp");
    let cwd = d.path();
    scene(cwd, 24, 96);
    std::fs::write(cwd.join("rgb.json"), RGB_CFG).expect("config");
    timed(cwd, &rgb_cmd("rgb", 150, false));
    let m = model();
    run_ok(
        cwd,
        &[
            "encode",
            "--data",
            "scene/transforms.json",
            "--model",
            &m,
            "--stride",
            "16",
            "--out",
            "feats",
        ],
    );
    std::fs::write(cwd.join("feat.json"), FEATURE_CFG).expect("config");
    let steps = 200;
    let full_s = timed(cwd, &feature_cmd("ref", steps, false));
    let log = cwd.join("run/feature_log.jsonl");
    let done = || last_logged(&log, "train_seconds");
    let reset = || {
        let _ = std::fs::remove_dir_all(cwd.join("run"));
    };
    let stage = Stage {
        name: "train-feature",
        cwd,
        first: feature_cmd("run", steps, false),
        again: feature_cmd("run", steps, true),
        window: (0.0, (full_s / 8.0).max(1.0)),
        done_after_kill: Some(&done),
        resumed_from: Some(&resumed_seconds),
        reset: &reset,
    };
    let n = kills();
    let c = run_campaign(&stage, n, &mut Rng::for_stage(3));
    assert_clean(&c, n, 1.5);
    // The same final step. (The final log line's MSE is the mean over the steps since the
    // last status line or resume, on a fast-falling curve: it differs with where the resumes
    // fell, so it is printed, not compared; the grounding below is.)
    let last = |dir: &str| {
        log_lines(&cwd.join(dir).join("feature_log.jsonl"))
            .pop()
            .expect("a log line")
    };
    let (a, b) = (last("ref"), last("run"));
    assert_eq!(a["step"], b["step"]);
    let (ma, mb) = (
        a["mse"].as_f64().expect("mse"),
        b["mse"].as_f64().expect("mse"),
    );
    // The killed run grounds a query where the uninterrupted one does, as strongly (see the
    // near-best comparison below). Scored with LERF: "as strongly" is a ratio, which needs a
    // score bounded away from 0; this test's small CLIP gives raw cosines near 0.01, where a
    // 0.005 difference is half the value (failed once in CI so, 0.0105 against 0.0160).
    let clusters = |run: &str| {
        let out = format!("{run}-query");
        run_ok(
            cwd,
            &[
                "query",
                "--run",
                run,
                "--model",
                &m,
                "--score",
                "lerf",
                "--views",
                "none",
                "--out",
                &out,
                "a red cup",
            ],
        );
        let g = json(&cwd.join(&out).join("grounding.json"));
        let list: Vec<([f64; 3], f64)> = g["clusters"]
            .as_array()
            .expect("clusters")
            .iter()
            .map(|c| {
                let p = std::array::from_fn(|i| c["centroid"][i].as_f64().expect("centroid"));
                (p, c["score"].as_f64().expect("score"))
            })
            .collect();
        (list, g["best"]["relevancy"].as_f64().expect("relevancy"))
    };
    let ((ca, ra), (cb, rb)) = (clusters("ref"), clusters("run"));
    let dist = |a: &[f64; 3], b: &[f64; 3]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    // Near-best clusters (within 10 % of a run's top score) are ties that two trainings may
    // rank either way: the runs agree when their near-best sets share a place (2 cm). (Asking
    // each run's best to be among the other's near-best failed once in CI with 3 kills: the
    // killed run's best, 130 mm away, had no near-tie in the uninterrupted run, while the
    // uninterrupted run's best was 6.6 mm from a near-best cluster of the killed one.)
    let near_best = |cs: &[([f64; 3], f64)]| {
        let top = cs.iter().map(|c| c.1).fold(f64::MIN, f64::max);
        cs.iter()
            .filter(|c| c.1 >= 0.9 * top)
            .map(|c| c.0)
            .collect::<Vec<_>>()
    };
    let (na, nb) = (near_best(&ca), near_best(&cb));
    let shared = na
        .iter()
        .flat_map(|a| nb.iter().map(move |b| dist(a, b)))
        .fold(f64::INFINITY, f64::min);
    println!(
        "train-feature: final mse uninterrupted {ma:.4e}, killed {} times {mb:.4e}; \"a red \
         cup\": {} / {} near-best clusters, the nearest two {:.1} mm apart, best relevancy \
         {ra:.4} vs {rb:.4}",
        c.kills,
        na.len(),
        nb.len(),
        1000.0 * shared
    );
    assert!(
        shared < 0.02,
        "near-best clusters {shared} m apart at the nearest"
    );
    assert!((rb / ra - 1.0).abs() < 0.1, "relevancy {rb} vs {ra}");
}

/// The tiny CLIP of `train_clip_cli.rs`, with enough steps to be killed in.
const TINY_CLIP: &str = r#"{"scenes": 2, "views_per_scene": 2, "view_px": 96, "window_max": 48,
  "batch": 16, "steps": 60, "checkpoint_every": 4,
  "model": {"image_size": 32, "patch_size": 16, "vision_width": 32, "vision_layers": 1,
            "vision_heads": 2, "text_width": 32, "text_layers": 1, "text_heads": 2,
            "context_length": 16, "projection_dim": 16}}"#;

/// The step a train-clip rerun starts from ("training from step N to M"; a fresh start says
/// step 0).
fn clip_resumed_step(stderr: &str) -> Option<f64> {
    stderr
        .lines()
        .find_map(|l| l.split("training from step ").nth(1))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
}

#[test]
fn train_clip_survives_kills() {
    let d = tempfile::tempdir().expect("tmp");
    let cwd = d.path();
    std::fs::write(cwd.join("tiny.json"), TINY_CLIP).expect("config");
    let cmd = |out: &str, resume: bool| {
        let mut a = strings(&[
            "train-clip",
            "--config",
            "tiny.json",
            "--out",
            out,
            "--eval-seeds",
            "0..1",
        ]);
        if resume {
            a.push("--resume".into());
        }
        a
    };
    let full_s = timed(cwd, &cmd("ref", false));
    let log = cwd.join("m/train_log.jsonl");
    // Work done: steps taken (the log's last 0-based step + 1).
    let done = || {
        let has = std::fs::read_to_string(&log).is_ok_and(|t| !t.trim().is_empty());
        if has {
            last_logged(&log, "step") + 1.0
        } else {
            0.0
        }
    };
    let reset = || {
        let _ = std::fs::remove_dir_all(cwd.join("m"));
    };
    let stage = Stage {
        name: "train-clip",
        cwd,
        first: cmd("m", false),
        again: cmd("m", true),
        window: (0.0, (full_s / 6.0).max(0.5)),
        done_after_kill: Some(&done),
        resumed_from: Some(&clip_resumed_step),
        reset: &reset,
    };
    let n = kills();
    let c = run_campaign(&stage, n, &mut Rng::for_stage(4));
    // The loss is in steps here: at most the checkpoint interval (4 steps).
    assert_clean(&c, n, 4.0);
    // Resumed training is the same computation: the same loss, step for step.
    let losses = |dir: &str| -> Vec<f64> {
        log_lines(&cwd.join(dir).join("train_log.jsonl"))
            .iter()
            .map(|v| v["loss"].as_f64().expect("loss"))
            .collect()
    };
    let (a, b) = (losses("ref"), losses("m"));
    assert_eq!((a.len(), b.len()), (60, 60), "one log line per step");
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f64, f64::max);
    println!(
        "train-clip: largest difference of a step's loss to the uninterrupted run {worst:.2e}"
    );
    assert!(worst < 1e-3, "{a:?} vs {b:?}");
    for f in ["model.safetensors", "config.json", "eval.json"] {
        assert!(cwd.join("m").join(f).is_file(), "{f}");
    }
}

/// The demo, killed at random moments through all its stages (scene, encoding, both fields,
/// queries, evaluation, report). Slow (the uninterrupted reference alone takes about two
/// minutes): run by `bench/kill.sh`.
#[test]
#[ignore]
fn demo_survives_kills() {
    let d = tempfile::tempdir().expect("tmp");
    let cwd = d.path();
    let cmd = |out: &str| {
        strings(&[
            "demo",
            "--out",
            out,
            "--mode",
            "dense",
            "--rgb-steps",
            "100",
            "--feature-steps",
            "60",
        ])
    };
    let full_s = timed(cwd, &cmd("ref"));
    let reset = || {
        let _ = std::fs::remove_dir_all(cwd.join("demo"));
    };
    let stage = Stage {
        name: "demo",
        cwd,
        first: cmd("demo"),
        again: cmd("demo"),
        window: (0.0, full_s / 3.0),
        done_after_kill: None,
        resumed_from: None,
        reset: &reset,
    };
    let n = kills();
    let c = run_campaign(&stage, n, &mut Rng::for_stage(5));
    assert_clean(&c, n, f64::INFINITY);
    // The same grounding table as the uninterrupted demo, within a query of 21 (a resumed
    // radiance field is not bit-identical).
    let (a, b) = (
        json(&cwd.join("ref/eval_grounding.json")),
        json(&cwd.join("demo/eval_grounding.json")),
    );
    for (ma, mb) in a["modes"]
        .as_array()
        .expect("modes")
        .iter()
        .zip(b["modes"].as_array().expect("modes"))
    {
        let (la, lb) = (
            ma["loc_3d"]["all"].as_f64().expect("all"),
            mb["loc_3d"]["all"].as_f64().expect("all"),
        );
        println!(
            "demo {}: 3D localisation uninterrupted {:.0}%, killed {} times {:.0}%",
            ma["opacity"],
            100.0 * la,
            c.kills,
            100.0 * lb
        );
        assert!((la - lb).abs() <= 1.5 / 21.0, "{la} vs {lb}");
    }
}
