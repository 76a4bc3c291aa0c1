#!/usr/bin/env bash
# Grounding benchmark with oracle features on generated scenes: per seed, generate the scene,
# train the radiance field (RGB_SECONDS), build oracle feature maps with MODEL, train the
# feature field (default settings), run `clipgrasp eval grounding` (all three opacity modes),
# then print a markdown table: localisation pooled over all queries (3D) and (query, view)
# pairs (2D) of all seeds; IoUs, attribute precision/recall and timings averaged over seeds.
#
# usage: bench/grounding.sh [SEED...]          (default seeds: 101 102 103)
# env:   MODEL=<dir|hub id>  (default: the hand-built bag-of-words test CLIP, written to
#        bench-out/bow_clip), RGB_SECONDS (default 90), OUT (default bench-out/grounding)
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=("$@"); [ ${#seeds[@]} -gt 0 ] || seeds=(101 102 103)
out=${OUT:-bench-out/grounding}
rgb_s=${RGB_SECONDS:-90}
cargo build --release -q
mkdir -p "$out"
if [ -z "${MODEL:-}" ]; then
  MODEL=bench-out/bow_clip
  cargo run --release -q -p clipgrasp-query --example bow_clip -- "$MODEL" 64 >/dev/null
fi
B=./target/release/clipgrasp
for s in "${seeds[@]}"; do
  d=$out/seed$s
  # Each stage runs only when its output is missing (delete a file to redo from there).
  mkdir -p "$d"
  [ -f "$d/scene/scene.json" ] || $B synth --seed "$s" --out "$d/scene" --force > "$d/synth.log"
  [ -f "$d/run/rgb.safetensors" ] || $B train rgb --data "$d/scene/transforms_train.json" --out "$d/run" --max-seconds "$rgb_s" > "$d/rgb.log" 2>&1
  [ -f "$d/features/index.json" ] || $B encode --mode oracle --scene "$d/scene" --model "$MODEL" --out "$d/features" > "$d/encode.log" 2>&1
  [ -f "$d/run/feature.safetensors" ] || $B train feature --features "$d/features" --out "$d/run" > "$d/feature.log" 2>&1
  [ -f "$d/run/eval_grounding.json" ] || $B eval grounding --run "$d/run" --scene "$d/scene" > "$d/eval.log" 2>&1
  echo "seed $s: $(grep -c . "$d/run/eval_grounding.md") lines in $d/run/eval_grounding.md" >&2
done
python3 bench/grounding_table.py "Oracle features" "$out"/seed{}/run/eval_grounding.json "${seeds[@]}"
