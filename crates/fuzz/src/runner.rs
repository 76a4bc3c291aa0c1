//! The runner: executes a target on mutated inputs on a worker thread, under `catch_unwind`
//! and a per-input time limit, and records executions, panics and hangs (inputs saved for
//! [`replay`]).

use std::cell::RefCell;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use crate::error::FuzzError;
use crate::input::Input;
use crate::mutate::Mutator;
use crate::rng::Rng;
use crate::targets::Target;

/// When a target's run stops: after `execs` executions or `seconds` of wall time, whichever
/// comes first (`None`: no limit of that kind; at least one must be set).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// Executions, seeds included.
    pub execs: Option<u64>,
    /// Wall-clock seconds.
    pub seconds: Option<f64>,
}

/// Settings of a run.
#[derive(Clone, Debug)]
pub struct RunConfig {
    /// Seed of the mutator: the same seed and execution budget give the same inputs.
    pub seed: u64,
    /// When to stop.
    pub budget: Budget,
    /// An input running longer than this is a hang.
    pub time_limit: Duration,
    /// Findings go to `<out_dir>/findings/<target>/`.
    pub out_dir: PathBuf,
    /// The work folder is `<work_dir>/<target>/` (`<out_dir>/work` by default; two runs at
    /// once need two).
    pub work_dir: PathBuf,
    /// Most inputs kept in the corpus (seeds included).
    pub max_corpus: usize,
    /// Largest file a mutation may produce, in bytes (at least the largest seed file).
    pub max_file: usize,
    /// The run of a target stops after this many hangs (each leaves a thread behind).
    pub max_hangs: usize,
}

impl RunConfig {
    /// Defaults: 2 s per input, corpus of 256, files up to 256 KiB, stop after 3 hangs.
    pub fn new(seed: u64, budget: Budget, out_dir: PathBuf) -> Self {
        Self {
            seed,
            budget,
            time_limit: Duration::from_secs(2),
            work_dir: out_dir.join("work"),
            out_dir,
            max_corpus: 256,
            max_file: 256 << 10,
            max_hangs: 3,
        }
    }
}

/// What kind of failure an input caused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FindingKind {
    /// The target panicked.
    Panic,
    /// The target ran past the time limit.
    Hang,
}

/// A failing input, saved for reproduction.
#[derive(Clone, Debug)]
pub struct Finding {
    pub kind: FindingKind,
    /// The panic message and location, or the time limit passed.
    pub message: String,
    /// The folder holding the input's files and `message.txt`.
    pub dir: PathBuf,
}

/// How often mutated inputs had one outcome.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OutcomeCount {
    /// `ok`, or the message without its digits and quoted text (see `signature`).
    pub signature: String,
    /// Mutated inputs with this outcome.
    pub count: u64,
    /// Whether the first input with this outcome got past the first check.
    pub past_first: bool,
}

/// What a run of one target did.
#[derive(Clone, Debug, Default)]
pub struct Stats {
    /// Target name.
    pub target: String,
    /// Executions, seeds included.
    pub execs: u64,
    /// Wall time of the run (seed generation excluded).
    pub seconds: f64,
    /// Executions that returned `Ok`.
    pub ok: u64,
    /// Executions of mutated inputs (the seeds' excluded).
    pub mutants: u64,
    /// Mutated inputs that got past the target's first check ([`Target::first_check`]):
    /// `Ok`, or an error of a later stage.
    pub past_first: u64,
    /// Distinct outcomes seen (error messages without their digits).
    pub outcomes: usize,
    /// The most frequent outcomes of mutated inputs (seeds excluded), most frequent first.
    pub top_outcomes: Vec<OutcomeCount>,
    /// Inputs in the corpus at the end.
    pub corpus: usize,
    pub panics: u64,
    /// Inputs past the time limit on two runs (the second with [`CONFIRM`] times the limit).
    pub hangs: u64,
    /// Inputs past the time limit on the first run only (a stalled machine, or slow inputs).
    pub slow: u64,
    /// The saved inputs (one per distinct failure message).
    pub findings: Vec<Finding>,
}

impl Stats {
    /// Executions per second.
    pub fn execs_per_second(&self) -> f64 {
        self.execs as f64 / self.seconds.max(1e-9)
    }

    /// The fraction of mutated inputs that got past the first check (0 without mutants).
    pub fn past_first_fraction(&self) -> f64 {
        self.past_first as f64 / self.mutants.max(1) as f64
    }
}

/// The name of worker threads; the panic hook keeps their panics quiet.
const WORKER: &str = "clipgrasp-fuzz-worker";

thread_local! {
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Installs (once) a panic hook that records the panics of worker threads instead of printing
/// them, and passes every other thread's panic to the previous hook.
fn install_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if std::thread::current().name() == Some(WORKER) {
                // The message, and the project's frames of the backtrace (a panic inside std
                // names only std's line).
                let bt = std::backtrace::Backtrace::force_capture().to_string();
                let frames: Vec<&str> = bt
                    .lines()
                    .map(str::trim)
                    .filter(|l| l.contains("clipgrasp") && !l.contains("clipgrasp_fuzz"))
                    .take(6)
                    .collect();
                let text = format!("{info}\n{}", frames.join("\n"));
                LAST_PANIC.with(|p| *p.borrow_mut() = Some(text));
            } else {
                prev(info);
            }
        }));
    });
}

/// The result of one execution as the worker reports it.
enum Outcome {
    Returned(Result<(), String>),
    Panicked(String),
}

/// A worker thread that runs the target on the folders it is sent.
struct Worker {
    tx: Sender<PathBuf>,
    rx: Receiver<Outcome>,
}

impl Worker {
    fn spawn(run: fn(&Path) -> Result<(), String>) -> Result<Worker, FuzzError> {
        let (tx, in_rx) = mpsc::channel::<PathBuf>();
        let (out_tx, rx) = mpsc::channel();
        std::thread::Builder::new()
            .name(WORKER.into())
            .stack_size(64 << 20)
            .spawn(move || {
                for dir in in_rx {
                    let r = std::panic::catch_unwind(|| run(&dir));
                    let o = match r {
                        Ok(r) => Outcome::Returned(r),
                        Err(payload) => {
                            let msg = LAST_PANIC
                                .with(|p| p.borrow_mut().take())
                                .unwrap_or_else(|| panic_text(payload.as_ref()));
                            Outcome::Panicked(msg)
                        }
                    };
                    if out_tx.send(o).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| FuzzError::Worker(format!("cannot start a worker thread: {e}")))?;
        Ok(Worker { tx, rx })
    }
}

/// An input past the time limit runs again with this many times the limit before it counts as
/// a hang.
const CONFIRM: u32 = 5;

/// Runs the target on `dir` on `worker`: its outcome, or `None` past `limit` (the worker is then
/// left to finish on its own and a new one takes its place).
fn execute(
    worker: &mut Worker,
    run: fn(&Path) -> Result<(), String>,
    dir: &Path,
    limit: Duration,
) -> Result<Option<Outcome>, FuzzError> {
    worker
        .tx
        .send(dir.to_path_buf())
        .map_err(|_| FuzzError::Worker("the worker thread stopped".into()))?;
    match worker.rx.recv_timeout(limit) {
        Ok(o) => Ok(Some(o)),
        Err(RecvTimeoutError::Timeout) => {
            *worker = Worker::spawn(run)?;
            Ok(None)
        }
        Err(RecvTimeoutError::Disconnected) => {
            Err(FuzzError::Worker("the worker thread died".into()))
        }
    }
}

fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic with a non-string payload".into())
}

/// An outcome with the work folder, digits and quoted text removed (so `line 3` and `line 4`,
/// or two bad values of one key, are one behaviour), cut short.
fn signature(r: &Result<(), String>, work: &str) -> String {
    match r {
        Ok(()) => "ok".into(),
        Err(e) => {
            let mut out = String::new();
            let mut quoted = false;
            for c in e.replace(work, "").chars() {
                if c == '"' {
                    quoted = !quoted;
                    out.push(c);
                } else if !quoted && !c.is_ascii_digit() {
                    out.push(c);
                }
            }
            out.chars().take(96).collect()
        }
    }
}

/// FNV-1a of an input's names and bytes: names saved findings.
fn input_hash(input: &Input) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for f in &input.files {
        for &b in f.name.as_bytes().iter().chain([0u8].iter()).chain(&f.bytes) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01B3);
        }
    }
    h
}

/// Runs targets.
#[derive(Debug, Default)]
pub struct Runner;

impl Runner {
    /// Fuzzes `target` within `cfg.budget`: its seeds first, then mutants of the corpus.
    /// Errors only when the harness itself fails (seeds cannot be made, folders cannot be
    /// written); panics and hangs of the target are in the returned [`Stats`].
    pub fn run(target: &Target, cfg: &RunConfig) -> Result<Stats, FuzzError> {
        install_hook();
        let io = |what: &'static str, p: &Path, cause: std::io::Error| FuzzError::Io {
            what,
            path: p.to_path_buf(),
            cause,
        };
        let work = cfg.work_dir.join(target.name);
        if work.exists() {
            std::fs::remove_dir_all(&work).map_err(|e| io("cannot clear", &work, e))?;
        }
        let seed_dir = work.join("seeds");
        std::fs::create_dir_all(&seed_dir).map_err(|e| io("cannot create", &seed_dir, e))?;
        let seeds = (target.seeds)(&seed_dir).map_err(|message| FuzzError::Seeds {
            target: target.name,
            message,
        })?;
        if seeds.is_empty() {
            return Err(FuzzError::NoSeed {
                target: target.name,
            });
        }
        let largest = seeds
            .iter()
            .flat_map(|s| s.files.iter().map(|f| f.bytes.len()))
            .max()
            .unwrap_or(0);
        let mut mutator = Mutator::new(cfg.seed, cfg.max_file.max(2 * largest));
        let mut pick = Rng::new(cfg.seed ^ 0xC0FF_EE00_D00D_F00D);
        let current = work.join("current");
        let work_text = current.to_string_lossy().into_owned();
        let mut stats = Stats {
            target: target.name.into(),
            ..Stats::default()
        };
        // Outcome signature -> (mutants with it, whether the first got past the first check).
        let mut seen: HashMap<String, (u64, bool)> = HashMap::new();
        let mut saved: HashSet<String> = HashSet::new();
        let mut corpus: Vec<Input> = seeds.clone();
        let n_seeds = seeds.len();
        let mut worker = Worker::spawn(target.run)?;
        let confirm_limit = cfg.time_limit * CONFIRM;
        let start = Instant::now();
        let mut queue: std::collections::VecDeque<Input> = seeds.into();
        loop {
            let elapsed = start.elapsed().as_secs_f64();
            let out_of_execs = cfg.budget.execs.is_some_and(|n| stats.execs >= n);
            let out_of_time = cfg.budget.seconds.is_some_and(|s| elapsed >= s);
            let no_budget = cfg.budget.execs.is_none() && cfg.budget.seconds.is_none();
            if out_of_execs || out_of_time || no_budget || stats.hangs as usize >= cfg.max_hangs {
                break;
            }
            let input = match queue.pop_front() {
                Some(i) => i,
                None => {
                    // Half the time a seed: without coverage feedback, valid inputs are the
                    // surest way past the first checks.
                    let n = if pick.one_in(2) {
                        n_seeds
                    } else {
                        corpus.len()
                    };
                    let base = &corpus[pick.below(n)];
                    mutator.mutate(base, &corpus)
                }
            };
            if current.exists() {
                std::fs::remove_dir_all(&current).map_err(|e| io("cannot clear", &current, e))?;
            }
            input
                .write_to(&current)
                .map_err(|e| io("cannot write the input to", &current, e))?;
            stats.execs += 1;
            let mutant = stats.execs > n_seeds as u64;
            stats.mutants += u64::from(mutant);
            let mut outcome = execute(&mut worker, target.run, &current, cfg.time_limit)?;
            if outcome.is_none() {
                // Past the limit: run it again on a fresh worker with a longer one, so that a
                // stalled machine is not taken for a hang.
                outcome = execute(&mut worker, target.run, &current, confirm_limit)?;
                stats.slow += u64::from(outcome.is_some());
            }
            let (result, failure) = match outcome {
                Some(Outcome::Returned(r)) => (Some(r), None),
                Some(Outcome::Panicked(msg)) => {
                    stats.panics += 1;
                    (None, Some((FindingKind::Panic, msg)))
                }
                None => {
                    stats.hangs += 1;
                    let msg = format!(
                        "no result within {:?}, nor within {confirm_limit:?} on a second run",
                        cfg.time_limit
                    );
                    (None, Some((FindingKind::Hang, msg)))
                }
            };
            if let Some((kind, message)) = failure {
                // One saved input per distinct message (a panic location repeats).
                let key = format!("{kind:?} {}", signature(&Err(message.clone()), ""));
                if saved.insert(key) {
                    let name = format!(
                        "{}-{:016x}",
                        if kind == FindingKind::Panic {
                            "panic"
                        } else {
                            "hang"
                        },
                        input_hash(&input)
                    );
                    let dir = cfg.out_dir.join("findings").join(target.name).join(name);
                    input
                        .write_to(&dir)
                        .map_err(|e| io("cannot save", &dir, e))?;
                    std::fs::write(dir.join("message.txt"), &message)
                        .map_err(|e| io("cannot save", &dir, e))?;
                    stats.findings.push(Finding { kind, message, dir });
                }
                continue;
            }
            let Some(result) = result else { continue };
            stats.ok += u64::from(result.is_ok());
            let stripped = result.clone().map_err(|e| e.replace(&work_text, ""));
            let passed = target.first_check.passed(&input, &stripped);
            stats.past_first += u64::from(mutant && passed);
            let sig = signature(&result, &work_text);
            let new = !seen.contains_key(&sig);
            seen.entry(sig).or_insert((0, passed)).0 += u64::from(mutant);
            if new && mutant {
                // A new behaviour: keep the input to mutate further.
                if corpus.len() < cfg.max_corpus {
                    corpus.push(input);
                } else {
                    let i = n_seeds + pick.below(corpus.len() - n_seeds);
                    corpus[i] = input;
                }
            }
        }
        stats.seconds = start.elapsed().as_secs_f64();
        stats.outcomes = seen.len();
        let mut top: Vec<OutcomeCount> = seen
            .into_iter()
            .filter(|(_, (n, _))| *n > 0)
            .map(|(signature, (count, past_first))| OutcomeCount {
                signature,
                count,
                past_first,
            })
            .collect();
        top.sort_by(|a, b| (b.count.cmp(&a.count)).then_with(|| a.signature.cmp(&b.signature)));
        top.truncate(32);
        stats.top_outcomes = top;
        stats.corpus = corpus.len();
        Ok(stats)
    }
}

/// Runs `target` once on the input saved in `dir` (a finding's folder), on this thread: a
/// panic propagates with its backtrace. The outer error is the harness's; the inner result is
/// the target's verdict (`Err`: the parser refused the input, with its message).
pub fn replay(target: &Target, dir: &Path) -> Result<Result<(), String>, FuzzError> {
    let io = |what: &'static str, p: &Path, cause: std::io::Error| FuzzError::Io {
        what,
        path: p.to_path_buf(),
        cause,
    };
    let input = Input::read_dir(dir).map_err(|e| io("cannot read", dir, e))?;
    let tmp = tempfile::tempdir().map_err(|e| {
        io(
            "cannot make a temporary folder in",
            &std::env::temp_dir(),
            e,
        )
    })?;
    input
        .write_to(tmp.path())
        .map_err(|e| io("cannot write", tmp.path(), e))?;
    Ok((target.run)(tmp.path()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn seeds(_: &Path) -> Result<Vec<Input>, String> {
        Ok(vec![Input::single("x.txt", b"0 1 2".to_vec())])
    }

    fn picky(dir: &Path) -> Result<(), String> {
        let s = std::fs::read_to_string(dir.join("x.txt")).map_err(|e| e.to_string())?;
        if s.contains('-') {
            panic!("found a minus");
        }
        if s.contains("65535") {
            std::thread::sleep(Duration::from_secs(3));
        }
        Ok(())
    }

    #[test]
    fn panics_and_hangs_are_caught_counted_and_saved() {
        let out = tempfile::tempdir().unwrap();
        let t = Target {
            name: "picky",
            about: "test",
            seeds,
            run: picky,
            first_check: crate::stage::FirstCheck {
                files: &["x.txt"],
                formats: &[],
                messages: &[],
            },
        };
        let mut cfg = RunConfig::new(
            1,
            Budget {
                execs: Some(3000),
                seconds: Some(30.0),
            },
            out.path().to_path_buf(),
        );
        // The 3 s sleep is past 200 ms and past the second run's 1 s.
        cfg.time_limit = Duration::from_millis(200);
        cfg.max_hangs = 2;
        let s = Runner::run(&t, &cfg).unwrap();
        assert!(s.panics > 0 && s.hangs >= 1, "{s:?}");
        let p = s
            .findings
            .iter()
            .find(|f| f.kind == FindingKind::Panic)
            .unwrap();
        assert!(p.message.contains("found a minus"), "{}", p.message);
        let replayed = std::panic::catch_unwind(|| replay(&t, &p.dir));
        assert!(replayed.is_err(), "the saved input panics again");
    }

    fn no_letters(dir: &Path) -> Result<(), String> {
        let s = std::fs::read(dir.join("x.txt")).map_err(|e| format!("x.txt: cannot read: {e}"))?;
        if s.iter().any(u8::is_ascii_alphabetic) {
            return Err("a letter where digits belong".into());
        }
        if s.contains(&b'7') {
            return Err("no sevens".into());
        }
        Ok(())
    }

    #[test]
    fn mutants_past_the_first_check_are_counted() {
        let out = tempfile::tempdir().unwrap();
        let t = Target {
            name: "no_letters",
            about: "test",
            seeds,
            run: no_letters,
            first_check: crate::stage::FirstCheck {
                files: &["x.txt"],
                formats: &[],
                messages: &["a letter where"],
            },
        };
        let budget = Budget {
            execs: Some(2000),
            seconds: None,
        };
        let s = Runner::run(&t, &RunConfig::new(7, budget, out.path().to_path_buf())).unwrap();
        assert_eq!(s.mutants, s.execs - 1, "{s:?}");
        // Letters (and an emptied or missing file) stop some, the rest get past: `Ok` or the
        // later "no sevens".
        assert!(s.past_first > s.ok && s.past_first < s.mutants, "{s:?}");
        let sevens = s.top_outcomes.iter().find(|o| o.signature == "no sevens");
        assert!(
            sevens.is_some_and(|o| o.past_first && o.count <= s.past_first),
            "{s:?}"
        );
        let letters = s
            .top_outcomes
            .iter()
            .find(|o| o.signature.starts_with("a letter"));
        assert!(letters.is_some_and(|o| !o.past_first), "{s:?}");
    }
}
