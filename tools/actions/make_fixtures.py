#!/usr/bin/env python3
"""Reference values for bridgevla-actions, from NumPy/SciPy (an implementation independent of nalgebra).

Run by hand (not by CI) after changing a convention:
    pip install numpy scipy
    python3 tools/actions/make_fixtures.py
It writes crates/actions/tests/fixtures/reference.json, which crates/actions/tests/reference.rs compares
against at 1e-6 (f64). Conventions are SPEC §1-§3: poses are camera/wrist-to-world 4x4 matrices; wrist3d is
t(T_wc[t]^-1 W[t+i]) - t(T_wc[t]^-1 W[t]); eef6d is W[t]^-1 W[t+i] as xyz + scipy's as_euler("xyz")
(extrinsic, R = Rz(yaw) Ry(pitch) Rx(roll)); frames past the end hold the last pose and are padded.
"""
import json
import pathlib

import numpy as np
from scipy.spatial.transform import Rotation as R
from scipy.spatial.transform import Slerp

OUT = pathlib.Path(__file__).resolve().parents[2] / "crates/actions/tests/fixtures/reference.json"
rng = np.random.default_rng(20261212)


def pose(rot, t):
    m = np.eye(4)
    m[:3, :3] = rot.as_matrix()
    m[:3, 3] = t
    return m


def smooth_track(n, start, step_scale=0.02, rot_scale=0.05):
    """A wandering pose sequence: random-walk translation and rotation increments."""
    rot = R.from_rotvec(rng.normal(size=3))
    t = np.asarray(start, dtype=float)
    out = []
    for _ in range(n):
        out.append(pose(rot, t))
        rot = R.from_rotvec(rng.normal(scale=rot_scale, size=3)) * rot
        t = t + rng.normal(scale=step_scale, size=3)
    return out


def wrist3d(head, left, right, t, k):
    n = len(head)
    cinv = np.linalg.inv(head[t])
    rows = []
    for i in range(1, k + 1):
        f = min(t + i, n - 1)
        row = []
        for side in (left, right):
            row += list((cinv @ side[f])[:3, 3] - (cinv @ side[t])[:3, 3])
        rows.append(row)
    return rows


def eef6d(left, right, t, k):
    n = len(left)
    rows = []
    for i in range(1, k + 1):
        f = min(t + i, n - 1)
        row = []
        for side in (left, right):
            rel = np.linalg.inv(side[t]) @ side[f]
            row += list(rel[:3, 3]) + list(R.from_matrix(rel[:3, :3]).as_euler("xyz"))
        rows.append(row)
    return rows


def pad(n, t, k, valid):
    anchor = valid is None or valid[t]
    out = []
    for i in range(1, k + 1):
        f = t + i
        ok = anchor and f < n and (valid is None or valid[f])
        out.append(not ok)
    return out


def episode(name, head, left, right, gripper, valid, frames, k):
    n = len(head)
    chunks = []
    for t in frames:
        g = [list(gripper[min(t + i, n - 1)]) for i in range(1, k + 1)]
        chunks.append({
            "t": t, "k": k,
            "wrist3d": wrist3d(head, left, right, t, k),
            "eef6d": eef6d(left, right, t, k),
            "gripper": g,
            "is_pad": pad(n, t, k, valid),
        })
    flat = lambda ms: [list(m.reshape(-1)) for m in ms]
    return {
        "name": name, "head": flat(head), "left": flat(left), "right": flat(right),
        "gripper": [list(map(float, g)) for g in gripper], "valid": valid, "chunks": chunks,
    }


episodes = []

# 1. A static head camera and wandering wrists; chunks in the middle, near the end and at the last frame.
n = 20
head = [pose(R.from_euler("xyz", [-2.2, 0.1, 0.3]), [0.0, 0.2, 1.4])] * n
left, right = smooth_track(n, [0.3, 0.4, 0.8]), smooth_track(n, [-0.3, 0.4, 0.8])
grip = rng.integers(0, 2, size=(n, 2)).astype(float)
episodes.append(episode("static_head", head, left, right, grip, None, [0, 7, 16, 19], 5))

# 2. A moving head camera (a walking, turning human): wrist3d uses the camera frame at t for every step.
n = 15
head = smooth_track(n, [0.0, 0.0, 1.6], step_scale=0.05, rot_scale=0.15)
left, right = smooth_track(n, [0.3, 0.4, 1.0]), smooth_track(n, [-0.3, 0.4, 1.0])
grip = np.zeros((n, 2))
episodes.append(episode("moving_head", head, left, right, grip, None, [0, 5, 12], 4))

# 3. Relative rotations near gimbal lock (1e-3 rad away) and half turns about several axes.
base = R.from_euler("xyz", [0.4, -0.2, 1.1])
rels = [
    R.from_euler("xyz", [0.3, np.pi / 2 - 1e-3, -0.7]),
    R.from_euler("xyz", [-1.2, -np.pi / 2 + 1e-3, 2.0]),
    R.from_rotvec(np.pi * np.array([0.0, 0.0, 1.0])),
    R.from_rotvec(np.pi * np.array([1.0, 0.0, 0.0])),
    R.from_rotvec(np.pi * np.array([1.0, 1.0, 0.0]) / np.sqrt(2)),
    R.from_rotvec(np.pi * np.array([0.0, 1.0, 1.0]) / np.sqrt(2)),
    R.from_euler("xyz", [np.pi - 1e-4, 0.2, -np.pi + 1e-4]),
]
left = [pose(base, [0.2, 0.1, 0.9])] + [pose(base * r, [0.2 + 0.01 * j, 0.1, 0.9]) for j, r in enumerate(rels)]
right = [pose(base.inv(), [-0.2, 0.1, 0.9])] + [pose(base.inv() * r.inv(), [-0.2, 0.1 - 0.01 * j, 0.9])
                                                 for j, r in enumerate(rels)]
n = len(left)
head = [pose(R.from_euler("xyz", [-2.0, 0.0, 0.0]), [0.0, 0.0, 1.5])] * n
grip = np.ones((n, 2))
episodes.append(episode("gimbal_and_half_turns", head, left, right, grip, None, [0], len(rels)))

# 4. Unreliable frames (low wrist confidence): their steps are padded; an invalid anchor pads everything.
n = 12
head = smooth_track(n, [0.0, 0.0, 1.6], step_scale=0.03, rot_scale=0.1)
left, right = smooth_track(n, [0.3, 0.4, 1.0]), smooth_track(n, [-0.3, 0.4, 1.0])
valid = [True] * n
valid[3] = valid[4] = False
valid[9] = False
grip = rng.integers(0, 2, size=(n, 2)).astype(float)
episodes.append(episode("confidence_mask", head, left, right, grip, valid, [0, 2, 4, 8], 4))

# Euler angles of single rotations, including ones near (not at) gimbal lock.
euler = []
for rot in list(R.random(20, random_state=7)) + rels:
    euler.append({"matrix": list(rot.as_matrix().reshape(-1)), "rpy": list(rot.as_euler("xyz"))})

# Statistics pooled over the valid steps of the first episode's chunks, and over raw values split between
# three workers (to check merging).
ep = episodes[0]
w3 = [row for c in ep["chunks"] for row, p in zip(c["wrist3d"], c["is_pad"]) if not p]
w3 = np.array(w3)
workers = [rng.normal(loc=[0.0, 1.0, -2.0], scale=[0.1, 1.0, 3.0], size=(m, 3)) for m in (500, 37, 1200)]
allv = np.concatenate(workers)


def stats(x):
    return {"mean": list(x.mean(0)), "std": list(x.std(0)),
            "q01": list(np.quantile(x, 0.01, axis=0)), "q99": list(np.quantile(x, 0.99, axis=0))}


stats_ref = {
    "chunk_wrist3d": stats(w3),
    "workers": [w.tolist() for w in workers],
    "workers_stats": stats(allv),
}

# Quantile normalization and z-score with the worker statistics (as if they were a 3-D component).
s = stats_ref["workers_stats"]
x = allv[:10]
q01, q99, mu, sd = (np.array(s[k]) for k in ("q01", "q99", "mean", "std"))
norm_ref = {
    "x": x.tolist(),
    "quantile": (2 * (x - q01) / (q99 - q01 + 1e-6) - 1).tolist(),
    "zscore": ((x - mu) / (sd + 1e-6)).tolist(),
}

# Resampling 30 fps with jitter to 15 Hz: lerp translations, slerp rotations (scipy), nearest frame.
n = 31
ts = np.arange(n) / 30.0 + rng.uniform(-0.004, 0.004, size=n)
ts[0] = 0.0
src = smooth_track(n, [0.3, 0.4, 1.0], rot_scale=0.2)
hz = 15.0
steps = int(np.floor((ts[-1] - ts[0]) * hz + 1e-9)) + 1
new_t = ts[0] + np.arange(steps) / hz
slerp = Slerp(ts, R.from_matrix(np.array([m[:3, :3] for m in src])))
rots = slerp(np.clip(new_t, ts[0], ts[-1]))
trans = np.stack([np.interp(new_t, ts, [m[i, 3] for m in src]) for i in range(3)], axis=1)
idx = np.clip(np.searchsorted(ts, new_t, side="right") - 1, 0, n - 1)
alpha = np.where(idx + 1 < n, (new_t - ts[idx]) / (ts[np.minimum(idx + 1, n - 1)] - ts[idx]), 0.0)
nearest = np.where(alpha < 0.5, idx, idx + 1)
resample_ref = {
    "timestamps": ts.tolist(), "hz": hz,
    "poses": [list(m.reshape(-1)) for m in src],
    "out": [list(pose(r, t).reshape(-1)) for r, t in zip(rots, trans)],
    "source_frame": nearest.tolist(),
}

OUT.parent.mkdir(parents=True, exist_ok=True)
OUT.write_text(json.dumps({
    "generator": f"tools/actions/make_fixtures.py (numpy {np.__version__})",
    "episodes": episodes, "euler": euler, "stats": stats_ref, "normalize": norm_ref, "resample": resample_ref,
}))
print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")
