#!/usr/bin/env python3
"""GFLOPS of torch.matmul (f32, CPU, 2 threads) on the shapes of `crates/model/examples/gemm_bench.rs`.

    cargo run --release -p bridgevla-model --example gemm_bench -- 1
    python3 tools/qwen/bench_matmul.py 1

`RAYON_NUM_THREADS=1` (read by both sides) gives single-thread figures, `GEMM_CASE=<substring>`
picks cases. Run the two back to back in one command (the machines are shared, timings drift) and compare ratios.
Each case is `name batch m k n layout`: `linear` is `x (m, k) @ W.T` with `W (n, k)`, `nn` is
`a (batch, m, k) @ b (batch, k, n)`, `nt` is `a @ b.transpose(-1, -2)` with `b (batch, n, k)`.
Prints one JSON line per case (median of the timed runs) and a summary line.
"""

import json
import os
import statistics
import sys
import time

import torch

CASES = [
    ("llm q/o proj", 1, 226, 2048, 2048, "linear"),
    ("llm k/v proj", 1, 226, 2048, 256, "linear"),
    ("llm gate/up", 1, 226, 2048, 11008, "linear"),
    ("llm down", 1, 226, 11008, 2048, "linear"),
    ("vision qkv", 1, 768, 1280, 3840, "linear"),
    ("vision proj", 1, 768, 1280, 1280, "linear"),
    ("vision 1296 square", 1, 1296, 1280, 1280, "linear"),
    ("vision mlp up", 1, 768, 1280, 3420, "linear"),
    ("vision mlp down", 1, 768, 3420, 1280, "linear"),
    ("merger fc1", 1, 192, 5120, 5120, "linear"),
    ("llm scores q·kᵀ", 2, 1808, 128, 226, "nt"),
    ("llm probs·v", 2, 1808, 226, 128, "nn"),
    ("vision window scores", 192, 64, 80, 64, "nt"),
    ("vision window probs·v", 192, 64, 64, 80, "nn"),
    ("vision full scores", 48, 256, 80, 256, "nt"),
    ("sim-s linear", 1, 1024, 256, 768, "linear"),
    ("sim-s linear back", 1, 256, 1024, 768, "nn"),
    ("square 1024", 1, 1024, 1024, 1024, "nn"),
    ("square 2048", 1, 2048, 2048, 2048, "nn"),
]


def timed(seconds, f):
    f()  # warm-up
    runs = []
    start = time.perf_counter()
    while len(runs) < 3 or (time.perf_counter() - start < seconds and len(runs) < 200):
        t = time.perf_counter()
        f()
        runs.append(time.perf_counter() - t)
    return statistics.median(runs)


def main():
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 1.0
    # The same switches as the Rust side.
    threads = int(os.environ.get("RAYON_NUM_THREADS", "2"))
    only = os.environ.get("GEMM_CASE")
    torch.set_num_threads(threads)
    total = 0.0
    with torch.no_grad():
        for name, batch, m, k, n, layout in CASES:
            if only and only not in name:
                continue
            a = torch.randn(batch, m, k)
            if layout in ("linear", "nt"):
                b = torch.randn(batch, n, k).transpose(1, 2)
            else:
                b = torch.randn(batch, k, n)
            if layout == "linear":
                a, b = a[0], b[0]
            secs = timed(seconds, lambda: torch.matmul(a, b))
            total += secs
            flops = 2.0 * batch * m * k * n
            print(json.dumps({"case": name, "batch": batch, "m": m, "k": k, "n": n, "layout": layout,
                              "torch_ms": secs * 1e3, "torch_gflops": flops / secs / 1e9}))
    print(json.dumps({"summary": "sum of medians", "torch_ms": total * 1e3, "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
