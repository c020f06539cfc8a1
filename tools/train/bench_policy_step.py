#!/usr/bin/env python3
"""The PyTorch side of `bridgevla bench train-step`: one optimizer step of the whole policy written in
PyTorch + transformers, on the same shapes as `crates/train/src/bench.rs` (SPEC §10, issue 19).

    python3 tools/train/bench_policy_step.py --preset sim-s --batch 8 --kv-repeat 4 --iters 10

What one step is, as in Rust (`trainer::micro_step` + `AdamW::step_clipped`):
- the prefix: transformers' Qwen2.5-VL (vision tower over every sample's 3 views at once, then the LLM
  over `<|im_start|>user\\n` + 3 × (vision start, 16 image pads, vision end) + a 25-byte instruction +
  `<|im_end|>\\n<|im_start|>assistant\\n`, one byte a token as the small presets' tokenizer), its per-layer
  K/V kept (with gradients) for the suffix;
- the suffix: `kv_repeat` flow-matching draws per sample, the prefix K/V repeated to them; the action
  tokens (`wrist3d → eef6d → gripper`, k each: an input projection, pi0's time MLP on sin-cos τ, a
  component embedding), the action expert (the LLM's layers, heads, KV heads and head dim at its own
  width: RMSNorm, q/k/v with bias, o without, RoPE at positions P + i, attention over
  `[prefix K/V ; suffix K/V]` under the block-causal mask, SwiGLU), output projections, the masked MSE
  against `noise − actions`;
- backward, the gradient norm clipped to 1, AdamW (β = 0.9/0.95, ε = 1e-8).
Random weights, f32, torch's default SDPA attention, this machine's threads (torch's default: every
core, as the Rust side's default). Prints one JSON line.

Pinned as the other reference scripts: transformers 4.57.6, torch 2.15.0.
"""

import argparse
import json
import math
import statistics
import time

import os
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F
from transformers import Qwen2_5_VLModel
from transformers.modeling_utils import no_init_weights

# The VLM sizes are tools/qwen/bench_transformers.py's (the same as `Qwen25VlConfig`'s presets in Rust).
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "qwen"))
from bench_transformers import preset as qwen_preset  # noqa: E402

# Policy presets of `PolicyConfig::preset`: horizon, image size, expert width, expert MLP.
POLICY = {"tiny": (4, 56, 32, 64), "sim-s": (16, 112, 128, 384)}
COMPONENT_DIMS = (6, 12, 2)  # wrist3d, eef6d, gripper
INSTRUCTION = "put the cup into the bowl"


class RmsNorm(nn.Module):
    def __init__(self, width, eps):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(width))
        self.eps = eps

    def forward(self, x):
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


def rotate_half(x):
    a, b = x.chunk(2, dim=-1)
    return torch.cat((-b, a), dim=-1)


class ExpertLayer(nn.Module):
    def __init__(self, width, mlp, heads, kv_heads, head_dim, eps):
        super().__init__()
        self.heads, self.kv_heads, self.head_dim = heads, kv_heads, head_dim
        self.input_layernorm = RmsNorm(width, eps)
        self.q_proj = nn.Linear(width, heads * head_dim)
        self.k_proj = nn.Linear(width, kv_heads * head_dim)
        self.v_proj = nn.Linear(width, kv_heads * head_dim)
        self.o_proj = nn.Linear(heads * head_dim, width, bias=False)
        self.post_attention_layernorm = RmsNorm(width, eps)
        self.gate_proj = nn.Linear(width, mlp, bias=False)
        self.up_proj = nn.Linear(width, mlp, bias=False)
        self.down_proj = nn.Linear(mlp, width, bias=False)

    def forward(self, x, prefix_k, prefix_v, cos, sin, mask):
        b, n, _ = x.shape
        xn = self.input_layernorm(x)
        q = self.q_proj(xn).view(b, n, self.heads, self.head_dim).transpose(1, 2)
        k = self.k_proj(xn).view(b, n, self.kv_heads, self.head_dim).transpose(1, 2)
        v = self.v_proj(xn).view(b, n, self.kv_heads, self.head_dim).transpose(1, 2)
        q = q * cos + rotate_half(q) * sin
        k = k * cos + rotate_half(k) * sin
        k = torch.cat((prefix_k, k), dim=2)
        v = torch.cat((prefix_v, v), dim=2)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, enable_gqa=True)
        x = x + self.o_proj(o.transpose(1, 2).reshape(b, n, -1))
        h = self.post_attention_layernorm(x)
        return x + self.down_proj(F.silu(self.gate_proj(h)) * self.up_proj(h))


class Suffix(nn.Module):
    def __init__(self, text_cfg, horizon, width, mlp):
        super().__init__()
        heads, kv_heads = text_cfg.num_attention_heads, text_cfg.num_key_value_heads
        head_dim = text_cfg.hidden_size // heads
        self.horizon, self.width, self.head_dim = horizon, width, head_dim
        self.theta = text_cfg.rope_theta
        self.in_proj = nn.ModuleList(nn.Linear(d, width) for d in COMPONENT_DIMS)
        self.out_proj = nn.ModuleList(nn.Linear(width, d) for d in COMPONENT_DIMS)
        self.time_in = nn.Linear(2 * width, width)
        self.time_out = nn.Linear(width, width)
        self.component_emb = nn.Parameter(torch.randn(3, width) * 0.02)
        self.layers = nn.ModuleList(
            ExpertLayer(width, mlp, heads, kv_heads, head_dim, text_cfg.rms_norm_eps)
            for _ in range(text_cfg.num_hidden_layers))
        self.norm = RmsNorm(width, text_cfg.rms_norm_eps)

    def sincos(self, tau):
        half = self.width // 2
        frac = torch.arange(half, dtype=torch.float32) / max(half - 1, 1)
        period = 4e-3 * (4.0 / 4e-3) ** frac
        x = tau[:, None] * (2 * math.pi / period)[None]
        return torch.cat((x.sin(), x.cos()), dim=-1)

    def rope(self, start, n_blocks):
        # Token i of every block at start + i on all M-RoPE axes: plain RoPE at those positions.
        pos = (start + torch.arange(self.horizon, dtype=torch.float32)).repeat(n_blocks)
        inv = 1.0 / self.theta ** (torch.arange(0, self.head_dim, 2, dtype=torch.float32) / self.head_dim)
        ang = pos[:, None] * inv[None]
        ang = torch.cat((ang, ang), dim=-1)
        return ang.cos()[None, None], ang.sin()[None, None]

    def forward(self, x_t, tau, kv, next_position, mask):
        b, k = tau.shape[0], self.horizon
        t = self.sincos(tau)[:, None].expand(b, k, self.width)
        blocks = []
        for i, x in enumerate(x_t):
            h = self.time_out(F.silu(self.time_in(torch.cat((self.in_proj[i](x), t), dim=-1))))
            blocks.append(h + self.component_emb[i])
        h = torch.cat(blocks, dim=1)
        cos, sin = self.rope(next_position, 3)
        for layer, (pk, pv) in zip(self.layers, kv):
            h = layer(h, pk, pv, cos, sin, mask)
        h = self.norm(h)
        return [self.out_proj[i](h[:, i * k:(i + 1) * k]) for i in range(3)]


def block_causal_mask(b, p, k):
    n = 3 * k
    blk = torch.arange(n) // k
    suffix = blk[None, :] <= blk[:, None]
    allowed = torch.cat((torch.ones(n, p, dtype=torch.bool), suffix), dim=1)
    mask = torch.zeros(n, p + n).masked_fill(~allowed, float("-inf"))
    return mask[None, None].expand(b, 1, n, p + n)


def prompt_ids(cfg, views, per_image):
    # The small tokenizer's specials: <|im_end|> five below the top of the vocabulary, <|im_start|> under it.
    im_start, im_end = cfg.vocab_size - 6, cfg.vocab_size - 5
    ids = [im_start] + list(b"user\n")
    for _ in range(views):
        ids += [cfg.vision_start_token_id] + [cfg.image_token_id] * per_image + [cfg.vision_end_token_id]
    ids += list(INSTRUCTION.encode()) + [im_end] + list(b"\n") + [im_start] + list(b"assistant\n")
    return ids


def layer_kv(cache, i):
    if hasattr(cache, "layers"):
        return cache.layers[i].keys, cache.layers[i].values
    return cache.key_cache[i], cache.value_cache[i]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="sim-s", choices=sorted(POLICY))
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--kv-repeat", type=int, default=4)
    ap.add_argument("--iters", type=int, default=10)
    args = ap.parse_args()
    torch.manual_seed(0)
    horizon, size, width, mlp = POLICY[args.preset]
    cfg = qwen_preset(args.preset)
    cfg._attn_implementation = "sdpa"
    with no_init_weights():
        vlm = Qwen2_5_VLModel(cfg)
    with torch.no_grad():
        for name, p in vlm.named_parameters():
            p.fill_(1.0) if ("norm" in name or "ln_q" in name) else p.normal_(0.0, 0.02)
    suffix = Suffix(cfg.text_config, horizon, width, mlp)
    vlm.train()
    suffix.train()
    params = list(vlm.parameters()) + list(suffix.parameters())
    opt = torch.optim.AdamW(params, lr=1e-4, betas=(0.9, 0.95), eps=1e-8, weight_decay=1e-10)

    b, r, views = args.batch, args.kv_repeat, 3
    side = size // 14
    per_image = side * side // 4
    px = torch.randn(b * views * side * side, 3 * 2 * 14 * 14)
    grid = torch.tensor([[1, side, side]] * (b * views))
    ids = torch.tensor([prompt_ids(cfg, views, per_image)] * b)
    p = ids.shape[1]
    n = b * r
    actions = [torch.randn(n, horizon, d) * 0.5 for d in COMPONENT_DIMS]
    noise = [torch.randn(n, horizon, d) for d in COMPONENT_DIMS]
    tau = torch.rand(n)
    mask = block_causal_mask(n, p, horizon)
    idx = torch.arange(b).repeat_interleave(r)

    times = []
    for it in range(args.iters + 1):
        t0 = time.perf_counter()
        out = vlm(input_ids=ids, pixel_values=px, image_grid_thw=grid, use_cache=True)
        # The suffix continues one past the prefix's largest M-RoPE position.
        next_position = int(out.rope_deltas[0]) + p if getattr(out, "rope_deltas", None) is not None else p
        kv = [tuple(t.index_select(0, idx) for t in layer_kv(out.past_key_values, i))
              for i in range(cfg.text_config.num_hidden_layers)]
        t = tau[:, None, None]
        x_t = [t * e + (1 - t) * a for a, e in zip(actions, noise)]
        v = suffix(x_t, tau, kv, next_position, mask)
        err = sum(((vi - (e - a)) ** 2).sum((1, 2)) for vi, e, a in zip(v, noise, actions))
        per_draw = err / (horizon * sum(COMPONENT_DIMS))
        loss = per_draw.view(b, r).mean(1).sum() / b
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        opt.zero_grad(set_to_none=True)
        if it > 0:
            times.append((time.perf_counter() - t0) * 1e3)
    step = statistics.median(times)
    print(json.dumps({"step_ms": step, "samples_per_s": b / (step / 1e3), "batch": b, "kv_repeat": r,
                      "prefix_tokens": p, "iters": args.iters, "threads": torch.get_num_threads(),
                      "torch": torch.__version__}))


if __name__ == "__main__":
    main()
