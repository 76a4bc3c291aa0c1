#!/usr/bin/env bash
# Training speed of the radiance field's last stage: continues a finished run (a copy of it,
# the run itself is left alone) for SECONDS more seconds of training and prints the steps/s
# of that continuation, read from its train_log.jsonl. Used on a 30-minute lego run
# (bench/rgb_lego.sh 1800) to time the 8M-point stage; run it alone on an idle machine and
# repeat: one run varies by several per cent.
#
# usage: bench/rgb_speed.sh RUN [SECONDS] [CLIPGRASP_BINARY]   (default 45 s, target/release)
set -euo pipefail
run=${1:?usage: bench/rgb_speed.sh RUN [SECONDS] [BINARY]}
secs=${2:-45}
bin=${3:-"$(dirname "$0")/../target/release/clipgrasp"}
[ -f "$run/rgb_config.json" ] || { echo "$run: not a radiance-field run"; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cp -r "$run" "$tmp/run"
start=$(python3 -c "import json; print(json.load(open('$tmp/run/rgb_config.json'))['rgb']['max_seconds'] or 0)")
until=$(python3 -c "print(float('$start') + $secs)")
"$bin" train rgb --out "$tmp/run" --resume --max-seconds "$until" > "$tmp/log" 2>&1 || { tail -3 "$tmp/log"; exit 1; }
python3 - "$tmp/run/train_log.jsonl" "$start" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
rows = [r for r in rows if r["train_seconds"] > float(sys.argv[2]) + 0.5]
a, b = rows[0], rows[-1]
print(f"{(b['step'] - a['step']) / (b['train_seconds'] - a['train_seconds']):.2f} steps/s "
      f"(stage {b['stage']}, grid {b['grid']}, steps {a['step']}-{b['step']})")
PY
