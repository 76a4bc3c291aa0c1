#!/usr/bin/env python3
"""Markdown table of `clipgrasp eval grounding` reports over several seeds: localisation pooled
over all queries (3D) and (query, view) pairs (2D) of all seeds; IoUs, attribute
precision/recall and timings averaged over seeds.

usage: grounding_table.py TITLE PATTERN SEED...   (PATTERN: report path with {} for the seed)
"""
import json, sys
title, pattern, seeds = sys.argv[1], sys.argv[2], sys.argv[3:]
reps = [json.load(open(pattern.replace("{}", s))) for s in seeds]
def mean(vals):
    vals = [v for v in vals if v is not None]
    return sum(vals) / len(vals) if vals else None
f = lambda v, pct=True: "-" if v is None else (f"{100*v:.0f}%" if pct else f"{v:.2f}")
scores = sorted({str(r["params"].get("score", "-")) for r in reps})
print(f"{title} ({reps[0]['model']}, score {', '.join(scores)}), seeds {' '.join(seeds)}, {sum(r['queries'] for r in reps)} queries, {sum(r['test_views'] for r in reps)} test views\n")
print("| opacity | 3D class | 3D colour+class | 3D attribute | 3D part | 3D part (within) | 2D loc | mIoU | boundary IoU | attr. P | attr. R | ground ms (mean/max) | heatmap ms |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for i, m in enumerate(reps[0]["modes"]):
    ms = [r["modes"][i] for r in reps]
    g = lambda k, sub=None: mean([(x[k][sub] if sub else x[k]) for x in ms])
    qs = [q for x in ms for q in x["queries"]]
    def loc3(kind):
        sel = [q["hit_3d"] for q in qs if q["kind"] == kind]
        return sum(sel) / len(sel) if sel else None
    v2 = sum(q["views_2d"] for q in qs)
    loc2 = sum(q["hits_2d"] for q in qs) / v2 if v2 else None
    print(f"| {m['opacity']} | {f(loc3('class'))} | {f(loc3('colour_class'))} | {f(loc3('attribute'))} | {f(loc3('part'))} | {f(loc3('part_within'))} | {f(loc2)} | {f(g('miou'),0)} | {f(g('boundary_iou'),0)} | {f(g('attribute_precision'),0)} | {f(g('attribute_recall'),0)} | {g('ground_ms_mean'):.1f}/{max(x['ground_ms_max'] for x in ms):.1f} | {g('heatmap_ms_mean'):.0f} |")
