//! clipgrasp-fuzz: fuzz targets for every parser of user files, and the small mutation
//! fuzzer that drives them on stable Rust (cargo-fuzz needs nightly and a sanitizer runtime;
//! this harness needs neither, so CI runs it as an ordinary test for a bounded time).
//!
//! **How it works.**
//! - An [`Input`] is a *bundle* of named files ([`FileInput`]): a single `grounding.json`, or a
//!   whole folder (a COLMAP model, a run folder with its checkpoints, a CLIP folder, a
//!   `transforms.json` with its images). Each file has a [`Kind`] that picks its mutations.
//! - The [`Mutator`] is deterministic (a seeded [`Rng`]): byte flips, inserts, deletes,
//!   truncation, splicing with other corpus entries, and structure-aware mutations by kind:
//!   JSON (numbers replaced by NaN-like / huge / negative / zero / out-of-range values, keys
//!   dropped or added, types changed, deep nesting, long and odd strings, arrays emptied or
//!   repeated, subtrees spliced from other entries), whitespace-separated text (COLMAP `.txt`:
//!   numeric fields replaced, lines dropped or repeated), safetensors (the JSON header mutated
//!   and re-framed, the length prefix and the data corrupted) and PNG (chunks mutated with their
//!   CRC recomputed, so the decoder gets past the checksum; IHDR sizes and depths replaced).
//! - The [`Runner`] writes each input into a fresh folder and calls the target there on a
//!   worker thread under [`std::panic::catch_unwind`]; the main thread waits at most the
//!   per-input time limit ([`RunConfig::time_limit`], 2 s by default). A panic or an input past
//!   the limit twice (a *hang*: the worker is abandoned and the input run again on a new one
//!   with five times the limit, so that a stalled machine is not taken for a hang) is counted
//!   and the input saved under [`RunConfig::out_dir`] with the message, for [`replay`].
//! - Without coverage instrumentation the only feedback is the *outcome*: the target's error
//!   message with its digits removed. An input whose outcome was not seen before joins the
//!   corpus (bounded), so inputs that get past one check are mutated further.
//! - Each target names its parser's *first check* ([`FirstCheck`]: the files read, JSON
//!   syntax, safetensors framing, an image header); the runner counts the mutated inputs that
//!   got past it ([`Stats::past_first`]), the measure of whether the mutations reach the
//!   parsers' later stages at all.
//! - A process abort (stack overflow, out of memory) cannot be caught: the input that caused
//!   it is still in the work folder (`<out_dir>/work/<target>/current`).
//!
//! **Targets** ([`targets`]): each calls the real public parsing function and requires only
//! that it returns `Ok` or `Err`, never panics, never hangs. Their seeds ([`Target::seeds`])
//! are valid files generated in code and checked to parse.
//!
//! Run: `cargo test --release -p clipgrasp-fuzz` (a fixed seed for a fixed number of
//! executions, then a fresh seed for 2 s per target; `CLIPGRASP_FUZZ_EXECS`,
//! `CLIPGRASP_FUZZ_SECONDS`, `CLIPGRASP_FUZZ_SEED`, `CLIPGRASP_FUZZ_FRESH_SECONDS`,
//! `CLIPGRASP_FUZZ_TARGET`), or longer with
//! `cargo run --release -p clipgrasp-fuzz --bin fuzz -- --seconds 60 [--target NAME]`, or a
//! campaign over every target with `bench/fuzz.sh [SECONDS_PER_TARGET] [TARGETS]`.

mod error;
mod input;
mod mutate;
mod rng;
mod runner;
mod seeds;
mod stage;
mod targets;

pub use error::FuzzError;
pub use input::{FileInput, Input, Kind};
pub use mutate::Mutator;
pub use rng::Rng;
pub use runner::{replay, Budget, Finding, FindingKind, OutcomeCount, RunConfig, Runner, Stats};
pub use stage::{FirstCheck, Format};
pub use targets::{targets, Target};

/// The seed CI uses when `CLIPGRASP_FUZZ_SEED` is not set.
pub const DEFAULT_SEED: u64 = 0x5EED_C11F;
