"""Checks the ACT bridge's pose conventions against bridgevla itself: for a few frames of a bridgevla robot
dataset, the recorded future poses, written as ACT's state vectors (`export_act_dataset.state_vector`) and
turned back into a relative chunk as the server does (`act_server.relative_eef6d`), must equal the `eef6d`
chunk `bridgevla dataset actions` extracts from the same frames.

    python tools/act/check_conversion.py data/sim/aloha_transfer_cube --bridgevla target/release/bridgevla
"""

import argparse
import glob
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from act_server import relative_eef6d  # noqa: E402
from export_act_dataset import state_vector  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--bridgevla", default="bridgevla")
    ap.add_argument("--horizon", type=int, default=8)
    args = ap.parse_args()
    cols = ["episode_index", "frame_index", "observation.pose.left_wrist", "observation.pose.right_wrist", "observation.gripper"]
    files = sorted(glob.glob(str(args.dataset / "data" / "*" / "*.parquet")))
    table = pq.read_table(files[0], columns=cols).to_pandas()
    worst = 0.0
    for episode, frame in [(0, 0), (0, 57), (1, 200)]:
        rows = table[(table.episode_index == episode)].sort_values("frame_index")
        if len(rows) < frame + args.horizon + 1:
            continue
        pose = lambda side, f: np.asarray(rows.iloc[f][f"observation.pose.{side}_wrist"], dtype=np.float64)  # noqa: E731
        targets = np.stack(
            [state_vector(pose("left", f), pose("right", f), rows.iloc[f]["observation.gripper"]) for f in range(frame + 1, frame + 1 + args.horizon)]
        ).astype(np.float64)
        ours = np.concatenate(
            [relative_eef6d(pose("left", frame), targets[:, 0:9]), relative_eef6d(pose("right", frame), targets[:, 9:18])], axis=1
        )
        out = subprocess.run(
            [args.bridgevla, "dataset", "actions", str(args.dataset), "--episode", str(episode), "--frame", str(frame), "--horizon", str(args.horizon), "--json"],
            check=True, capture_output=True, text=True,
        ).stdout.strip().splitlines()[-1]
        ref = np.asarray(json.loads(out)["eef6d"], dtype=np.float64)
        d = np.abs(ours - ref)
        d[:, [3, 4, 5, 9, 10, 11]] = np.abs((d[:, [3, 4, 5, 9, 10, 11]] + np.pi) % (2 * np.pi) - np.pi)
        worst = max(worst, float(d.max()))
        print(f"episode {episode} frame {frame}: max |Δ| {d.max():.2e} over {args.horizon} steps")
    ok = worst < 1e-4
    print("conversion matches bridgevla" if ok else f"conversion differs from bridgevla by {worst:.2e}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
