#!/usr/bin/env bash
# The demo on several generated scenes: `clipgrasp demo --seed S` per seed (scene, window
# encoder with MODEL, radiance field, feature field, queries, grasp, `eval grounding` over the
# queries derived from the scene's ground truth), then one markdown table over all seeds.
# Scene seeds below 1000 were never seen by `train-clip`.
#
# usage: bench/demo_seeds.sh [SEED...]     (default seeds: 21 22)
# env:   MODEL=<dir|hub id> (default: the bundled model), OUT (default bench-out/demo_seeds)
# A seed's folder is reused stage by stage, as the demo does; delete it to redo it.
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=("$@"); [ ${#seeds[@]} -gt 0 ] || seeds=(21 22)
out=${OUT:-bench-out/demo_seeds}
cargo build --release -q
mkdir -p "$out"
model=(); [ -z "${MODEL:-}" ] || model=(--model "$MODEL")
for s in "${seeds[@]}"; do
  /usr/bin/env time -f "seed $s: demo %e s, peak RSS %M kB" ./target/release/clipgrasp demo --seed "$s" --out "$out/seed$s" "${model[@]}" > "$out/seed$s.log" 2>&1
  tail -n 1 "$out/seed$s.log" >&2
done
python3 bench/grounding_table.py "Demo, window encoder" "$out"/seed{}/eval_grounding.json "${seeds[@]}"
