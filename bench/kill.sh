#!/usr/bin/env bash
# Kill campaign (issue 19, docs/BENCHMARKS.md "Kill tests"): every long stage SIGKILLed at 20
# random moments, rerun after each kill, then run to its end and compared with an
# uninterrupted run; the demo included. Usage: bench/kill.sh [KILLS] [SEED]
set -euo pipefail
cd "$(dirname "$0")/.."
export CLIPGRASP_KILLS="${1:-20}" CLIPGRASP_KILL_SEED="${2:-1}"
cargo test --release -p clipgrasp --test kill -- --include-ignored --nocapture --test-threads=1 2>&1 |
    grep -E "^(kill campaign|train-|demo|test |test result)"
