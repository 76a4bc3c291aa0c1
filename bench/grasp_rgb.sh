#!/usr/bin/env bash
# Grasp success on generated scenes, geometry from the trained radiance field (σ1) against the
# analytic ground-truth geometry, on the same ground-truth groundings (not a test).
#
#   bench/grasp_rgb.sh [OUT_DIR]        (default /tmp/clipgrasp-bench-grasp)
#   env: SEEDS="11 12 13 14"  TRAIN_STEPS=800 (or TRAIN_S=120 for a time budget)  OBJECTS=5
#        BIN=target/release/clipgrasp  CONFIGS="vis0.5 ... analytic"
#
# Per seed: `clipgrasp synth`, `clipgrasp train rgb --max-steps $TRAIN_STEPS` (a step budget,
# so that the field does not depend on how busy the machine is; under the shared bench lock;
# skipped when the run exists), then per object (and per non-main part) a
# ground-truth grounding (`grasp-gt grounding`: its depth pixels in 8 views, back-projected),
# `clipgrasp grasp` with each geometry config below, and `grasp-gt score` (centre inside the
# target's box, width <= 0.08 m, hand free of the other objects' boxes and above the table,
# joints reaching the pose). Writes OUT_DIR/results.jsonl and prints the summary (jq).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/clipgrasp}
OUT=${1:-/tmp/clipgrasp-bench-grasp}
SEEDS=${SEEDS:-"11 12 13 14"}
TRAIN_STEPS=${TRAIN_STEPS:-800}
if [ -n "${TRAIN_S:-}" ]; then BUDGET=(--max-seconds "$TRAIN_S"); else BUDGET=(--max-steps "$TRAIN_STEPS"); fi
OBJECTS=${OBJECTS:-5}
LOCK=${LOCK:-/work/coord/bench.lock}
[ -x "$BIN" ] || { echo "build first: cargo build --release -p clipgrasp" >&2; exit 1; }
mkdir -p "$OUT/configs"
# Geometry configs: name -> PickConfig JSON ("analytic" is the ground-truth geometry file).
echo '{"field": {"visibility_threshold": 0.5}}' > "$OUT/configs/vis0.5.json"
echo '{"field": {"visibility_threshold": 0.3}}' > "$OUT/configs/vis0.3.json"
echo '{"field": {"visibility_threshold": 0.7}}' > "$OUT/configs/vis0.7.json"
echo '{"field": {"occupancy": "density", "alpha_threshold": 0.5}}' > "$OUT/configs/density0.5.json"
echo '{"field": {"occupancy": "density", "alpha_threshold": 0.1}}' > "$OUT/configs/density0.1.json"
CONFIGS=${CONFIGS:-"vis0.5 vis0.3 vis0.7 density0.5 density0.1 analytic"}
RESULTS="$OUT/results.jsonl"
: > "$RESULTS"
lock() { if [ -e "$LOCK" ]; then flock "$LOCK" "$@"; else "$@"; fi; }

for seed in $SEEDS; do
    scene="$OUT/scene$seed"
    run="$OUT/run$seed"
    [ -f "$scene/scene.json" ] || nice -n 19 "$BIN" synth --seed "$seed" --objects "$OBJECTS" --out "$scene"
    if [ ! -f "$run/rgb.safetensors" ]; then
        rm -rf "$run"
        lock "$BIN" train rgb --data "$scene/transforms_train.json" --out "$run" \
            "${BUDGET[@]}" 2> "$OUT/train$seed.log"
    fi
    "$BIN" grasp-gt geometry --scene "$scene" --out "$scene/gt_geometry.json" 2>/dev/null
    "$BIN" grasp-gt occupancy --scene "$scene" --run "$run" --thresholds 0.3,0.5,0.7 \
        > "$OUT/occupancy$seed.jsonl"
    # Queries: every object, and every non-main part ("id part").
    queries=$(jq -r '.objects[] | "\(.id) -", (.id as $i | .parts[] | select(.main | not) | "\($i) \(.name)")' "$scene/scene.json")
    while read -r id part; do
        popt=(); tag="o$id"; kind=object
        if [ "$part" != "-" ]; then popt=(--part "$part"); tag="o${id}_$part"; kind=part; fi
        g="$OUT/s${seed}_$tag.grounding.json"
        if ! "$BIN" grasp-gt grounding --scene "$scene" --object "$id" "${popt[@]}" --out "$g" 2>/dev/null; then
            echo "{\"seed\": $seed, \"object\": $id, \"kind\": \"$kind\", \"skipped\": \"not seen\"}" >> "$RESULTS"
            continue
        fi
        for cfg in $CONFIGS; do
            out="$OUT/s${seed}_${tag}_$cfg.grasp.json"
            rm -f "$out"
            if [ "$cfg" = analytic ]; then
                geo=(--scene-geometry "$scene/gt_geometry.json" --calib "$scene/scene.json")
                copt=()
            else
                geo=(--run "$run")
                copt=(--config "$OUT/configs/$cfg.json")
            fi
            t0=$(date +%s.%N)
            if err=$("$BIN" grasp "${geo[@]}" --grounding "$g" "${copt[@]}" --out "$out" 2>&1); then
                t1=$(date +%s.%N)
                "$BIN" grasp-gt score --scene "$scene" --object "$id" "${popt[@]}" --grasp "$out" |
                    jq -c --argjson seed "$seed" --arg cfg "$cfg" --arg kind "$kind" \
                        --argjson wall "$(echo "$t1 - $t0" | bc)" \
                        --slurpfile plan "$out" \
                        '. + {seed: $seed, config: $cfg, kind: $kind, wall_s: $wall,
                              plan_ms: $plan[0].timing_ms.plan, geometry_ms: $plan[0].timing_ms.geometry}' >> "$RESULTS"
            else
                msg=$(echo "$err" | grep '^error:' | tail -1 | sed 's/"/\\"/g')
                echo "{\"seed\": $seed, \"object\": $id, \"part\": \"$part\", \"kind\": \"$kind\", \"config\": \"$cfg\", \"ok\": false, \"failures\": [\"planner: $msg\"]}" >> "$RESULTS"
            fi
        done
    done <<< "$queries"
done

echo "== success rate by config and query kind ($RESULTS)"
jq -s -r 'map(select(.config)) | group_by(.config + " " + .kind)[] |
    "\(.[0].config)\t\(.[0].kind)\t\(map(select(.ok)) | length)/\(length)\t\((map(select(.ok)) | length) * 100 / length | floor) %\tstrict (no grasp across a box wider than 8 cm): \(map(select(.ok_strict)) | length)/\(length)"' "$RESULTS"
echo "== failure reasons"
jq -s -r 'map(select(.config and (.ok | not))) | .[] | "\(.config)\tseed \(.seed)\t\(.name // ("object " + (.object | tostring)))\t\(.failures | join("; "))"' "$RESULTS"
echo "== training"
for seed in $SEEDS; do echo "seed $seed: $(grep '^done' "$OUT/train$seed.log" 2>/dev/null || echo 'run reused')"; done
echo "== median planning time (ms) by config"
jq -s -r 'map(select(.plan_ms)) | group_by(.config)[] | "\(.[0].config)\t\(map(.plan_ms) | sort | .[length / 2 | floor])\tgeometry \(map(.geometry_ms) | sort | .[length / 2 | floor])"' "$RESULTS"
