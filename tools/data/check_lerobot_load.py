#!/usr/bin/env python3
"""Checks that a dataset written by `bridgevla sim collect` or `bridgevla convert` loads in the real LeRobot
library, with the same episodes, frames and decoded images as bridgevla reads.

    python tools/data/check_lerobot_load.py DATASET_DIR [--bridgevla BIN] [--episodes 3] [--frames 3]

What it checks (exit 1 on the first kind of failure, with every failure listed):
  * `LeRobotDataset(repo_id, root=DATASET_DIR)` opens offline (HF_HUB_OFFLINE=1, nothing is downloaded);
  * its episode and frame counts equal `meta/info.json`'s totals, the rows of its data, and, per episode,
    the episode length bridgevla reads (`bridgevla dataset frames`); the last episode loads on its own
    (`episodes=[last]`) with its own length;
  * for a few episodes (first, middle, last) and frames (first, middle, last of each), the item LeRobot
    returns is that episode and frame, carries the episode's instruction as `task`, and every camera's
    image has the shape and the pixels that bridgevla decodes: identical for images stored in parquet
    (PNG), within a tolerance for mp4 video (two decoders' YUV→RGB conversions differ by a few levels).

Needs a LeRobot install of its own (it is big: torch, torchcodec, ...), e.g.
    python3 -m venv ~/.cache/bridgevla/lerobot-venv
    ~/.cache/bridgevla/lerobot-venv/bin/pip install lerobot
It is run by hand, never by CI. The last line printed is one JSON object with the verdict and the versions.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# Before LeRobot / huggingface_hub are imported: a local folder must never reach for the Hub.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402


def bridgevla_frames(binary, root, episode, frames, out):
    """Runs `bridgevla dataset frames` and returns its JSON line."""
    cmd = [binary, "dataset", "frames", str(root), "--episode", str(episode),
           "--frames", ",".join(map(str, frames)), "--out", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{run.stderr}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def to_uint8_hwc(tensor):
    """LeRobot's image (float C×H×W in [0, 1]) as uint8 H×W×C."""
    a = tensor.detach().cpu().numpy()
    if a.ndim == 3 and a.shape[0] in (1, 3):
        a = np.transpose(a, (1, 2, 0))
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a * 255.0), 0, 255).astype(np.uint8)
    return a


def picks(n, k):
    """Up to k indices spread over range(n): first, last and evenly between."""
    if n <= 0:
        return []
    return sorted({round(i * (n - 1) / max(k - 1, 1)) for i in range(min(k, n))})


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", type=Path)
    p.add_argument("--bridgevla", default=os.environ.get("BRIDGEVLA_BIN", "bridgevla"),
                   help="the bridgevla binary (default: $BRIDGEVLA_BIN or bridgevla on PATH)")
    p.add_argument("--episodes", type=int, default=3, help="episodes whose frames are compared")
    p.add_argument("--frames", type=int, default=3, help="frames compared per episode")
    p.add_argument("--video-mean-tol", type=float, default=3.0,
                   help="mp4: largest mean |Δ| per image, in 8-bit levels")
    p.add_argument("--video-p99-tol", type=float, default=16.0,
                   help="mp4: largest 99th percentile of |Δ| per image, in 8-bit levels")
    args = p.parse_args()

    import lerobot
    from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION, LeRobotDataset

    root = args.dataset.resolve()
    info = json.loads((root / "meta" / "info.json").read_text())
    failures = []

    def check(ok, message):
        if not ok:
            failures.append(message)
        return ok

    ds = LeRobotDataset(f"local/{root.name}", root=root)
    check(ds.num_episodes == info["total_episodes"],
          f"episodes: LeRobot {ds.num_episodes}, info.json total_episodes {info['total_episodes']}")
    check(ds.num_frames == info["total_frames"],
          f"frames: LeRobot {ds.num_frames}, info.json total_frames {info['total_frames']}")
    check(len(ds) == info["total_frames"], f"len(dataset) {len(ds)} != total_frames {info['total_frames']}")
    rows = np.asarray(ds.hf_dataset["episode_index"])
    episodes = ds.meta.episodes
    lengths = [int(episodes[i]["length"]) for i in range(ds.num_episodes)]
    starts = [int(episodes[i]["dataset_from_index"]) for i in range(ds.num_episodes)]
    for e, n in enumerate(lengths):
        check(int((rows == e).sum()) == n, f"episode {e}: {int((rows == e).sum())} data rows, length {n}")
    check(sum(lengths) == info["total_frames"], f"episode lengths sum to {sum(lengths)}")
    # One episode on its own: LeRobot then finds its rows (and video segments) through meta/episodes alone.
    last = ds.num_episodes - 1
    if last >= 0:
        sub = LeRobotDataset(f"local/{root.name}", root=root, episodes=[last])
        check(len(sub) == lengths[last], f"episodes=[{last}]: {len(sub)} frames, length {lengths[last]}")
        first = sub[0]
        check(int(first["episode_index"]) == last and int(first["frame_index"]) == 0,
              f"episodes=[{last}]: first item is episode {int(first['episode_index'])} frame {int(first['frame_index'])}")

    cameras = list(ds.meta.camera_keys)
    video_keys = set(ds.meta.video_keys)
    compared = []
    work = Path(tempfile.mkdtemp(prefix="check_lerobot_"))
    try:
        for e in picks(ds.num_episodes, args.episodes):
            # Every episode's length is checked against bridgevla; frames only for the picked ones.
            frames = picks(lengths[e], args.frames)
            ours = bridgevla_frames(args.bridgevla, root, e, frames, work / f"ep{e}")
            check(ours["frames"] == lengths[e], f"episode {e}: bridgevla reads {ours['frames']} frames, LeRobot {lengths[e]}")
            files = {v["key"]: {f["frame"]: f["file"] for f in v["files"]} for v in ours["views"]}
            check(set(files) == set(cameras), f"episode {e}: bridgevla's cameras {sorted(files)}, LeRobot's {cameras}")
            for f in frames:
                item = ds[starts[e] + f]
                check(int(item["episode_index"]) == e and int(item["frame_index"]) == f,
                      f"item {starts[e] + f}: episode {int(item['episode_index'])} frame {int(item['frame_index'])}, expected {e}/{f}")
                check(item.get("task") == ours["instruction"],
                      f"episode {e} frame {f}: task {item.get('task')!r}, bridgevla {ours['instruction']!r}")
                for key in cameras:
                    theirs = to_uint8_hwc(item[key])
                    if key not in files or f not in files[key]:
                        continue
                    mine = np.asarray(Image.open(files[key][f]).convert("RGB"))
                    if not check(theirs.shape == mine.shape,
                                 f"episode {e} frame {f} {key}: LeRobot shape {theirs.shape}, bridgevla {mine.shape}"):
                        continue
                    diff = np.abs(theirs.astype(np.int16) - mine.astype(np.int16))
                    mean, p99, mx = float(diff.mean()), float(np.percentile(diff, 99)), int(diff.max())
                    video = key in video_keys
                    if video:
                        check(mean <= args.video_mean_tol and p99 <= args.video_p99_tol,
                              f"episode {e} frame {f} {key} (mp4): mean |Δ| {mean:.2f}, p99 {p99:.1f}, max {mx}")
                    else:
                        check(mx == 0, f"episode {e} frame {f} {key} (png): max |Δ| {mx}")
                    compared.append({"episode": e, "frame": f, "key": key, "video": video,
                                     "shape": list(theirs.shape), "mean_abs_diff": round(mean, 3),
                                     "p99_abs_diff": p99, "max_abs_diff": mx})
    finally:
        shutil.rmtree(work, ignore_errors=True)

    check(bool(compared) or not cameras, "no camera frame was compared")
    for m in failures:
        print(f"FAIL: {m}", file=sys.stderr)
    worst = lambda video, field: max((c[field] for c in compared if c["video"] == video), default=None)  # noqa: E731
    print(json.dumps({
        "ok": not failures,
        "dataset": str(root),
        "lerobot": getattr(lerobot, "__version__", None),
        "lerobot_codebase_version": CODEBASE_VERSION,
        "dataset_codebase_version": info.get("codebase_version"),
        "episodes": ds.num_episodes,
        "frames": ds.num_frames,
        "cameras": cameras,
        "video_cameras": sorted(video_keys),
        "images_compared": len(compared),
        "png_max_abs_diff": worst(False, "max_abs_diff"),
        "video_worst_mean_abs_diff": worst(True, "mean_abs_diff"),
        "video_worst_p99_abs_diff": worst(True, "p99_abs_diff"),
        "failures": len(failures),
    }))
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
