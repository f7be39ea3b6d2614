"""A randomly initialised, full-size DINOv2 checkpoint for timing `reset-il encoder bench`
(no weights can be downloaded on the build machines; random weights run at the same speed),
and PyTorch's own time for the same model as a reference.

Usage: /tmp/lrenv/bin/python make_random_dinov2.py OUT_DIR [hidden layers heads registers]
   e.g. make_random_dinov2.py /tmp/dinov2-vitb14-reg-random 768 12 12 4
then:  reset-il encoder bench --dinov2 /tmp/dinov2-vitb14-reg-random --json
"""

import sys
import time

import torch
from transformers import (
    Dinov2Config,
    Dinov2Model,
    Dinov2WithRegistersConfig,
    Dinov2WithRegistersModel,
)

out = sys.argv[1]
hidden, layers, heads, registers = (int(v) for v in (sys.argv[2:] or ["768", "12", "12", "4"]))
torch.manual_seed(0)
common = dict(
    hidden_size=hidden,
    num_hidden_layers=layers,
    num_attention_heads=heads,
    image_size=518,
    patch_size=14,
    use_swiglu_ffn=hidden == 1536,
)
if registers:
    model = Dinov2WithRegistersModel(Dinov2WithRegistersConfig(num_register_tokens=registers, **common))
else:
    model = Dinov2Model(Dinov2Config(**common))
model.eval().save_pretrained(out)
torch.set_num_threads(2)
x = torch.rand(8, 3, 224, 224)
with torch.no_grad():
    model(pixel_values=x[:1])
    for b in (1, 8):
        times = []
        for _ in range(3):
            t = time.time()
            model(pixel_values=x[:b])
            times.append((time.time() - t) * 1000 / b)
        print(f"torch batch {b}: {sorted(times)[1]:.1f} ms/frame")
