#!/usr/bin/env bash
# COLMAP import against the original poses (issue 17): the 87 shared lego views written as a
# COLMAP binary model in an arbitrary frame (scale 0.37, rotated, offset; examples/to_colmap),
# imported with `clipgrasp import colmap` (normalised back), and trained with the same step
# budget and seed as the Blender JSON; held-out PSNR on the same 9 views (bench/lego_split.py's
# validation set) by `clipgrasp eval rgb`. A second Blender run with another seed gives the
# noise floor.
#
# usage: bench/colmap_lego.sh [STEPS]   (default 2000)
# env:   BIN=<clipgrasp binary> (default: build ./target/release/clipgrasp), OUT (bench-out),
#        LEGO (../shared/data/lego)
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-2000}
lego=$(realpath "${LEGO:-../shared/data/lego}")
out=${OUT:-bench-out}/colmap_lego
rm -rf "$out"; mkdir -p "$out"
python3 bench/lego_split.py "$lego" "$out/blender" >/dev/null
if [ -z "${BIN:-}" ]; then cargo build --release -q -p clipgrasp; BIN=./target/release/clipgrasp; fi
cargo run --release -q -p clipgrasp-data --example to_colmap -- \
  "$lego/transforms_train.json" "$out/sparse/0" binary --arbitrary-frame
"$BIN" import colmap --model "$out/sparse/0" --images "$lego/train" --out "$out/imported"
# The same held-out views, by file name, from the imported (normalised) transforms.json.
python3 - "$out" <<'PY'
import json, os, sys
out = sys.argv[1]
val = {os.path.basename(f["file_path"]) + ".png" for f in json.load(open(f"{out}/blender/transforms_val.json"))["frames"]}
t = json.load(open(f"{out}/imported/transforms.json"))
for name, keep in (("train", lambda n: n not in val), ("val", lambda n: n in val)):
    d = dict(t); d["frames"] = [f for f in t["frames"] if keep(os.path.basename(f["file_path"]))]
    json.dump(d, open(f"{out}/imported/transforms_{name}.json", "w"), indent=1)
    print(name, len(d["frames"]))
PY
row() {  # name data val seed
  "$BIN" train rgb --data "$2" --out "$out/run_$1" --downscale 2 --max-steps "$steps" --seed "$4" > "$out/run_$1.log" 2>&1
  "$BIN" eval rgb --run "$out/run_$1" --transforms "$3" --out "$out/eval_$1.json" > /dev/null
  python3 -c "import json,sys; e=json.load(open('$out/eval_$1.json')); print(f\"| $1 | {e['step']} | {e['mean_psnr']:.2f} | {e['mean_ssim']:.4f} |\")"
}
echo "| poses | steps | held-out PSNR (dB) | SSIM |"
echo "|---|---|---|---|"
row blender_seed0 "$out/blender/transforms_train.json" "$out/blender/transforms_val.json" 0
row colmap_seed0 "$out/imported/transforms_train.json" "$out/imported/transforms_val.json" 0
row blender_seed1 "$out/blender/transforms_train.json" "$out/blender/transforms_val.json" 1
