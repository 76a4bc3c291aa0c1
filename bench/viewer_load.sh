#!/usr/bin/env bash
# The web viewer under load, timed: the run of crates/viewer/tests/viewer.rs (seed 3, two cans
# and a mug, 30 views at 96 px, oracle features from the bag-of-words test CLIP; built here with
# the CLI, once, in OUT), served by `clipgrasp serve` in its own process, then the test's load
# for SECONDS (crates/viewer/examples/load.rs: 8 clients looping a 48 px render, a 128 px
# render with the query, the query and a malformed query, beside a slow reader of a 512 px
# render at 256 B every 100 ms). Prints requests, errors, worst / median / p95 latency (all
# and per kind), the slow reader's bytes and the server's RSS at the start and the end (and
# the most, sampled once a second), then one JSON line. Exits 1 when there were errors or a
# limit was exceeded: the worst request over half the run (at least 4 s), the server's RSS
# grown by more than 200 MB, under 3 requests per client (the limits the test used to hold).
#
# usage: bench/viewer_load.sh [SECONDS]     (default 12)
# env:   OUT (default bench-out/viewer-load), SKIP_BUILD=1 (use target/release as it is),
#        LOAD_ARGS (more options for the load example, e.g. "--max-worst-s 3 --clients 4")
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-12}
out=${OUT:-bench-out/viewer-load}
if [ -z "${SKIP_BUILD:-}" ]; then
  # The README's build (one feature set: any other rebuilds the workspace); it also builds the
  # examples, load and bow_clip among them.
  # shellcheck disable=SC1091
  source .ci/ros-setup.sh 2>/dev/null
  cargo test --workspace --release --features clipgrasp/ros --no-run -q
fi
B=./target/release/clipgrasp
E=./target/release/examples
for f in "$B" "$E/load" "$E/bow_clip"; do
  [ -x "$f" ] || { echo "viewer_load: $f missing (build without SKIP_BUILD)" >&2; exit 2; }
done
mkdir -p "$out"
# The test's run; each stage runs only when its output is missing (delete a file to redo it).
[ -f "$out/scene/scene.json" ] ||
  $B synth --seed 3 --objects 3 --views 30 --size 96 --classes can,mug --spp 1 \
    --out "$out/scene" --force > "$out/synth.log" 2>&1
[ -f "$out/bow/config.json" ] || $E/bow_clip "$out/bow" 64 > /dev/null
cat > "$out/rgb.json" <<'JSON'
{"max_steps": 300, "batch_rays": 2048, "coarse_points": 32768, "coarse_steps": 100,
 "fine_points": [400000], "fine_at": [0.0], "log_every": 100}
JSON
[ -f "$out/run/rgb.safetensors" ] ||
  $B train rgb --data "$out/scene/transforms_train.json" --out "$out/run" \
    --config "$out/rgb.json" > "$out/rgb.log" 2>&1
[ -f "$out/features/index.json" ] ||
  $B encode --mode oracle --scene "$out/scene" --model "$out/bow" --stride 4 \
    --out "$out/features" > "$out/encode.log" 2>&1
[ -f "$out/run/feature.safetensors" ] ||
  $B train feature --features "$out/features" --out "$out/run" --max-steps 200 \
    > "$out/feature.log" 2>&1
# The test's query: "a <colour> mug", the scene's mug.
query=$(python3 -c "import json, sys
o = [o for o in json.load(open(sys.argv[1]))['objects'] if o['class'] == 'mug'][0]
print('a ' + o['colour'] + ' mug')" "$out/scene/scene.json")

# The server, alone in its process (its RSS is the one measured).
$B serve --run "$out/run" --port 0 > "$out/serve.out" 2> "$out/serve.log" &
pid=$!
trap 'kill "$pid" 2>/dev/null; wait "$pid" 2>/dev/null || true' EXIT
url=
for _ in $(seq 1200); do
  url=$(sed -n 's|^viewer: \(http://[^/]*\)/.*|\1|p' "$out/serve.out")
  [ -n "$url" ] && break
  kill -0 "$pid" 2>/dev/null || { echo "viewer_load: the server exited:" >&2; tail -5 "$out/serve.log" >&2; exit 1; }
  sleep 0.1
done
[ -n "$url" ] || { echo "viewer_load: no URL from the server in 120 s" >&2; exit 1; }
echo "server $url (pid $pid), query \"$query\", $secs s, $(nproc) cores" >&2
# shellcheck disable=SC2086
$E/load "$url" --query "$query" --seconds "$secs" --pid "$pid" ${LOAD_ARGS:-}
