#!/usr/bin/env python3
"""Times transformers' Qwen2.5-VL on the shapes of `crates/model`'s benchmarks (random weights, f32,
CPU, torch's default SDPA attention), for the "no slower than PyTorch" ratio (SPEC §10).

    python3 tools/qwen/bench_transformers.py prefix bridge-4b 3 224 20 3
    python3 tools/qwen/bench_transformers.py train-step tiny 8 112 20 10

Arguments as `cargo run -p bridgevla-model --example qwen_bench -- ...`; prints one JSON line.
Run it after the Rust benchmark, not beside it (two 15 GB models do not fit). Pinned as the
fixtures: transformers 4.57.6, torch 2.15.0.
"""

import json
import statistics
import sys
import time

import torch
from transformers import Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration
from transformers.modeling_utils import no_init_weights


def preset(name):
    """The same sizes as `Qwen25VlConfig::{tiny, sim_s, qwen2_5_vl_3b}` in Rust."""
    if name in ("bridge-4b", "qwen2.5-vl-3b"):
        vision = dict(depth=32, hidden_size=1280, intermediate_size=3420, num_heads=16, out_hidden_size=2048,
                      fullatt_block_indexes=[7, 15, 23, 31])
        text = dict(hidden_size=2048, intermediate_size=11008, num_hidden_layers=36, num_attention_heads=16,
                    num_key_value_heads=2, mrope=[16, 24, 24], vocab_size=151936)
        ids = dict(image_token_id=151655, video_token_id=151656, vision_start_token_id=151652,
                   vision_end_token_id=151653)
    else:
        vd, vw, ld, lw, vocab = (2, 32, 2, 64, 320) if name == "tiny" else (4, 128, 4, 256, 1024)
        heads = max(lw // 32, 2)
        half = lw // heads // 2
        t = half // 4
        h = (half - t) // 2
        vision = dict(depth=vd, hidden_size=vw, intermediate_size=2 * vw, num_heads=max(vw // 16, 2),
                      out_hidden_size=lw, fullatt_block_indexes=[vd - 1])
        text = dict(hidden_size=lw, intermediate_size=3 * lw, num_hidden_layers=ld, num_attention_heads=heads,
                    num_key_value_heads=max(heads // 2, 1), mrope=[t, h, half - t - h], vocab_size=vocab)
        ids = dict(image_token_id=vocab - 2, video_token_id=vocab - 1, vision_start_token_id=vocab - 4,
                   vision_end_token_id=vocab - 3)
    mrope = text.pop("mrope")
    vision.update(patch_size=14, spatial_merge_size=2, temporal_patch_size=2, window_size=112, in_chans=3,
                  hidden_act="silu")
    cfg = dict(model_type="qwen2_5_vl", hidden_act="silu", rms_norm_eps=1e-6, rope_theta=1e6,
               tie_word_embeddings=True, rope_scaling={"type": "mrope", "mrope_section": mrope},
               vision_config=vision, **text, **ids)
    return Qwen2_5_VLConfig(**cfg)


def synthetic_prompt(cfg, views, per_image, prompt_tokens):
    ids = [1, 2, 3]
    for _ in range(views):
        ids += [cfg.vision_start_token_id] + [cfg.image_token_id] * per_image + [cfg.vision_end_token_id]
    ids += [10 + i % 100 for i in range(prompt_tokens)]
    ids += [4, 5, 1, 6, 5]
    return torch.tensor([ids])


def build(cfg):
    with no_init_weights():
        model = Qwen2_5_VLForConditionalGeneration(cfg)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name or "ln_q" in name:
                p.fill_(1.0)
            else:
                p.normal_(0.0, 0.02)
    return model


def main():
    mode, name = sys.argv[1], sys.argv[2]
    n, size, prompt, iters = (int(x) for x in sys.argv[3:7])
    cfg = preset(name)
    cfg._attn_implementation = "sdpa"
    model = build(cfg)
    grid_side = size // 14
    per_image = grid_side * grid_side // 4
    times = []
    if mode == "prefix":
        model.eval()
        px = torch.randn(n * grid_side * grid_side, 3 * 2 * 14 * 14)
        grid = torch.tensor([[1, grid_side, grid_side]] * n)
        ids = synthetic_prompt(cfg, n, per_image, prompt)
        with torch.inference_mode():
            for i in range(iters + 1):
                t = time.perf_counter()
                # The base model: vision tower + LLM filling the cache, no LM head (as in Rust).
                model.model(input_ids=ids, pixel_values=px, image_grid_thw=grid, use_cache=True)
                if i > 0:
                    times.append((time.perf_counter() - t) * 1e3)
        print(json.dumps({"prefix_ms": statistics.median(times), "iters": iters, "tokens": ids.shape[1],
                          "threads": torch.get_num_threads()}))
    else:
        model.train()
        px = torch.randn(n * grid_side * grid_side, 3 * 2 * 14 * 14)
        grid = torch.tensor([[1, grid_side, grid_side]] * n)
        ids = synthetic_prompt(cfg, 1, per_image, prompt).repeat(n, 1)
        for i in range(iters + 1):
            t = time.perf_counter()
            out = model(input_ids=ids, pixel_values=px, image_grid_thw=grid, labels=ids)
            out.loss.backward()
            model.zero_grad(set_to_none=True)
            if i > 0:
                times.append((time.perf_counter() - t) * 1e3)
        step = statistics.median(times)
        print(json.dumps({"step_ms": step, "samples_per_s": n / (step / 1e3), "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
