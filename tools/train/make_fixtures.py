#!/usr/bin/env python3
"""PyTorch's AdamW trajectory on a fixed problem, for crates/train/tests/optim.rs.

Run by hand: pip install torch && python3 tools/train/make_fixtures.py
Writes crates/train/tests/fixtures/adamw.json: initial parameters, per-step gradients, learning rates, and
the parameters after every step, with and without global-norm clipping (torch.nn.utils.clip_grad_norm_).
"""
import json
import pathlib

import torch

OUT = pathlib.Path(__file__).resolve().parents[2] / "crates/train/tests/fixtures/adamw.json"
torch.manual_seed(0)
shapes = {"a.weight": (3, 4), "b.bias": (5,)}
init = {k: torch.randn(*s, dtype=torch.float64) for k, s in shapes.items()}
steps = 5
grads = [{k: torch.randn(*s, dtype=torch.float64) * (3.0 if i == 2 else 0.5) for k, s in shapes.items()}
         for i in range(steps)]
lrs = [1e-2, 2e-2, 3e-2, 2e-2, 1e-2]


def run(clip):
    params = {k: torch.nn.Parameter(v.clone()) for k, v in init.items()}
    names = sorted(params)
    opt = torch.optim.AdamW([params[n] for n in names], lr=lrs[0], betas=(0.9, 0.95), eps=1e-8, weight_decay=0.01)
    out = []
    for i in range(steps):
        for n in names:
            params[n].grad = grads[i][n].clone()
        if clip is not None:
            torch.nn.utils.clip_grad_norm_([params[n] for n in names], clip)
        for g in opt.param_groups:
            g["lr"] = lrs[i]
        opt.step()
        out.append({n: params[n].detach().reshape(-1).tolist() for n in names})
    return out


OUT.parent.mkdir(parents=True, exist_ok=True)
OUT.write_text(json.dumps({
    "generator": f"tools/train/make_fixtures.py (torch {torch.__version__})",
    "shapes": {k: list(s) for k, s in shapes.items()},
    "init": {k: v.reshape(-1).tolist() for k, v in init.items()},
    "grads": [{k: v.reshape(-1).tolist() for k, v in g.items()} for g in grads],
    "lrs": lrs, "weight_decay": 0.01, "clip": 1.0,
    "plain": run(None), "clipped": run(1.0),
}))
print(f"wrote {OUT}")
