//! `fuzz`: runs the fuzz targets for longer than CI does and prints, per target, executions,
//! executions per second, the fraction of mutated inputs past the parser's first check
//! (`past1st`), panics and hangs (with `--outcomes N`, also its N most frequent outcomes, each
//! marked `1st` when it is a first-check rejection); or replays a saved finding.
//! `bench/fuzz.sh` runs a campaign with it.
//!
//! ```text
//! cargo run --release -p clipgrasp-fuzz --bin fuzz -- --seconds 60 [--target NAME]...
//!     [--execs N] [--seed N] [--out DIR] [--time-limit-ms MS] [--outcomes N]
//! cargo run --release -p clipgrasp-fuzz --bin fuzz -- --list
//! cargo run --release -p clipgrasp-fuzz --bin fuzz -- --target NAME --replay DIR
//! cargo run --release -p clipgrasp-fuzz --bin fuzz -- [--target NAME] --write-seeds DIR
//! ```
//! Exit code 0 when nothing failed, 1 when a target panicked or hung, 2 on bad arguments or
//! when the harness itself failed.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clipgrasp_fuzz::{replay, targets, Budget, RunConfig, Runner, DEFAULT_SEED};

struct Args {
    seconds: Option<f64>,
    execs: Option<u64>,
    targets: Vec<String>,
    seed: u64,
    out: PathBuf,
    time_limit_ms: u64,
    replay: Option<PathBuf>,
    write_seeds: Option<PathBuf>,
    list: bool,
    outcomes: usize,
}

fn parse_u64(s: &str) -> Option<u64> {
    match s.strip_prefix("0x") {
        Some(h) => u64::from_str_radix(h, 16).ok(),
        None => s.parse().ok(),
    }
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        seconds: None,
        execs: None,
        targets: Vec::new(),
        seed: DEFAULT_SEED,
        out: std::env::temp_dir().join("clipgrasp-fuzz"),
        time_limit_ms: 2000,
        replay: None,
        write_seeds: None,
        list: false,
        outcomes: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--seconds" => {
                let v = value()?;
                a.seconds = Some(v.parse().map_err(|_| format!("--seconds {v}: not a number"))?);
            }
            "--execs" => {
                let v = value()?;
                a.execs = Some(parse_u64(&v).ok_or(format!("--execs {v}: not a count"))?);
            }
            "--target" => a.targets.extend(value()?.split(',').map(str::to_string)),
            "--seed" => {
                let v = value()?;
                a.seed = parse_u64(&v).ok_or(format!("--seed {v}: not a number"))?;
            }
            "--out" => a.out = PathBuf::from(value()?),
            "--time-limit-ms" => {
                let v = value()?;
                a.time_limit_ms = parse_u64(&v).ok_or(format!("--time-limit-ms {v}: not a number"))?;
            }
            "--replay" => a.replay = Some(PathBuf::from(value()?)),
            "--write-seeds" => a.write_seeds = Some(PathBuf::from(value()?)),
            "--list" => a.list = true,
            "--outcomes" => {
                let v = value()?;
                a.outcomes = v.parse().map_err(|_| format!("--outcomes {v}: not a count"))?;
            }
            "-h" | "--help" => {
                return Err("usage: fuzz [--seconds S] [--execs N] [--target NAME[,NAME]]... \
                     [--seed N] [--out DIR] [--time-limit-ms MS] [--outcomes N] | --list | --target NAME --replay DIR | --write-seeds DIR"
                    .into())
            }
            other => return Err(format!("unknown argument {other:?} (see --help)")),
        }
    }
    if a.seconds.is_none() && a.execs.is_none() {
        a.seconds = Some(60.0);
    }
    Ok(a)
}

fn main() -> ExitCode {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let all = targets();
    if args.list {
        for t in &all {
            println!("{:<20} {}", t.name, t.about);
            println!("{:<20} first check: {}", "", t.first_check.describe());
        }
        return ExitCode::SUCCESS;
    }
    if let Some(n) = args
        .targets
        .iter()
        .find(|n| !all.iter().any(|t| t.name == n.as_str()))
    {
        eprintln!("error: no target {n:?} (see --list)");
        return ExitCode::from(2);
    }
    let chosen: Vec<_> = all
        .iter()
        .filter(|t| args.targets.is_empty() || args.targets.iter().any(|n| n == t.name))
        .collect();
    if let Some(dir) = &args.write_seeds {
        for t in &chosen {
            let d = dir.join(t.name);
            let scratch = d.join("scratch");
            if let Err(e) = std::fs::create_dir_all(&scratch) {
                eprintln!("error: {}: {e}", scratch.display());
                return ExitCode::from(2);
            }
            let seeds = match (t.seeds)(&scratch) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {}: {e}", t.name);
                    return ExitCode::from(2);
                }
            };
            for (i, s) in seeds.iter().enumerate() {
                let sd = d.join(format!("seed-{i}"));
                if let Err(e) = s.write_to(&sd) {
                    eprintln!("error: {}: {e}", sd.display());
                    return ExitCode::from(2);
                }
                println!("{}", sd.display());
            }
        }
        return ExitCode::SUCCESS;
    }
    if let Some(dir) = &args.replay {
        let [t] = chosen.as_slice() else {
            eprintln!("error: --replay needs exactly one --target");
            return ExitCode::from(2);
        };
        match replay(t, dir) {
            Ok(Ok(())) => println!("{}: Ok", t.name),
            Ok(Err(e)) => println!("{}: Err: {e}", t.name),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        }
        return ExitCode::SUCCESS;
    }
    let mut cfg = RunConfig::new(
        args.seed,
        Budget {
            execs: args.execs,
            seconds: args.seconds,
        },
        args.out.clone(),
    );
    cfg.time_limit = Duration::from_millis(args.time_limit_ms);
    println!(
        "seed {:#x}, out {}, budget per target: {:?} execs, {:?} s",
        args.seed,
        args.out.display(),
        args.execs,
        args.seconds
    );
    println!(
        "{:<20} {:>9} {:>9} {:>7} {:>8} {:>7} {:>8} {:>6} {:>6} {:>5}",
        "target",
        "execs",
        "exec/s",
        "time s",
        "ok",
        "past1st",
        "outcomes",
        "corpus",
        "panics",
        "hangs"
    );
    let mut failed = false;
    for t in chosen {
        match Runner::run(t, &cfg) {
            Ok(s) => {
                println!(
                    "{:<20} {:>9} {:>9.0} {:>7.1} {:>8} {:>6.1}% {:>8} {:>6} {:>6} {:>5}",
                    s.target,
                    s.execs,
                    s.execs_per_second(),
                    s.seconds,
                    s.ok,
                    100.0 * s.past_first_fraction(),
                    s.outcomes,
                    s.corpus,
                    s.panics,
                    s.hangs
                );
                if s.slow > 0 {
                    println!(
                        "  {} inputs past the time limit once, within it on a second run",
                        s.slow
                    );
                }
                for o in s.top_outcomes.iter().take(args.outcomes) {
                    let stage = if o.past_first { "past" } else { "1st " };
                    println!("  {:>9} {stage} {}", o.count, o.signature);
                }
                for f in &s.findings {
                    failed = true;
                    println!(
                        "  {:?} saved in {}:\n    {}",
                        f.kind,
                        f.dir.display(),
                        f.message.replace('\n', "\n    ")
                    );
                }
            }
            Err(e) => {
                eprintln!("error: {}: {e}", t.name);
                return ExitCode::from(2);
            }
        }
    }
    if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}
