//! A full disk (issue 19): the run folder lives on a small tmpfs, filled up while a stage
//! runs. The stage stops with one error line naming the file it could not write (exit 2, no
//! panic), what it wrote before stays intact and usable, no temp file is left behind, and once
//! space is back the same command with `--resume` (training) or as is (encode) finishes, with
//! the result of a run that never hit the wall.
//!
//! Mounting a tmpfs needs root (or CAP_SYS_ADMIN). Where `mount` is refused, each test runs
//! itself again inside a user and mount namespace (`unshare -rm`, open to unprivileged users
//! on most Linux kernels), where the tmpfs may be mounted. Where that is refused too, the test
//! fails in CI (`CI` set, as `.ci/run` does) with both reasons, and outside CI says in one
//! line that it skipped.

mod common;

use std::path::{Path, PathBuf};

use common::safetensors_parts;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
}

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/clipgrasp-tiny")
}

/// Set in the copy of a test that runs inside its own user and mount namespace.
const IN_NAMESPACE: &str = "CLIPGRASP_FULL_DISK_NAMESPACE";

/// A tmpfs of `mb` MiB mounted on a fresh folder, unmounted on drop.
struct SmallDisk {
    dir: tempfile::TempDir,
}

/// Where a full-disk test runs.
enum Disk {
    /// A small tmpfs mounted here: run the test in this process.
    Here(SmallDisk),
    /// The test already ran, and passed, in a copy of this process inside its own user and
    /// mount namespace (`unshare --user --map-root-user --mount`), where an unprivileged user
    /// may mount a tmpfs.
    RanInNamespace,
    /// Neither works here (outside CI only: in CI this is a failure).
    Skipped,
}

/// `mount -t tmpfs` on `dir`: `Err` with what `mount` said.
/// `unshare` with the flags of a user and mount namespace in which the caller is root.
fn unshare() -> Command {
    let mut c = Command::new("unshare");
    c.args(["--user", "--map-root-user", "--mount"]);
    c
}

fn mount_tmpfs(in_namespace: bool, mb: u32, dir: &Path) -> Result<(), String> {
    let (cmd, mut c) = if in_namespace {
        let mut c = unshare();
        c.arg("mount");
        ("unshare", c)
    } else {
        ("mount", Command::new("mount"))
    };
    let o = c
        .args(["-t", "tmpfs", "-o", &format!("size={mb}m"), "tmpfs"])
        .arg(dir)
        .output()
        .map_err(|e| format!("{cmd}: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        let said = String::from_utf8_lossy(&o.stderr);
        let words: Vec<&str> = said.split_whitespace().collect();
        Err(if words.is_empty() {
            format!("{cmd} failed ({})", o.status)
        } else {
            words.join(" ")
        })
    }
}

impl SmallDisk {
    /// A small disk for the test `name`: mounted here when this process may mount (root or
    /// CAP_SYS_ADMIN); else the test is run again in a user and mount namespace; where both
    /// are refused the test fails in CI (`CI` set: `.ci/run` sets it) with the reason, and
    /// elsewhere says in one line that it skipped.
    fn mount(mb: u32, name: &str) -> Disk {
        let dir = tempfile::tempdir().expect("tmp");
        let refused = match mount_tmpfs(false, mb, dir.path()) {
            Ok(()) => return Disk::Here(SmallDisk { dir }),
            Err(e) => e,
        };
        if std::env::var_os(IN_NAMESPACE).is_some() {
            panic!("full_disk: cannot mount a tmpfs even in a user namespace: {refused}");
        }
        let unshared = match mount_tmpfs(true, 1, dir.path()) {
            Ok(()) => {
                let exe = std::env::current_exe().expect("test binary");
                let o = unshare()
                    .arg(exe)
                    .args(["--exact", name, "--nocapture", "--test-threads", "1"])
                    .env(IN_NAMESPACE, "1")
                    .output()
                    .expect("unshare");
                let out = String::from_utf8_lossy(&o.stdout);
                let err = String::from_utf8_lossy(&o.stderr);
                eprintln!("full_disk: {refused}; ran {name} in a user namespace instead");
                eprint!("{err}");
                assert!(
                    o.status.success(),
                    "{name} in a user namespace:\n{out}\n{err}"
                );
                assert!(out.contains("1 passed"), "{name} did not run:\n{out}");
                return Disk::RanInNamespace;
            }
            Err(e) => e,
        };
        let why = format!(
            "cannot mount a tmpfs here ({refused}) nor in a user namespace ({unshared}): \
             needs root, CAP_SYS_ADMIN or unprivileged user namespaces"
        );
        assert!(std::env::var_os("CI").is_none(), "full_disk: {why}");
        eprintln!("full_disk: SKIPPED (not in CI), {why}");
        Disk::Skipped
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Writes a filler file until the disk is full.
    fn fill(&self) -> PathBuf {
        use std::io::Write;
        let p = self.path().join("filler");
        let mut f = std::fs::File::create(&p).expect("filler");
        let block = vec![0u8; 64 * 1024];
        while f.write_all(&block).is_ok() {}
        // The last partial block may have gone in byte by byte.
        while f.write_all(&[0u8]).is_ok() {}
        let _ = f.sync_all();
        p
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: Output) -> String {
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    e
}

/// Exit 2, one `error:` line that names `file` and says the disk is full, no panic.
fn assert_disk_full(o: &Output, file: &str) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(
        lines[0].contains(file),
        "{file} not named in {:?}",
        lines[0]
    );
    assert!(
        lines[0].contains("No space left on device"),
        "cause not given: {:?}",
        lines[0]
    );
    eprintln!("full disk: {}", lines[0]);
}

/// No `*.tmp` file anywhere under `dir`.
fn assert_no_temp(dir: &Path) {
    for e in std::fs::read_dir(dir).expect("dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            assert_no_temp(&p);
        } else {
            assert!(
                !p.to_string_lossy().ends_with(".tmp"),
                "{} left behind",
                p.display()
            );
        }
    }
}

fn scene(dir: &Path) -> PathBuf {
    let s = dir.join("scene");
    ok(bin()
        .args([
            "synth",
            "--seed",
            "4",
            "--objects",
            "3",
            "--views",
            "16",
            "--size",
            "96",
        ])
        .arg("--out")
        .arg(&s)
        .output()
        .expect("synth"));
    s
}

fn wait_for(child: &mut Child, p: &Path, what: &str) {
    let start = Instant::now();
    while !p.exists() {
        if let Some(s) = child.try_wait().expect("try_wait") {
            panic!("{what}: exited ({s}) before {} appeared", p.display());
        }
        assert!(start.elapsed() < Duration::from_secs(120), "no {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn training_on_a_full_disk_stops_cleanly_and_resumes() {
    let Disk::Here(disk) =
        SmallDisk::mount(48, "training_on_a_full_disk_stops_cleanly_and_resumes")
    else {
        return;
    };
    let d = tempfile::tempdir().expect("tmp");
    let s = scene(d.path());
    let cfg = d.path().join("rgb.json");
    std::fs::write(&cfg, r#"{"checkpoint_every_s": 0.3, "log_every": 5}"#).expect("cfg");
    let run = disk.path().join("run");
    let train_into = |out: &Path, resume: bool| {
        let mut c = bin();
        c.args([
            "train",
            "rgb",
            "--max-steps",
            "200",
            "--seed",
            "3",
            "--data",
        ])
        .arg(s.join("transforms_train.json"))
        .arg("--out")
        .arg(out)
        .arg("--config")
        .arg(&cfg);
        if resume {
            c.arg("--resume");
        }
        c
    };
    let train = |resume: bool| train_into(&run, resume);
    // The reference: the same run on a roomy disk.
    let roomy = d.path().join("roomy");
    ok(train_into(&roomy, false).output().expect("train"));
    // Start, wait for the first checkpoint, then fill the disk under the running training.
    let mut child = train(false)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    wait_for(
        &mut child,
        &run.join("rgb_optim.safetensors"),
        "first checkpoint",
    );
    let filler = disk.fill();
    let o = child.wait_with_output().expect("wait");
    let e = stderr(&o);
    // It fails at the next write: a checkpoint, or a line of the training log.
    let named = [
        "rgb.safetensors",
        "rgb_optim.safetensors",
        "train_log.jsonl",
    ]
    .into_iter()
    .find(|f| e.contains(&format!("{}: No space", run.join(f).display())))
    .unwrap_or_else(|| panic!("no file of the run named: {e}"));
    assert_disk_full(&o, named);
    assert_no_temp(disk.path());
    // The last checkpoint is intact: it evaluates (results written off the full disk).
    let eval = d.path().join("eval.json");
    ok(bin()
        .args(["eval", "rgb", "--run"])
        .arg(&run)
        .arg("--transforms")
        .arg(s.join("transforms_test.json"))
        .arg("--out")
        .arg(&eval)
        .output()
        .expect("eval"));
    // Space back: the same command with --resume finishes the run.
    std::fs::remove_file(filler).expect("rm filler");
    let e = ok(train(true).output().expect("resume"));
    assert!(e.contains("resumed from step "), "{e}");
    let psnr = |run: &Path, out: &Path| -> f64 {
        ok(bin()
            .args(["eval", "rgb", "--run"])
            .arg(run)
            .arg("--transforms")
            .arg(s.join("transforms_test.json"))
            .arg("--out")
            .arg(out)
            .output()
            .expect("eval"));
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out).expect("eval json")).expect("json");
        assert_eq!(v["step"].as_u64(), Some(200));
        v["mean_psnr"].as_f64().expect("psnr")
    };
    let (a, b) = (
        psnr(&roomy, &d.path().join("a.json")),
        psnr(&run, &d.path().join("b.json")),
    );
    eprintln!("full disk: held-out PSNR {b:.2} dB after the full disk, {a:.2} dB without");
    assert!((a - b).abs() < 1.0, "{a} vs {b}");
}

#[test]
fn encoding_on_a_full_disk_stops_cleanly_and_completes() {
    let Disk::Here(disk) =
        SmallDisk::mount(8, "encoding_on_a_full_disk_stops_cleanly_and_completes")
    else {
        return;
    };
    let d = tempfile::tempdir().expect("tmp");
    let s = scene(d.path());
    let encode = |out: &Path| {
        let mut c = bin();
        c.arg("encode")
            .arg("--data")
            .arg(s.join("transforms.json"))
            .arg("--model")
            .arg(model())
            .arg("--out")
            .arg(out);
        c
    };
    let roomy = d.path().join("roomy");
    ok(encode(&roomy).output().expect("encode"));
    // A disk that holds about half of the maps.
    let feats = disk.path().join("feats");
    let total: u64 = std::fs::read_dir(&roomy)
        .expect("dir")
        .flatten()
        .map(|e| e.metadata().map_or(0, |m| m.len()))
        .sum();
    let filler = disk.fill();
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(&filler)
        .expect("filler");
    let len = f.metadata().expect("meta").len();
    f.set_len(len.saturating_sub(total / 2))
        .expect("shrink filler");
    drop(f);
    let o = encode(&feats).output().expect("encode");
    assert_disk_full(&o, &feats.display().to_string());
    assert_no_temp(disk.path());
    let written = std::fs::read_dir(&feats).expect("dir").count();
    assert!(written > 0, "some maps fit");
    // Space back: the same command encodes the rest and matches the roomy encoding.
    std::fs::remove_file(filler).expect("rm filler");
    let e = ok(encode(&feats).output().expect("encode"));
    assert!(
        e.contains(&format!("{written} cached")),
        "{written} cached: {e}"
    );
    for entry in std::fs::read_dir(&roomy).expect("dir").flatten() {
        let name = entry.file_name();
        if name == "index.json" {
            continue;
        }
        assert!(
            safetensors_parts(&entry.path()) == safetensors_parts(&feats.join(&name)),
            "{name:?} differs"
        );
    }
}
