#!/usr/bin/env python3
"""Split ../shared/data/lego/transforms_train.json (87 views) into our own train/validation
sets: every 10th frame (sorted by file name order in the JSON) is held out. Writes
transforms_train.json and transforms_val.json with absolute image paths into OUT.

usage: python3 bench/lego_split.py [LEGO_DIR] [OUT]
"""
import json, os, sys

src = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "../../shared/data/lego"))
out = os.path.abspath(sys.argv[2] if len(sys.argv) > 2 else "/tmp/lego_split")
os.makedirs(out, exist_ok=True)
meta = json.load(open(os.path.join(src, "transforms_train.json")))
frames = meta["frames"]
for f in frames:
    f["file_path"] = os.path.normpath(os.path.join(src, f["file_path"]))
train = [f for i, f in enumerate(frames) if i % 10 != 5]
val = [f for i, f in enumerate(frames) if i % 10 == 5]
for name, fr in (("transforms_train.json", train), ("transforms_val.json", val)):
    json.dump({"camera_angle_x": meta["camera_angle_x"], "frames": fr}, open(os.path.join(out, name), "w"), indent=1)
print(f"{len(train)} train / {len(val)} validation views in {out}")
