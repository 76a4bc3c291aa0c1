#!/usr/bin/env bash
# A fuzzing campaign: the `fuzz` binary (crates/fuzz) on every target (or the ones named) for
# SECONDS each, on one seed, then a table per target: executions, executions per second, the
# fraction of mutated inputs that got past the parser's first check, and the findings (panics
# and hangs, each input saved for `--replay`).
#
# usage: bench/fuzz.sh [SECONDS_PER_TARGET] [TARGET[,TARGET...]]   (default 3600 s, every target)
# env:   CLIPGRASP_FUZZ_SEED (default: a fresh one from /dev/urandom, printed), JOBS (targets
#        run at once, default 1: each target then has a core to itself and its exec/s is its
#        own), OUT (default ${TMPDIR:-/tmp}/clipgrasp-fuzz-campaign; findings under
#        $OUT/findings/<target>/, one log per target), TIME_LIMIT_MS (per input, default 2000)
# Exit 1 when a target panicked or hung, 2 when the harness failed.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-3600}
targets=${2:-}
jobs=${JOBS:-1}
out=${OUT:-${TMPDIR:-/tmp}/clipgrasp-fuzz-campaign}
seed=${CLIPGRASP_FUZZ_SEED:-0x$(od -An -N8 -tx8 /dev/urandom | tr -d ' \n')}
cargo build --release -q -p clipgrasp-fuzz --bin fuzz
bin=./target/release/fuzz
[ -n "$targets" ] || targets=$("$bin" --list | awk '!/^ / {print $1}' | paste -sd, -)
mkdir -p "$out/logs"
IFS=, read -r -a names <<< "$targets"
echo "fuzz: seed $seed (replay with CLIPGRASP_FUZZ_SEED=$seed bench/fuzz.sh $seconds $targets)," \
  "${#names[@]} targets x $seconds s, $jobs at once, out $out" >&2
status=0
run_one() {
  local rc=0
  "$bin" --seconds "$seconds" --target "$1" --seed "$seed" --out "$out" \
    --time-limit-ms "${TIME_LIMIT_MS:-2000}" > "$out/logs/$1.log" 2>&1 || rc=$?
  echo "$rc" > "$out/logs/$1.rc"
}
for t in "${names[@]}"; do
  while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do wait -n || true; done
  rm -f "$out/logs/$t.rc"
  run_one "$t" &
done
wait
for t in "${names[@]}"; do
  rc=$(cat "$out/logs/$t.rc" 2>/dev/null || echo 2)
  if [ "$rc" -eq 1 ] && [ "$status" -eq 0 ]; then
    status=1
  elif [ "$rc" -ne 0 ] && [ "$rc" -ne 1 ]; then
    echo "error: $t: the harness failed (exit $rc), see $out/logs/$t.log" >&2
    status=2
  fi
done
printf '\n| target | executions | exec/s | past first check | findings |\n|---|---|---|---|---|\n'
for t in "${names[@]}"; do
  log="$out/logs/$t.log"
  # The binary's row: target execs exec/s time ok past1st outcomes corpus panics hangs.
  row=$(awk -v t="$t" '$1 == t && NF >= 10 {print; exit}' "$log")
  if [ -z "$row" ]; then
    printf '| %s | - | - | - | harness failed (%s) |\n' "$t" "$log"
    continue
  fi
  read -r _ execs rate _ _ past _ _ panics hangs <<< "$row"
  saved=$(grep -c ' saved in ' "$log" || true)
  found="0"
  [ "$((panics + hangs))" -eq 0 ] || found="$panics panics, $hangs hangs ($saved saved inputs)"
  printf '| %s | %s | %s | %s | %s |\n' "$t" "$execs" "$rate" "$past" "$found"
done
if [ "$status" -ne 0 ]; then
  echo >&2
  grep -h -A1 ' saved in ' "$out"/logs/*.log >&2 || true
  echo "replay a saved input: ./target/release/fuzz --target NAME --replay DIR;" \
    "rerun a target's inputs exactly: ./target/release/fuzz --seed $seed --execs N --target NAME" >&2
fi
exit "$status"
