"""PyTorch reference for the encoder's image-tower throughput (`examples/bench.rs forward`).

Same shapes as `ClipConfig::vit_b32()` / `vit_b16()` (224x224, width 768, 12 layers, 12 heads,
MLP 3072, quick_gelu, projection 512), random weights, f32, batches of 32, inference mode.

    python bench/torch_clip_tower.py <b32|b16> N [threads]

Prints one JSON line like the Rust bench (`rate_cpu`: images per CPU second times threads). Needs `pip install torch transformers`.
"""
import json
import sys
import time

import torch
from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

arch = sys.argv[1] if len(sys.argv) > 1 else "b32"
n = int(sys.argv[2]) if len(sys.argv) > 2 else 64
threads = int(sys.argv[3]) if len(sys.argv) > 3 else 2
torch.set_num_threads(threads)
torch.manual_seed(0)
cfg = CLIPVisionConfig(
    hidden_size=768,
    intermediate_size=3072,
    num_hidden_layers=12,
    num_attention_heads=12,
    image_size=224,
    patch_size=32 if arch == "b32" else 16,
    projection_dim=512,
    hidden_act="quick_gelu",
)
model = CLIPVisionModelWithProjection(cfg).eval()
batch = 32
x = torch.randn(batch, 3, 224, 224)
with torch.inference_mode():
    model(pixel_values=x)  # warm-up
    done, t, cpu = 0, time.perf_counter(), time.process_time()
    while done < n:
        model(pixel_values=x).image_embeds.sum().item()
        done += batch
    secs = time.perf_counter() - t
    cpu = time.process_time() - cpu
print(json.dumps({"arch": arch, "what": "torch_forward", "images": done,
                  "images_per_second": done / secs, "threads": threads,
                  "rate_cpu": done * threads / cpu,
                  "torch": torch.__version__,
                  "attn": getattr(model.config, "_attn_implementation", None)}))
