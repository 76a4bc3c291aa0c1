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
python3 - "$out" "${seeds[@]}" <<'PY'
import json, sys
out, seeds = sys.argv[1], sys.argv[2:]
reps = [json.load(open(f"{out}/seed{s}/run/eval_grounding.json")) for s in seeds]
def mean(vals):
    vals = [v for v in vals if v is not None]
    return sum(vals) / len(vals) if vals else None
f = lambda v, pct=True: "-" if v is None else (f"{100*v:.0f}%" if pct else f"{v:.2f}")
print(f"Oracle features ({reps[0]['model']}), seeds {' '.join(seeds)}, {sum(r['queries'] for r in reps)} queries, {sum(r['test_views'] for r in reps)} test views\n")
print("| opacity | 3D class | 3D colour+class | 3D attribute | 3D part | 2D loc | mIoU | boundary IoU | attr. P | attr. R | ground ms (mean/max) | heatmap ms |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
for i, m in enumerate(reps[0]["modes"]):
    ms = [r["modes"][i] for r in reps]
    g = lambda k, sub=None: mean([(x[k][sub] if sub else x[k]) for x in ms])
    qs = [q for x in ms for q in x["queries"]]
    def loc3(kind):
        sel = [q["hit_3d"] for q in qs if q["kind"] == kind]
        return sum(sel) / len(sel) if sel else None
    v2 = sum(q["views_2d"] for q in qs)
    loc2 = sum(q["hits_2d"] for q in qs) / v2 if v2 else None
    print(f"| {m['opacity']} | {f(loc3('class'))} | {f(loc3('colour_class'))} | {f(loc3('attribute'))} | {f(loc3('part'))} | {f(loc2)} | {f(g('miou'),0)} | {f(g('boundary_iou'),0)} | {f(g('attribute_precision'),0)} | {f(g('attribute_recall'),0)} | {g('ground_ms_mean'):.1f}/{max(x['ground_ms_max'] for x in ms):.1f} | {g('heatmap_ms_mean'):.0f} |")
PY
