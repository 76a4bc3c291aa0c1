//! Every fuzz target for a bounded number of executions with a fixed seed (reproducible in
//! CI): no panic, no hang. Environment:
//! - `CLIPGRASP_FUZZ_EXECS`: executions per target (default 1500, seeds included);
//! - `CLIPGRASP_FUZZ_SECONDS`: a time budget per target instead (not reproducible);
//! - `CLIPGRASP_FUZZ_SEED`: another seed (decimal or `0x` hex);
//! - `CLIPGRASP_FUZZ_TARGET`: only these targets (comma-separated).
//!
//! Findings are saved under `<CARGO_TARGET_TMPDIR>/fuzz/findings/<target>/`; replay one with
//! `cargo run --release -p clipgrasp-fuzz --bin fuzz -- --target NAME --replay DIR`.

use std::path::PathBuf;

use clipgrasp_fuzz::{targets, Budget, RunConfig, Runner, DEFAULT_SEED};

fn env_u64(name: &str) -> Option<u64> {
    let v = std::env::var(name).ok()?;
    let parsed = match v.strip_prefix("0x") {
        Some(h) => u64::from_str_radix(h, 16).ok(),
        None => v.parse().ok(),
    };
    Some(parsed.unwrap_or_else(|| panic!("{name}={v}: not a number")))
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

#[test]
fn every_target_survives_its_budget() {
    let seed = env_u64("CLIPGRASP_FUZZ_SEED").unwrap_or(DEFAULT_SEED);
    let budget = match std::env::var("CLIPGRASP_FUZZ_SECONDS") {
        Ok(s) => Budget {
            execs: None,
            seconds: Some(
                s.parse()
                    .unwrap_or_else(|_| panic!("CLIPGRASP_FUZZ_SECONDS={s}")),
            ),
        },
        Err(_) => Budget {
            execs: Some(env_u64("CLIPGRASP_FUZZ_EXECS").unwrap_or(1500)),
            seconds: None,
        },
    };
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz");
    let cfg = RunConfig::new(seed, budget, out);
    let mut failures = Vec::new();
    for t in chosen() {
        let s = Runner::run(&t, &cfg).unwrap_or_else(|e| panic!("{}: {e}", t.name));
        println!(
            "{:<20} {:>7} execs {:>8.0}/s {:>6.1} s  ok {:>6}  outcomes {:>4}  panics {}  hangs {}",
            s.target,
            s.execs,
            s.execs_per_second(),
            s.seconds,
            s.ok,
            s.outcomes,
            s.panics,
            s.hangs
        );
        for f in &s.findings {
            failures.push(format!(
                "{} {:?} (input in {}): {}",
                t.name,
                f.kind,
                f.dir.display(),
                f.message
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "seed {seed:#x}:\n{}",
        failures.join("\n")
    );
}
