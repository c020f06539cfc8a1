"""Trains LeRobot's ACT on a dataset `export_act_dataset.py` wrote, with LeRobot's own `lerobot-train` and ACT's
documented ALOHA settings (LeRobot's ACT defaults: chunk 100, 100 executed steps, ResNet-18, dim 512, 4
encoder layers, 1 decoder layer, VAE with KL weight 10, AdamW lr 1e-5 and weight decay 1e-4, batch 8), within
a budget of CPU time, so that it can be compared with a bridgevla run of the same budget on the same CPU.
The budget counts the training process's own CPU seconds (user + system, from /proc), not wall time, so other
jobs on the machine do not shorten it; with one thread it equals the wall time of a run on an idle core.

Two departures, both forced by this machine and stated in every report:
- the ResNet-18 backbone starts from scratch (`pretrained_backbone_weights = None`): ImageNet weights cannot be
  downloaded here, and bridgevla's policy starts from scratch as well;
- the threads are limited to `--threads` (default 1, as our single-thread runs) and the data loader runs in
  the training process (`num_workers = 0`).

`lerobot-train` saves a checkpoint every `--save-every` steps; at the budget it is stopped, and the newest
checkpoint saved within the budget is the result. `OUT/budget.json` records it with its step, CPU and wall time.

    python tools/act/train_act.py data/act/aloha_transfer_cube runs/act/transfer_cube --budget-s 3800
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def complete(ckpt: Path) -> bool:
    model = ckpt / "pretrained_model"
    return (model / "model.safetensors").is_file() and (model / "config.json").is_file()


def cpu_seconds(pid: int) -> float:
    """User + system time of a live process and its reaped children (fields 14–17 of /proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(f) for f in fields[11:15]) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path, help="a LeRobot dataset folder (export_act_dataset.py's output)")
    ap.add_argument("out", type=Path, help="lerobot-train's output_dir (must not exist)")
    ap.add_argument("--budget-s", type=float, required=True, help="budget in CPU seconds of the training process")
    ap.add_argument("--steps", type=int, default=100_000, help="lerobot-train's steps (the budget usually ends it)")
    ap.add_argument("--save-every", type=int, default=500)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--set", action="append", default=[], help="further lerobot-train flags, e.g. --set=--policy.optimizer_lr=1e-4")
    args = ap.parse_args()
    if not (args.dataset / "meta" / "info.json").is_file():
        print(f"{args.dataset}: not a LeRobot dataset (no meta/info.json)", file=sys.stderr)
        return 2
    if args.out.exists():
        print(f"{args.out} exists: lerobot-train needs a new output_dir", file=sys.stderr)
        return 2
    train = Path(sys.executable).with_name("lerobot-train")
    cmd = [
        str(train),
        "--dataset.repo_id=bridgevla/act_export",
        f"--dataset.root={args.dataset}",
        "--policy.type=act",
        f"--policy.device={args.device}",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        f"--output_dir={args.out}",
        f"--steps={args.steps}",
        f"--save_freq={args.save_every}",
        "--log_freq=50",
        "--num_workers=0",
        f"--seed={args.seed}",
        "--wandb.enable=false",
        *args.set,
    ]
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    print(" ".join(cmd), flush=True)
    start = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, start_new_session=True)
    seen: dict[str, tuple[float, float]] = {}
    ckpts = args.out / "checkpoints"
    used = 0.0

    def scan():
        for c in ckpts.glob("[0-9]*") if ckpts.is_dir() else []:
            if c.name not in seen and complete(c):
                seen[c.name] = (used, time.monotonic() - start)

    while proc.poll() is None:
        try:
            used = cpu_seconds(proc.pid)
        except (OSError, ValueError):
            break
        scan()
        if used > args.budget_s:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
            break
        time.sleep(2)
    if proc.wait() == 0:
        scan()  # what it saved after the last look (its final step)
    elif proc.returncode != -signal.SIGTERM:
        print(f"lerobot-train failed with status {proc.returncode}", file=sys.stderr)
        return 1
    within = {name: t for name, t in seen.items() if t[0] <= args.budget_s}
    if not within:
        print(f"no checkpoint was saved within {args.budget_s:.0f} CPU seconds: lower --save-every", file=sys.stderr)
        return 1
    best = max(within, key=int)
    record = {
        "checkpoint": str(ckpts / best / "pretrained_model"),
        "step": int(best),
        "cpu_seconds": round(within[best][0], 1),
        "wall_seconds": round(within[best][1], 1),
        "budget_s": args.budget_s,
        "threads": args.threads,
        "command": cmd,
    }
    (args.out / "budget.json").write_text(json.dumps(record, indent=1))
    print(json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
