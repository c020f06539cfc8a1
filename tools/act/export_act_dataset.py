"""Exports a bridgevla robot dataset (`sim collect`, LeRobot v3.0 layout) as a LeRobot dataset that LeRobot's
ACT trains on: the same frames and views, plus the `observation.state` and `action` vectors ACT needs.

Both vectors are end-effector space, because bridgevla's simulators execute end-effector targets (the ALOHA
arms through IK), so ACT's chunks go through the same execution path as ours:

    state[t]  = [left xyz, left rot6d, right xyz, right rot6d, gripper left, gripper right]   (20)
    action[t] = state[t + 1]          (the last frame repeats its own state)

rot6d is the first two columns of the rotation matrix (Zhou et al.'s continuous 6-D rotation), column by
column; poses are the dataset's `observation.pose.left_wrist|right_wrist` (xyz + quaternion xyzw, the robot's
base frame), grippers `observation.gripper` (1 = closed). `act_server.py` turns ACT's absolute chunk back into
bridgevla's `eef6d` relative to the pose of the query, with the same conventions (`pose_vector`,
`rotation_from_6d` below).

    python tools/act/export_act_dataset.py data/sim/aloha_transfer_cube /tmp/act_data

The output is written with LeRobot's own `LeRobotDataset.create` / `add_frame` / `save_episode`, so what
LeRobot trains on is a dataset LeRobot itself wrote.
"""

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

VIEWS = ("head", "left_wrist", "right_wrist")
STATE_NAMES = [
    *(f"left_{n}" for n in ("x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21")),
    *(f"right_{n}" for n in ("x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21")),
    "gripper_left",
    "gripper_right",
]


def pose_vector(pose_xyzw: np.ndarray) -> np.ndarray:
    """xyz + quaternion (x, y, z, w) → xyz + the rotation's first two columns (9 values)."""
    pose_xyzw = np.asarray(pose_xyzw, dtype=np.float64)
    if pose_xyzw.shape != (7,) or not np.all(np.isfinite(pose_xyzw)):
        raise ValueError(f"a pose must be 7 finite numbers (xyz + quaternion xyzw), got {pose_xyzw!r}")
    r = Rotation.from_quat(pose_xyzw[3:]).as_matrix()
    return np.concatenate([pose_xyzw[:3], r[:, 0], r[:, 1]])


def rotation_from_6d(r6: np.ndarray) -> np.ndarray:
    """The rotation nearest two predicted columns (Gram–Schmidt, as Zhou et al.)."""
    a, b = np.asarray(r6[:3], dtype=np.float64), np.asarray(r6[3:6], dtype=np.float64)
    x = a / max(np.linalg.norm(a), 1e-9)
    b = b - x * (x @ b)
    y = b / max(np.linalg.norm(b), 1e-9)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def state_vector(left: np.ndarray, right: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    return np.concatenate([pose_vector(left), pose_vector(right), np.asarray(gripper, dtype=np.float64)]).astype(
        np.float32
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="a bridgevla robot dataset folder (sim collect's output)")
    ap.add_argument("out", type=Path, help="the LeRobot dataset to write (replaced if it exists)")
    ap.add_argument("--repo-id", default="bridgevla/act_export")
    ap.add_argument("--episodes", type=int, default=None, help="only the first N episodes")
    args = ap.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset(args.repo_id, root=args.src)
    meta = src.meta
    for key in ("observation.pose.left_wrist", "observation.pose.right_wrist", "observation.gripper"):
        if key not in meta.features:
            print(f"{args.src}: no `{key}` feature (is it a bridgevla robot dataset?)", file=sys.stderr)
            return 2
    views = [v for v in VIEWS if f"observation.images.{v}" in meta.features]
    if "head" not in views:
        print(f"{args.src}: no `observation.images.head` feature", file=sys.stderr)
        return 2
    h, w, _ = meta.features["observation.images.head"]["shape"]
    features = {
        f"observation.images.{v}": {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channel"]}
        for v in views
    }
    features["observation.state"] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES}
    features["action"] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES}

    if args.out.exists():
        shutil.rmtree(args.out)
    dst = LeRobotDataset.create(args.repo_id, fps=int(round(meta.fps)), features=features, root=args.out, use_videos=False)
    n_episodes = meta.total_episodes if args.episodes is None else min(args.episodes, meta.total_episodes)
    task_of = {int(i): task for task, i in meta.tasks["task_index"].items()}
    table = src.hf_dataset.with_format(None)
    episode_of = np.asarray(table["episode_index"])
    for e in range(n_episodes):
        rows = np.flatnonzero(episode_of == e)
        if len(rows) == 0:
            print(f"{args.src}: episode {e} has no frames", file=sys.stderr)
            return 2
        records = [table[int(i)] for i in rows]
        states = []
        for r in records:
            try:
                states.append(
                    state_vector(
                        r["observation.pose.left_wrist"], r["observation.pose.right_wrist"], r["observation.gripper"]
                    )
                )
            except ValueError as err:
                print(f"{args.src}: episode {e}, frame {r['frame_index']}: {err}", file=sys.stderr)
                return 2
        for j, r in enumerate(records):
            frame = {f"observation.images.{v}": np.asarray(r[f"observation.images.{v}"].convert("RGB")) for v in views}
            frame["observation.state"] = states[j]
            frame["action"] = states[min(j + 1, len(states) - 1)]
            frame["task"] = task_of[int(r["task_index"])]
            dst.add_frame(frame)
        dst.save_episode()
        print(f"episode {e + 1}/{n_episodes}: {len(rows)} frames", flush=True)
    dst.finalize()
    print(f"wrote {args.out}: {n_episodes} episodes, {dst.meta.total_frames} frames")
    return 0


if __name__ == "__main__":
    sys.exit(main())
