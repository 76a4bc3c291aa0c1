//! Every fuzz target, twice: a fixed seed for a fixed number of executions (reproducible: the
//! same inputs on every run), and a fresh seed for a few seconds per target (new inputs on
//! every run; the seed is printed, and saved with every finding). Each must show no panic and
//! no hang, and enough of its mutated inputs must get past its parser's first check
//! ([`FLOOR`]; [`clipgrasp_fuzz::FirstCheck`]). Environment:
//! - `CLIPGRASP_FUZZ_EXECS`: executions per target of the fixed-seed run (default 1500, seeds
//!   included);
//! - `CLIPGRASP_FUZZ_SECONDS`: a time budget per target for it instead (not reproducible);
//! - `CLIPGRASP_FUZZ_SEED`: another seed for it (decimal or `0x` hex); with it set, the
//!   fresh-seed run is left out (a replay);
//! - `CLIPGRASP_FUZZ_FRESH_SECONDS`: seconds per target of the fresh-seed run (default 2; 0
//!   leaves it out);
//! - `CLIPGRASP_FUZZ_TARGET`: only these targets (comma-separated).
//!
//! Findings are saved under `<CARGO_TARGET_TMPDIR>/fuzz/findings/<target>/`; replay one with
//! `cargo run --release -p clipgrasp-fuzz --bin fuzz -- --target NAME --replay DIR`.
//!
//! In release, integer overflow wraps silently; the same tests in the `fuzz-debug` profile
//! (`cargo test -p clipgrasp-fuzz --profile fuzz-debug --test fuzz`) run the parsers with
//! overflow checks and debug assertions, and their replay lines name that profile.

use std::io::Write;
use std::path::{Path, PathBuf};

use clipgrasp_fuzz::{targets, Budget, FileInput, Kind, RunConfig, Runner, Stats, DEFAULT_SEED};

/// The least fraction of a target's mutated inputs that must get past its first check. The
/// fixed-seed run measured 23 % (feature_file) to 86 % (ros_query), fresh seeds the same
/// within 3 points, 2026-12-25; under this, the mutations no longer reach the parsers' later
/// stages (schema, values, consistency).
const FLOOR: f64 = 0.05;

/// A time-bounded run judges the floor only with at least this many mutated inputs.
const FLOOR_MIN_MUTANTS: u64 = 200;

/// The build of this test, as cargo flags: the CI's release build, or the `fuzz-debug`
/// profile (overflow checks and debug assertions on), where a finding may only reproduce.
const PROFILE: &str = if cfg!(debug_assertions) {
    "--profile fuzz-debug"
} else {
    "--release"
};

/// The test command the replay lines name.
const TEST_COMMAND: &str = if cfg!(debug_assertions) {
    "cargo test -p clipgrasp-fuzz --profile fuzz-debug --test fuzz"
} else {
    "cargo test --workspace --release --features clipgrasp/ros --test fuzz"
};

fn env_u64(name: &str) -> Option<u64> {
    let v = std::env::var(name).ok()?;
    let parsed = match v.strip_prefix("0x") {
        Some(h) => u64::from_str_radix(h, 16).ok(),
        None => v.parse().ok(),
    };
    Some(parsed.unwrap_or_else(|| panic!("{name}={v}: not a number")))
}

fn env_seconds(name: &str) -> Option<f64> {
    let v = std::env::var(name).ok()?;
    Some(
        v.parse()
            .unwrap_or_else(|_| panic!("{name}={v}: not a number of seconds")),
    )
}

fn chosen() -> Vec<clipgrasp_fuzz::Target> {
    let only = std::env::var("CLIPGRASP_FUZZ_TARGET").ok();
    targets()
        .into_iter()
        .filter(|t| {
            only.as_deref()
                .is_none_or(|o| o.split(',').any(|n| n == t.name))
        })
        .collect()
}

/// A line on the real stderr, shown by `cargo test` even when the test passes.
fn say(line: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// A seed that differs from run to run: the clock, the process id and the standard library's
/// per-process random hash keys, mixed.
fn fresh_seed() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u64(nanos);
    h.write_u32(std::process::id());
    h.finish()
}

/// Runs every chosen target under `cfg`, prints one line per target, and returns what failed:
/// each finding (with the seed and how to replay it) and each fraction past the first check
/// under [`FLOOR`].
fn run_all(cfg: &RunConfig, run_name: &str) -> Vec<String> {
    let mut failures = Vec::new();
    for t in chosen() {
        let s = Runner::run(&t, cfg).unwrap_or_else(|e| panic!("{}: {e}", t.name));
        println!(
            "{run_name} {:<20} {:>7} execs {:>8.0}/s {:>6.1} s  ok {:>6}  past first check {:>5.1} % of {:>6}  outcomes {:>4}  panics {}  hangs {}  slow {}",
            s.target,
            s.execs,
            s.execs_per_second(),
            s.seconds,
            s.ok,
            100.0 * s.past_first_fraction(),
            s.mutants,
            s.outcomes,
            s.panics,
            s.hangs,
            s.slow
        );
        let rerun = format!(
            "CLIPGRASP_FUZZ_SEED={:#x} CLIPGRASP_FUZZ_EXECS={} CLIPGRASP_FUZZ_TARGET={} {TEST_COMMAND} every_target_survives_its_budget",
            cfg.seed, s.execs, t.name
        );
        for f in &s.findings {
            failures.push(format!(
                "{} {:?} with seed {:#x} (input saved in {}; replay it with `cargo run {PROFILE} -p clipgrasp-fuzz --bin fuzz -- --target {} --replay {}`, rerun the whole run with `{rerun}`): {}",
                t.name,
                f.kind,
                cfg.seed,
                f.dir.display(),
                t.name,
                f.dir.display(),
                f.message
            ));
        }
        if let Some(f) = under_floor(&s, cfg.budget.execs.is_some()) {
            failures.push(format!("{f} (seed {:#x}; `{rerun}`)", cfg.seed));
        }
    }
    failures
}

/// Why `s` fails the floor, if it does (a time-bounded run with too few mutants is not judged).
fn under_floor(s: &Stats, exec_budget: bool) -> Option<String> {
    if !exec_budget && s.mutants < FLOOR_MIN_MUTANTS {
        println!(
            "{}: {} mutated inputs, too few to judge the floor",
            s.target, s.mutants
        );
        return None;
    }
    let f = s.past_first_fraction();
    (f < FLOOR).then(|| {
        format!(
            "{}: {:.1} % of {} mutated inputs got past the first check, under the floor of {:.0} %: the mutations no longer reach the parser's later stages",
            s.target,
            100.0 * f,
            s.mutants,
            100.0 * FLOOR
        )
    })
}

fn out_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz")
}

#[test]
fn every_seed_parses() {
    for t in chosen() {
        let dir = tempfile::tempdir().expect("temporary folder");
        let seeds = (t.seeds)(dir.path()).unwrap_or_else(|e| panic!("{}: seeds: {e}", t.name));
        for (i, s) in seeds.iter().enumerate() {
            let d = dir.path().join(format!("seed-{i}"));
            s.write_to(&d).expect("write seed");
            if let Err(e) = (t.run)(&d) {
                panic!("{}: seed {i} does not parse: {e}", t.name);
            }
        }
    }
}

/// Runs `t` on its first seed with every file replaced by `replace` (when it gives bytes).
fn run_replaced(
    t: &clipgrasp_fuzz::Target,
    dir: &Path,
    name: &str,
    replace: fn(Kind) -> Option<Vec<u8>>,
) -> (clipgrasp_fuzz::Input, Result<(), String>) {
    let seeds = (t.seeds)(dir).unwrap_or_else(|e| panic!("{}: seeds: {e}", t.name));
    let mut input = seeds[0].clone();
    for f in &mut input.files {
        if let Some(b) = replace(f.kind) {
            *f = FileInput {
                bytes: b,
                ..f.clone()
            };
        }
    }
    let d = dir.join(name);
    input.write_to(&d).expect("write input");
    let r = (t.run)(&d);
    (input, r)
}

/// Not the file's format at all: broken JSON syntax, a safetensors length prefix past the end,
/// bytes that are neither UTF-8 nor an image.
fn broken(kind: Kind) -> Option<Vec<u8>> {
    Some(match kind {
        Kind::Json => b"{".to_vec(),
        Kind::Safetensors => {
            let mut b = (1u64 << 40).to_le_bytes().to_vec();
            b.extend_from_slice(b"{}");
            b
        }
        Kind::Text | Kind::Png | Kind::Bytes => b"\xff\xfe\x00garbage".to_vec(),
    })
}

/// The file's format, but empty: `{}`, a safetensors file without tensors; others unchanged.
fn empty(kind: Kind) -> Option<Vec<u8>> {
    match kind {
        Kind::Json => Some(b"{}".to_vec()),
        Kind::Safetensors => {
            let mut b = 2u64.to_le_bytes().to_vec();
            b.extend_from_slice(b"{}");
            Some(b)
        }
        Kind::Text | Kind::Png | Kind::Bytes => None,
    }
}

/// The first-check classification follows the parsers' messages: files that are not their
/// format are first-check rejections, files of the format with the wrong content are not.
#[test]
fn first_check_is_recognised() {
    for t in chosen() {
        let dir = tempfile::tempdir().expect("temporary folder");
        let (input, r) = run_replaced(&t, dir.path(), "broken", broken);
        let e = r.expect_err(&format!("{}: broken files were accepted", t.name));
        assert!(
            t.first_check.rejects(&input, &e),
            "{}: {e:?} is not recognised as a rejection by the first check ({})",
            t.name,
            t.first_check.describe()
        );
        let (input, r) = run_replaced(&t, dir.path(), "empty", empty);
        if let Err(e) = r {
            assert!(
                !t.first_check.rejects(&input, &e),
                "{}: well-formed files without content, yet {e:?} is taken for a rejection by the first check ({})",
                t.name,
                t.first_check.describe()
            );
        }
    }
}

#[test]
fn every_target_survives_its_budget() {
    let seed = env_u64("CLIPGRASP_FUZZ_SEED").unwrap_or(DEFAULT_SEED);
    let budget = match env_seconds("CLIPGRASP_FUZZ_SECONDS") {
        Some(s) => Budget {
            execs: None,
            seconds: Some(s),
        },
        None => Budget {
            execs: Some(env_u64("CLIPGRASP_FUZZ_EXECS").unwrap_or(1500)),
            seconds: None,
        },
    };
    let cfg = RunConfig::new(seed, budget, out_dir());
    let failures = run_all(&cfg, "fixed");
    assert!(
        failures.is_empty(),
        "seed {seed:#x}:\n{}",
        failures.join("\n")
    );
}

#[test]
fn every_target_survives_a_fresh_seed() {
    if std::env::var("CLIPGRASP_FUZZ_SEED").is_ok() {
        say("fuzz: CLIPGRASP_FUZZ_SEED is set (a replay): no fresh-seed run");
        return;
    }
    let seconds = env_seconds("CLIPGRASP_FUZZ_FRESH_SECONDS").unwrap_or(2.0);
    if seconds <= 0.0 {
        say("fuzz: CLIPGRASP_FUZZ_FRESH_SECONDS=0: no fresh-seed run");
        return;
    }
    let seed = fresh_seed();
    say(&format!(
        "fuzz: fresh seed {seed:#x} (replay with CLIPGRASP_FUZZ_SEED={seed:#x})"
    ));
    let budget = Budget {
        execs: None,
        seconds: Some(seconds),
    };
    let mut cfg = RunConfig::new(seed, budget, out_dir());
    // Its own work folder: the fixed-seed run works at the same time.
    cfg.work_dir = out_dir().join("work-fresh");
    let failures = run_all(&cfg, "fresh");
    assert!(
        failures.is_empty(),
        "fresh seed {seed:#x} (replay with CLIPGRASP_FUZZ_SEED={seed:#x}):\n{}",
        failures.join("\n")
    );
}
