#!/usr/bin/env python3
"""Writes small robot LeRobot datasets (v2.1 and v3.0) with pyarrow, PyAV and Pillow, independently
of the Rust writer, plus the mapping file and the values the Rust reader must produce.

Run by hand:  pip install numpy scipy pyarrow av pillow && python3 tools/data/make_lerobot_fixtures.py
Outputs under crates/data/tests/fixtures/:
  lerobot_v21/   one parquet + one H.264 mp4 per episode, meta/episodes.jsonl, tasks.jsonl;
                 `observation.state` float32[14] = left xyz rpy, left gripper width, right xyz rpy,
                 right gripper width; head view as video, left wrist as PNG in parquet.
  lerobot_v30/   the same episodes packed in one data file and one video file per view,
                 `observation.state` stored as a variable-length list<double> (a real-world variant).
  robot_mapping.toml, lerobot_expected.json
"""

import io
import json
import pathlib

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image
from scipy.spatial.transform import Rotation as R

ROOT = pathlib.Path(__file__).resolve().parents[2] / "crates/data/tests/fixtures"
FPS = 10
W, H = 32, 24
LENGTHS = [12, 9]
TASKS = ["put the cube into the bowl", "put the ball into the box"]
# Static head camera: a ROS camera_link (x forward, z up) 1 m above the base, looking along +x.
HEAD_LINK = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def state(ep, n):
    t = np.arange(n) / FPS
    s = np.zeros((n, 14), np.float32)
    s[:, 0] = 0.4 + 0.05 * t
    s[:, 1] = 0.2
    s[:, 2] = 0.1 + 0.02 * np.sin(3 * t + ep)
    s[:, 3:6] = np.stack([0.1 * t, -0.2 + 0.0 * t, 0.3 * t + ep], 1)
    s[:, 6] = np.where(np.arange(n) >= n // 2, 0.01, 0.06)  # gripper opening width in metres
    s[:, 7] = 0.4
    s[:, 8] = -0.2 - 0.03 * t
    s[:, 9] = 0.15
    s[:, 10:13] = np.stack([0.0 * t, 0.2 * t, -0.5 + 0.1 * t], 1)
    s[:, 13] = 0.06
    return s


def frame(ep, i, view):
    """A frame whose colour encodes (episode, frame, view): flat, so lossy H.264 keeps it."""
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = 20 * i + 10
    img[..., 1] = 80 + 60 * ep
    img[..., 2] = 50 if view == "head" else 200
    return img


def png(img):
    b = io.BytesIO()
    Image.fromarray(img).save(b, format="PNG")
    return b.getvalue()


def write_video(path, frames):
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=FPS)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.options = {"crf": "10", "g": "4"}
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def frame_table(ep, n, start, list_state):
    s = state(ep, n)
    img_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    state_col = (
        pa.array([row.astype(np.float64).tolist() for row in s], pa.list_(pa.float64()))
        if list_state
        else pa.FixedSizeListArray.from_arrays(pa.array(s.reshape(-1), pa.float32()), 14)
    )
    return pa.table({
        "observation.state": state_col,
        "action": pa.FixedSizeListArray.from_arrays(pa.array(s.reshape(-1), pa.float32()), 14),
        "observation.images.cam_left_wrist": pa.array(
            [{"bytes": png(frame(ep, i, "left")), "path": f"frame_{i:06d}.png"} for i in range(n)], img_type),
        "timestamp": pa.array(np.arange(n) / FPS, pa.float32()),
        "frame_index": pa.array(np.arange(n), pa.int64()),
        "episode_index": pa.array([ep] * n, pa.int64()),
        "index": pa.array(start + np.arange(n), pa.int64()),
        "task_index": pa.array([ep] * n, pa.int64()),
    })


def features():
    names14 = {"motors": ["lx", "ly", "lz", "lroll", "lpitch", "lyaw", "lgrip",
                          "rx", "ry", "rz", "rroll", "rpitch", "ryaw", "rgrip"]}
    vid = {"video.fps": FPS, "video.height": H, "video.width": W, "video.codec": "h264",
           "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "has_audio": False}
    return {
        "observation.state": {"dtype": "float32", "shape": [14], "names": names14},
        "action": {"dtype": "float32", "shape": [14], "names": names14},
        "observation.images.cam_high": {"dtype": "video", "shape": [H, W, 3],
                                        "names": ["height", "width", "channels"], "info": vid},
        "observation.images.cam_left_wrist": {"dtype": "image", "shape": [H, W, 3],
                                              "names": ["height", "width", "channels"]},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def v21():
    d = ROOT / "lerobot_v21"
    (d / "meta").mkdir(parents=True, exist_ok=True)
    start = 0
    eps, tasks = [], []
    for ep, n in enumerate(LENGTHS):
        p = d / f"data/chunk-000/episode_{ep:06d}.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(frame_table(ep, n, start, False), p)
        write_video(d / f"videos/chunk-000/observation.images.cam_high/episode_{ep:06d}.mp4",
                    [frame(ep, i, "head") for i in range(n)])
        eps.append({"episode_index": ep, "tasks": [TASKS[ep]], "length": n})
        tasks.append({"task_index": ep, "task": TASKS[ep]})
        start += n
    info = {
        "codebase_version": "v2.1", "robot_type": "bimanual_test", "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS), "total_tasks": len(TASKS), "total_videos": len(LENGTHS),
        "total_chunks": 1, "chunks_size": 1000, "fps": FPS, "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": features(),
    }
    (d / "meta/info.json").write_text(json.dumps(info, indent=4))
    (d / "meta/episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    (d / "meta/tasks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in tasks))


def v30():
    d = ROOT / "lerobot_v30"
    (d / "meta/episodes/chunk-000").mkdir(parents=True, exist_ok=True)
    tables, rows, frames, start, t0 = [], [], [], 0, 0.0
    for ep, n in enumerate(LENGTHS):
        tables.append(frame_table(ep, n, start, True))
        frames += [frame(ep, i, "head") for i in range(n)]
        rows.append({
            "episode_index": ep, "tasks": [TASKS[ep]], "length": n,
            "data/chunk_index": 0, "data/file_index": 0,
            "dataset_from_index": start, "dataset_to_index": start + n,
            "videos/observation.images.cam_high/chunk_index": 0,
            "videos/observation.images.cam_high/file_index": 0,
            "videos/observation.images.cam_high/from_timestamp": t0,
            "videos/observation.images.cam_high/to_timestamp": t0 + n / FPS,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
        })
        start += n
        t0 += n / FPS
    p = d / "data/chunk-000/file-000.parquet"
    p.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.concat_tables(tables), p, row_group_size=7)  # row groups straddle episodes
    write_video(d / "videos/observation.images.cam_high/chunk-000/file-000.mp4", frames)
    pq.write_table(pa.Table.from_pylist(rows), d / "meta/episodes/chunk-000/file-000.parquet")
    import pandas as pd
    pd.DataFrame({"task_index": range(len(TASKS))}, index=pd.Index(TASKS, name="task")).to_parquet(d / "meta/tasks.parquet")
    info = {
        "codebase_version": "v3.0", "robot_type": "bimanual_test", "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS), "total_tasks": len(TASKS), "chunks_size": 1000,
        "data_files_size_in_mb": 100, "video_files_size_in_mb": 500, "fps": FPS,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features(),
    }
    (d / "meta/info.json").write_text(json.dumps(info, indent=4))


MAPPING = """# Robot mapping of the lerobot_v21 / lerobot_v30 fixtures (see tools/data/make_lerobot_fixtures.py).
source_kind = "robot"

[left]
column = "observation.state"
offset = 0
format = "xyz_rpy"
gripper = { column = "observation.state", index = 6, closed = "low", threshold = 0.03 }

[right]
column = "observation.state"
offset = 7
format = "xyz_rpy"
gripper = { column = "observation.state", index = 13, closed = "low", threshold = 0.03 }

[head_camera]
static_pose = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
convention = "ros_link"

[cameras]
head = "observation.images.cam_high"
left_wrist = "observation.images.cam_left_wrist"
"""


def expected():
    # OpenCV axes in ROS camera_link axes: x_cv = -y_link, y_cv = -z_link, z_cv = x_link.
    link_to_cv = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    head = (R.from_quat(HEAD_LINK[3:]) * R.from_matrix(link_to_cv))
    out = {"head_camera": HEAD_LINK[:3] + head.as_quat().tolist(), "episodes": []}
    for ep, n in enumerate(LENGTHS):
        s = state(ep, n).astype(np.float64)
        rows = []
        for side in (0, 7):
            q = R.from_euler("xyz", s[:, side + 3:side + 6]).as_quat()
            rows.append(np.concatenate([s[:, side:side + 3], q], 1).tolist())
        grip = np.stack([(s[:, 6] < 0.03), (s[:, 13] < 0.03)], 1).astype(float).tolist()
        out["episodes"].append({
            "length": n, "task": TASKS[ep], "left": rows[0], "right": rows[1], "gripper": grip,
            "head_colour": [frame(ep, i, "head")[0, 0].tolist() for i in range(n)],
            "left_colour": [frame(ep, i, "left")[0, 0].tolist() for i in range(n)],
        })
    (ROOT / "lerobot_expected.json").write_text(json.dumps(out, indent=1))
    (ROOT / "robot_mapping.toml").write_text(MAPPING)


if __name__ == "__main__":
    v21()
    v30()
    expected()
    print("wrote", ROOT)
