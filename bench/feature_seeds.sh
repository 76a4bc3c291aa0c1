#!/usr/bin/env bash
# Seed spread of the feature field (not a test): retrain the feature field of a demo folder's
# run on its own radiance field and feature maps, once per binary and seed (500 steps), and
# print the product- and feature-opacity rows of `clipgrasp eval grounding` for each.
#
# usage: bench/feature_seeds.sh DEMO_DIR OUT BIN[,BIN...] [SEED...]   (default seeds: 0 1 2 3)
#   DEMO_DIR: a finished `clipgrasp demo --out DEMO_DIR`; OUT: where the runs go.
set -euo pipefail
[ $# -ge 3 ] || { sed -n 2,7p "$0"; exit 2; }
demo=$1 out=$2
IFS=, read -r -a bins <<< "$3"
shift 3
seeds=("$@"); [ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2 3)
mkdir -p "$out"
for s in "${seeds[@]}"; do
  for k in "${!bins[@]}"; do
    bin=${bins[$k]} run=$out/bin${k}_seed$s
    rm -rf "$run"
    "$bin" train feature --features "$demo/features" --rgb "$demo/run" --out "$run" \
      --max-steps 500 --seed "$s" > "$run.log" 2>&1
    "$bin" eval grounding --run "$run" --scene "$demo/scene" > "$run.eval" 2>&1
    echo "$bin seed $s: $(grep '^| product' "$run.eval") $(grep '^| feature' "$run.eval")"
  done
done
