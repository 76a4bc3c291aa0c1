#!/usr/bin/env bash
# COLMAP import against the original poses (issue 17): the 87 shared lego views written as a
# COLMAP binary model (examples/to_colmap) with 3D points, once in an arbitrary frame (scale
# 0.37, rotated, offset) and once in the Blender frame, imported with `clipgrasp import
# colmap` (normalised: centre, up -> +Z, the points' major horizontal axis -> +X, scale; the
# scene box from the points), and trained with the same step budget and seed as the Blender
# JSON; held-out PSNR on the same 9 views (bench/lego_split.py's validation set) by
# `clipgrasp eval rgb`. A second Blender run with another seed gives the noise floor.
#
# The 3D points stand in for COLMAP's sparse cloud: surface points of the Blender-JSON run
# (seed 0), back-projected from its rendered depth (`clipgrasp render`, downscale 8) of the 78
# training views where the opacity is at least 0.95, every k-th kept (at most 5000), written
# through the same similarity as the cameras.
#
# usage: bench/colmap_lego.sh [STEPS]   (default 2000)
# env:   BIN=<clipgrasp binary> (default: build ./target/release/clipgrasp), OUT (bench-out),
#        LEGO (../shared/data/lego), SEED1=0 skips the second Blender run (it does not depend
#        on the import).
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-2000}
lego=$(realpath "${LEGO:-../shared/data/lego}")
out=${OUT:-bench-out}/colmap_lego
rm -rf "$out"; mkdir -p "$out"
python3 bench/lego_split.py "$lego" "$out/blender" >/dev/null
if [ -z "${BIN:-}" ]; then cargo build --release -q -p clipgrasp; BIN=./target/release/clipgrasp; fi
row() {  # name data val seed
  local t0=$SECONDS
  "$BIN" train rgb --data "$2" --out "$out/run_$1" --downscale 2 --max-steps "$steps" --seed "$4" > "$out/run_$1.log" 2>&1
  "$BIN" eval rgb --run "$out/run_$1" --transforms "$3" --out "$out/eval_$1.json" > /dev/null
  python3 -c "import json,sys; e=json.load(open('$out/eval_$1.json')); print(f\"| $1 | {e['step']} | {e['mean_psnr']:.2f} | {e['mean_ssim']:.4f} | $((SECONDS - t0)) |\")"
}
echo "| poses | steps | held-out PSNR (dB) | SSIM | wall (s) |"
echo "|---|---|---|---|---|"
row blender_seed0 "$out/blender/transforms_train.json" "$out/blender/transforms_val.json" 0
"$BIN" render --run "$out/run_blender_seed0" --transforms "$out/blender/transforms_train.json" \
  --out "$out/depth" --downscale 8 > /dev/null 2>&1
# Rows: the model in an arbitrary frame; the same model in the Blender frame (the import should
# land in the same normalised frame); both imported without the canonical yaw
# (canonical_yaw = false: the turn about +Z the model arrives with, the box still from the
# points: Blender's own turn, or an arbitrary one).
printf '{"canonical_yaw": false}\n' > "$out/noyaw.json"
for frame in arbitrary blender; do
  flag=(); [ "$frame" = arbitrary ] && flag=(--arbitrary-frame)
  cargo run --release -q -p clipgrasp-data --example to_colmap -- \
    "$lego/transforms_train.json" "$out/sparse_$frame/0" binary "${flag[@]}" \
    --points-from-depth "$out/depth" >&2
done
for name in arbitrary blender blender_noyaw arbitrary_noyaw; do
  cfg=(); [ "${name%_noyaw}" != "$name" ] && cfg=(--config "$out/noyaw.json")
  "$BIN" import colmap --model "$out/sparse_${name%_noyaw}/0" --images "$lego/train" \
    --out "$out/imported_$name" "${cfg[@]}" >&2
  # The same held-out views, by file name, from the imported (normalised) transforms.json;
  # how the imported frame sits against Blender's (first frame's rotation); how far its
  # cameras are from the arbitrary-frame import's.
  python3 - "$out" "$name" <<'PY' >&2
import json, math, os, sys
out, name = sys.argv[1], sys.argv[2]
imp = f"{out}/imported_{name}"
val = {os.path.basename(f["file_path"]) + ".png" for f in json.load(open(f"{out}/blender/transforms_val.json"))["frames"]}
t = json.load(open(f"{imp}/transforms.json"))
for split, keep in (("train", lambda n: n not in val), ("val", lambda n: n in val)):
    d = dict(t); d["frames"] = [f for f in t["frames"] if keep(os.path.basename(f["file_path"]))]
    json.dump(d, open(f"{imp}/transforms_{split}.json", "w"), indent=1)
b = {os.path.basename(f["file_path"]) + ".png": f["transform_matrix"] for f in json.load(open(f"{out}/blender/transforms_train.json"))["frames"]}
f = t["frames"][0]; rb = b[os.path.basename(f["file_path"])]; rn = f["transform_matrix"]
q = [[sum(rn[i][k] * rb[j][k] for k in range(3)) for j in range(3)] for i in range(3)]  # nerf_from_blender
tilt = math.degrees(math.acos(max(-1.0, min(1.0, q[2][2]))))
heading = math.degrees(math.atan2(q[1][0], q[0][0]))
a = json.load(open(f"{out}/imported_arbitrary/transforms.json"))["frames"]
diff = max(abs(x - y) for fa, fb in zip(a, t["frames"]) for ra, rb2 in zip(fa["transform_matrix"], fb["transform_matrix"]) for x, y in zip(ra, rb2))
r = json.load(open(f"{imp}/import.json"))
print(f"{name}: {r['model_points']} points, box from {r['box_points']}, scene_aabb {[[round(v, 3) for v in c] for c in r['scene_aabb']]}; "
      f"Blender +Z tilted {tilt:.2f} deg, Blender +X at heading {heading:.2f} deg; cameras differ from the arbitrary-frame import's by {diff:.2e}")
PY
  row "colmap_${name}_seed0" "$out/imported_$name/transforms_train.json" "$out/imported_$name/transforms_val.json" 0
done
if [ "${SEED1:-1}" != 0 ]; then
  row blender_seed1 "$out/blender/transforms_train.json" "$out/blender/transforms_val.json" 1
fi
