#!/usr/bin/env python3
"""Builds tiny random Qwen2.5-VL checkpoints in the Hugging Face hub layout and records what
transformers computes on them, for the parity tests of `crates/model`.

Run by hand (not in CI):

    pip install torch==2.15.0 transformers==4.57.6 safetensors tokenizers pillow numpy
    python3 tools/qwen/make_fixtures.py            # writes crates/model/tests/fixtures/qwen/

Pinned: transformers 4.57.6, torch 2.15.0 (the versions the committed fixtures were made with).

Two checkpoints, chosen to cover both layouts the Rust loader must read:

* `tiny_flat`   – the hub's flat `config.json` (text fields at the top level, like
                  Qwen/Qwen2.5-VL-3B-Instruct), weight names `model.layers.*` / `visual.*`, one
                  f32 `model.safetensors`, tied LM head, the real 14 px patch / 112 px window
                  geometry, a chat template inside `tokenizer_config.json`, and an image whose
                  merged grid (3 x 5) does not divide into whole 4 x 4 windows.
* `tiny_nested` – the nested `text_config` layout newer transformers write, weight names
                  `model.language_model.*` / `model.visual.*`, bf16 weights in three shards with
                  `model.safetensors.index.json`, an untied LM head, 8 px patches / 64 px windows,
                  two images, and the template in `chat_template.json`.

For each: `reference.safetensors` holds the processor's `pixel_values`, `image_grid_thw`,
`input_ids`, the vision tower's output, the LLM logits over the whole prompt (eager attention,
f32), and the greedy continuation. A third file, `resize/`, records the image processor alone on
images that need resizing (bicubic up and down), for the ±1-intensity resize test.
"""

import json
import math
import os
import shutil
import sys

import numpy as np
import torch
import transformers
from PIL import Image
from safetensors.torch import load_file, save_file
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import (
    PreTrainedTokenizerFast,
    Qwen2_5_VLConfig,
    Qwen2_5_VLForConditionalGeneration,
    Qwen2VLImageProcessor,
)

TRANSFORMERS_VERSION = "4.57.6"
OUT = os.path.join(os.path.dirname(__file__), "..", "..", "crates", "model", "tests", "fixtures", "qwen")

SPECIALS = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|vision_pad|>",
    "<|image_pad|>",
    "<|video_pad|>",
]

# Modelled on Qwen2.5-VL-3B-Instruct's template (images, videos, optional vision ids, default system).
CHAT_TEMPLATE = (
    "{% set image_count = namespace(value=0) %}{% set video_count = namespace(value=0) %}"
    "{% for message in messages %}{% if loop.first and message['role'] != 'system' %}"
    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
    "<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}<|im_end|>\n"
    "{% else %}{% for content in message['content'] %}"
    "{% if content['type'] == 'image' or 'image' in content or 'image_url' in content %}"
    "{% set image_count.value = image_count.value + 1 %}"
    "{% if add_vision_id %}Picture {{ image_count.value }}: {% endif %}"
    "<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif content['type'] == 'video' or 'video' in content %}"
    "{% set video_count.value = video_count.value + 1 %}"
    "{% if add_vision_id %}Video {{ video_count.value }}: {% endif %}"
    "<|vision_start|><|video_pad|><|vision_end|>"
    "{% elif 'text' in content %}{{ content['text'] }}{% endif %}{% endfor %}<|im_end|>\n"
    "{% endif %}{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

CORPUS = [
    "You are a helpful assistant.",
    "Describe this image. What is in the picture? Pick up the red cup and put it into the box.",
    "system user assistant the a an of to in on with robot arm hand gripper left right",
]


def build_tokenizer():
    """A byte-level BPE (like Qwen's) with a few merges and Qwen's special tokens at the end."""
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=300,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
        special_tokens=[],
    )
    tok.train_from_iterator(CORPUS * 20, trainer=trainer)
    tok.add_special_tokens(SPECIALS)
    return tok


def special_ids(tok):
    return {s: tok.token_to_id(s) for s in SPECIALS}


def tokenizer_config(ids, with_template):
    cfg = {
        "added_tokens_decoder": {
            str(ids[s]): {
                "content": s,
                "lstrip": False,
                "normalized": False,
                "rstrip": False,
                "single_word": False,
                "special": True,
            }
            for s in SPECIALS
        },
        "bos_token": None,
        "eos_token": "<|im_end|>",
        "pad_token": "<|endoftext|>",
        "model_max_length": 4096,
        "tokenizer_class": "Qwen2Tokenizer",
        "errors": "replace",
        "split_special_tokens": False,
        "clean_up_tokenization_spaces": False,
    }
    if with_template:
        cfg["chat_template"] = CHAT_TEMPLATE
    return cfg


def make_image(h, w, seed):
    """A smooth colour field plus mild noise: realistic enough and small as a PNG."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 127 + 100 * np.sin(xx / 9.0 + seed)
    g = 127 + 100 * np.cos(yy / 7.0 - seed)
    b = 127 + 80 * np.sin((xx + yy) / 13.0)
    img = np.stack([r, g, b], axis=-1) + rng.normal(0, 6, (h, w, 3))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def flat_config(ids, vocab):
    """The hub's flat layout (what Qwen/Qwen2.5-VL-3B-Instruct ships), with tiny sizes."""
    return {
        "architectures": ["Qwen2_5_VLForConditionalGeneration"],
        "attention_dropout": 0.0,
        "bos_token_id": ids["<|endoftext|>"],
        "eos_token_id": ids["<|im_end|>"],
        "vision_start_token_id": ids["<|vision_start|>"],
        "vision_end_token_id": ids["<|vision_end|>"],
        "vision_token_id": ids["<|vision_pad|>"],
        "image_token_id": ids["<|image_pad|>"],
        "video_token_id": ids["<|video_pad|>"],
        "hidden_act": "silu",
        "hidden_size": 64,
        "initializer_range": 0.02,
        "intermediate_size": 96,
        "max_position_embeddings": 4096,
        "max_window_layers": 2,
        "model_type": "qwen2_5_vl",
        "num_attention_heads": 4,
        "num_hidden_layers": 2,
        "num_key_value_heads": 2,
        "rms_norm_eps": 1e-06,
        "rope_theta": 1000000.0,
        "sliding_window": 4096,
        "tie_word_embeddings": True,
        "torch_dtype": "float32",
        "use_cache": True,
        "use_sliding_window": False,
        "vision_config": {
            "depth": 2,
            "hidden_act": "silu",
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_heads": 2,
            "in_chans": 3,
            "out_hidden_size": 64,
            "patch_size": 14,
            "spatial_merge_size": 2,
            "spatial_patch_size": 14,
            "window_size": 112,
            "fullatt_block_indexes": [1],
            "tokens_per_second": 2,
            "temporal_patch_size": 2,
        },
        "rope_scaling": {"type": "mrope", "mrope_section": [2, 3, 3]},
        "vocab_size": vocab,
    }


def nested_config(ids, vocab):
    """The nested `text_config` layout newer transformers write; untied head, 8 px patches."""
    text = {
        "model_type": "qwen2_5_vl_text",
        "hidden_act": "silu",
        "hidden_size": 64,
        "intermediate_size": 80,
        "max_position_embeddings": 4096,
        "num_attention_heads": 4,
        "num_hidden_layers": 3,
        "num_key_value_heads": 1,
        "rms_norm_eps": 1e-05,
        "rope_theta": 10000.0,
        "rope_scaling": {"type": "mrope", "rope_type": "default", "mrope_section": [4, 2, 2]},
        "tie_word_embeddings": False,
        "vocab_size": vocab,
        "use_sliding_window": False,
        "bos_token_id": ids["<|endoftext|>"],
        "eos_token_id": ids["<|im_end|>"],
    }
    return {
        "architectures": ["Qwen2_5_VLForConditionalGeneration"],
        "model_type": "qwen2_5_vl",
        "image_token_id": ids["<|image_pad|>"],
        "video_token_id": ids["<|video_pad|>"],
        "vision_start_token_id": ids["<|vision_start|>"],
        "vision_end_token_id": ids["<|vision_end|>"],
        "tie_word_embeddings": False,
        "text_config": text,
        "vision_config": {
            "model_type": "qwen2_5_vl",
            "depth": 3,
            "hidden_act": "silu",
            "hidden_size": 48,
            "intermediate_size": 56,
            "num_heads": 3,
            "in_channels": 3,
            "out_hidden_size": 64,
            "patch_size": 8,
            "spatial_merge_size": 2,
            "window_size": 64,
            "fullatt_block_indexes": [2],
            "tokens_per_second": 2,
            "temporal_patch_size": 2,
        },
    }


def randomize(model, seed):
    """Random weights with a spread large enough that greedy argmaxes are well separated."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("norm.weight") or "norm1" in name or "norm2" in name or "ln_q" in name:
                p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=g))
            elif name.endswith("bias"):
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
            else:
                fan_in = p.shape[-1] if p.dim() == 2 else int(np.prod(p.shape[1:]))
                p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(fan_in))


def write_model_folder(folder, config, tok, with_template_in_tokcfg, patch, min_px, max_px, seed,
                       nested_names, shards, dtype):
    os.makedirs(folder, exist_ok=True)
    cfg = Qwen2_5_VLConfig(**config)
    cfg._attn_implementation = "eager"
    torch.manual_seed(seed)
    model = Qwen2_5_VLForConditionalGeneration(cfg).eval()
    randomize(model, seed)
    # Write the weights ourselves so both name layouts exist regardless of what save_pretrained does.
    sd = {}
    for k, v in model.state_dict().items():
        if k == "lm_head.weight" and config.get("tie_word_embeddings", True):
            continue  # the hub's tied checkpoints have no lm_head
        if nested_names:
            name = k  # the in-memory names of transformers >= 4.52 are the nested layout
        else:
            name = k.replace("model.language_model.", "model.").replace("model.visual.", "visual.")
        sd[name] = v.detach().to(dtype).contiguous()
    names = sorted(sd)
    if shards == 1:
        save_file(sd, os.path.join(folder, "model.safetensors"), metadata={"format": "pt"})
    else:
        per = math.ceil(len(names) / shards)
        weight_map = {}
        for i in range(shards):
            fname = f"model-{i + 1:05d}-of-{shards:05d}.safetensors"
            part = {n: sd[n] for n in names[i * per:(i + 1) * per]}
            save_file(part, os.path.join(folder, fname), metadata={"format": "pt"})
            weight_map.update({n: fname for n in part})
        total = sum(v.numel() * v.element_size() for v in sd.values())
        with open(os.path.join(folder, "model.safetensors.index.json"), "w") as f:
            json.dump({"metadata": {"total_size": total}, "weight_map": weight_map}, f, indent=2)
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump(config, f, indent=2)
    ids = special_ids(tok)
    with open(os.path.join(folder, "generation_config.json"), "w") as f:
        json.dump({"eos_token_id": [ids["<|im_end|>"], ids["<|endoftext|>"]],
                   "pad_token_id": ids["<|endoftext|>"], "do_sample": False}, f, indent=2)
    tok.save(os.path.join(folder, "tokenizer.json"))
    with open(os.path.join(folder, "tokenizer_config.json"), "w") as f:
        json.dump(tokenizer_config(ids, with_template_in_tokcfg), f, indent=2)
    if not with_template_in_tokcfg:
        with open(os.path.join(folder, "chat_template.json"), "w") as f:
            json.dump({"chat_template": CHAT_TEMPLATE}, f, indent=2)
    pre = {
        "min_pixels": min_px,
        "max_pixels": max_px,
        "patch_size": patch,
        "temporal_patch_size": 2,
        "merge_size": 2,
        "image_mean": [0.48145466, 0.4578275, 0.40821073],
        "image_std": [0.26862954, 0.26130258, 0.27577711],
        "image_processor_type": "Qwen2VLImageProcessor",
        "processor_class": "Qwen2_5_VLProcessor",
    }
    with open(os.path.join(folder, "preprocessor_config.json"), "w") as f:
        json.dump(pre, f, indent=2)


def image_processor(folder):
    with open(os.path.join(folder, "preprocessor_config.json")) as f:
        pre = json.load(f)
    return Qwen2VLImageProcessor(
        min_pixels=pre["min_pixels"], max_pixels=pre["max_pixels"], patch_size=pre["patch_size"],
        temporal_patch_size=pre["temporal_patch_size"], merge_size=pre["merge_size"],
        image_mean=pre["image_mean"], image_std=pre["image_std"])


def prompt_ids(folder, tok_fast, images, text, grid_thw, merge):
    """What Qwen2_5_VLProcessor does: render the template, expand each image pad, tokenize."""
    content = [{"type": "image"} for _ in images] + [{"type": "text", "text": text}]
    rendered = tok_fast.apply_chat_template([{"role": "user", "content": content}], tokenize=False,
                                            add_generation_prompt=True)
    parts = rendered.split("<|image_pad|>")
    assert len(parts) == len(images) + 1
    out = parts[0]
    for i, p in enumerate(parts[1:]):
        n = int(grid_thw[i].prod()) // (merge * merge)
        out += "<|image_pad|>" * n + p
    return rendered, tok_fast(out, return_tensors="pt")["input_ids"]


def reference(folder, image_files, text, max_new_tokens):
    model = Qwen2_5_VLForConditionalGeneration.from_pretrained(
        folder, torch_dtype=torch.float32, attn_implementation="eager").eval()
    tok_fast = PreTrainedTokenizerFast(tokenizer_file=os.path.join(folder, "tokenizer.json"))
    tmpl_path = os.path.join(folder, "chat_template.json")
    if os.path.exists(tmpl_path):
        with open(tmpl_path) as f:
            tok_fast.chat_template = json.load(f)["chat_template"]
    else:
        with open(os.path.join(folder, "tokenizer_config.json")) as f:
            tok_fast.chat_template = json.load(f)["chat_template"]
    proc = image_processor(folder)
    images = [Image.open(p).convert("RGB") for p in image_files]
    px = proc(images=images, return_tensors="pt")
    pixel_values, grid = px["pixel_values"], px["image_grid_thw"]
    rendered, input_ids = prompt_ids(folder, tok_fast, images, text, grid, proc.merge_size)
    with torch.no_grad():
        vision = model.model.visual(pixel_values, grid_thw=grid)
        out = model(input_ids=input_ids, attention_mask=torch.ones_like(input_ids),
                    pixel_values=pixel_values, image_grid_thw=grid)
        logits = out.logits[0]
        rope, _ = model.model.get_rope_index(input_ids, grid, None, None, torch.ones_like(input_ids))
        gen = model.generate(input_ids=input_ids, attention_mask=torch.ones_like(input_ids),
                             pixel_values=pixel_values, image_grid_thw=grid, do_sample=False,
                             max_new_tokens=max_new_tokens, output_scores=True,
                             return_dict_in_generate=True)
    new_tokens = gen.sequences[0, input_ids.shape[1]:]
    # Greedy parity only means something if the argmax is not a near tie.
    for s in gen.scores:
        top = torch.topk(s[0], 2).values
        assert float(top[0] - top[1]) > 1e-3, f"near tie in greedy step: {top}"
    text_out = tok_fast.decode(new_tokens, skip_special_tokens=True)
    save_file({
        "pixel_values": pixel_values.contiguous(),
        "image_grid_thw": grid.to(torch.int64).contiguous(),
        "input_ids": input_ids[0].to(torch.int64).contiguous(),
        "position_ids": rope[:, 0, :].to(torch.int64).contiguous(),
        "vision_output": vision.contiguous(),
        "logits": logits.contiguous(),
        "greedy_tokens": new_tokens.to(torch.int64).contiguous(),
    }, os.path.join(folder, "..", os.path.basename(folder) + ".reference.safetensors"))
    meta = {"prompt": text, "images": [os.path.basename(p) for p in image_files],
            "max_new_tokens": max_new_tokens, "rendered": rendered, "text": text_out,
            "transformers": transformers.__version__, "torch": torch.__version__}
    with open(os.path.join(folder, "..", os.path.basename(folder) + ".reference.json"), "w") as f:
        json.dump(meta, f, indent=2)
    print(folder, "prompt tokens", input_ids.shape[1], "grid", grid.tolist(), "new", new_tokens.tolist(),
          repr(text_out), "max|logit|", float(logits.abs().max()))


def resize_reference(out_dir):
    """The image processor alone, on sizes that force bicubic up- and down-scaling."""
    os.makedirs(out_dir, exist_ok=True)
    proc = Qwen2VLImageProcessor(min_pixels=56 * 56 * 2, max_pixels=28 * 28 * 12, patch_size=14,
                                 temporal_patch_size=2, merge_size=2)
    tensors = {}
    cases = [("down", 101, 150, 11), ("up", 31, 45, 12), ("odd", 67, 79, 13)]
    for name, h, w, seed in cases:
        img = make_image(h, w, seed)
        Image.fromarray(img).save(os.path.join(out_dir, f"{name}.png"))
        px = proc(images=[Image.open(os.path.join(out_dir, f"{name}.png")).convert("RGB")],
                  return_tensors="pt")
        # f16 is ample for a test whose tolerance is one intensity level (~0.015 after CLIP std).
        tensors[f"{name}.pixel_values"] = px["pixel_values"].to(torch.float16).contiguous()
        tensors[f"{name}.image_grid_thw"] = px["image_grid_thw"].to(torch.int64).contiguous()
        print("resize", name, (h, w), "->", px["image_grid_thw"].tolist())
    save_file(tensors, os.path.join(out_dir, "reference.safetensors"))
    with open(os.path.join(out_dir, "preprocessor_config.json"), "w") as f:
        json.dump({"min_pixels": 56 * 56 * 2, "max_pixels": 28 * 28 * 12, "patch_size": 14,
                   "temporal_patch_size": 2, "merge_size": 2,
                   "image_mean": [0.48145466, 0.4578275, 0.40821073],
                   "image_std": [0.26862954, 0.26130258, 0.27577711]}, f, indent=2)


def main():
    if transformers.__version__ != TRANSFORMERS_VERSION:
        print(f"warning: fixtures were made with transformers {TRANSFORMERS_VERSION}, "
              f"this is {transformers.__version__}", file=sys.stderr)
    if os.path.exists(OUT):
        shutil.rmtree(OUT)
    os.makedirs(OUT)
    tok = build_tokenizer()
    ids = special_ids(tok)
    vocab = tok.get_vocab_size()
    print("vocab", vocab, ids)

    flat = os.path.join(OUT, "tiny_flat")
    write_model_folder(flat, flat_config(ids, vocab), tok, True, 14, 56 * 56, 28 * 28 * 64, 1,
                       nested_names=False, shards=1, dtype=torch.float32)
    # 84 x 140 px -> 6 x 10 patches -> 3 x 5 merged: not whole 4 x 4 windows.
    Image.fromarray(make_image(84, 140, 1)).save(os.path.join(flat, "image.png"))
    reference(flat, [os.path.join(flat, "image.png")], "Describe this image.", 6)

    nested = os.path.join(OUT, "tiny_nested")
    write_model_folder(nested, nested_config(ids, vocab), tok, False, 8, 16 * 16, 16 * 16 * 64, 2,
                       nested_names=True, shards=3, dtype=torch.bfloat16)
    # 64 x 64 (one whole window) and 48 x 80 (3 x 5 merged, partial windows).
    Image.fromarray(make_image(64, 64, 2)).save(os.path.join(nested, "image.png"))
    Image.fromarray(make_image(48, 80, 3)).save(os.path.join(nested, "image2.png"))
    reference(nested, [os.path.join(nested, "image.png"), os.path.join(nested, "image2.png")],
              "Pick up the red cup.", 6)

    resize_reference(os.path.join(OUT, "resize"))


if __name__ == "__main__":
    main()
