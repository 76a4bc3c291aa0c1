#!/usr/bin/env bash
# Radiance-field benchmark on lego at downscale 2 (400x400): our own 78/9 split of the 87
# shared training views (bench/lego_split.py), one fresh training per time budget, held-out
# PSNR/SSIM from `clipgrasp eval rgb`, steps/s from the run's log, peak RSS from GNU time.
#
# usage: bench/rgb_lego.sh [SECONDS...]   (default: 120 300 600 1800)
# env:   BIN=<clipgrasp binary> (default: build and use ./target/release/clipgrasp),
#        OUT=<folder> (default bench-out), LEGO=<lego folder> (default ../shared/data/lego)
# Writes $OUT/rgb_lego_<T>/ and prints one markdown table row per budget.
set -euo pipefail
cd "$(dirname "$0")/.."
budgets=("$@"); [ ${#budgets[@]} -gt 0 ] || budgets=(120 300 600 1800)
lego=${LEGO:-../shared/data/lego}
out=${OUT:-bench-out}
split=$out/lego_split
mkdir -p "$out"
python3 bench/lego_split.py "$lego" "$split" >/dev/null
if [ -z "${BIN:-}" ]; then cargo build --release -q; BIN=./target/release/clipgrasp; fi
command -v /usr/bin/time >/dev/null || { echo "needs GNU time (apt-get install time)"; exit 1; }
echo "| budget (s) | steps | steps/s | held-out PSNR (dB) | SSIM | peak RSS (GiB) |"
echo "|---|---|---|---|---|---|"
for t in "${budgets[@]}"; do
  run=$out/rgb_lego_$t
  rm -rf "$run"
  /usr/bin/time -v -o "$run.time" "$BIN" train rgb --data "$split/transforms_train.json" \
    --out "$run" --downscale 2 --max-seconds "$t" > "$run.log" 2>&1
  "$BIN" eval rgb --run "$run" --transforms "$split/transforms_val.json" > "$run.eval" 2>&1
  python3 - "$run" "$t" <<'PY'
import json, sys, re
run, t = sys.argv[1], sys.argv[2]
ev = json.load(open(f"{run}/eval_rgb_transforms_val.json"))
rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", open(f"{run}.time").read()).group(1))
print(f"| {t} | {ev['step']} | {ev['step']/ev['train_seconds']:.1f} | {ev['mean_psnr']:.2f} | {ev['mean_ssim']:.4f} | {rss/2**20:.2f} |")
PY
done
