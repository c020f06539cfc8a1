#!/usr/bin/env python3
"""Writes the synthetic EgoDex fixtures of crates/data/tests and their expected actions.

Run by hand (numpy, scipy, h5py):  python3 tools/data/make_egodex_fixture.py
Outputs, under crates/data/tests/fixtures/egodex/:
  part1/fold_towel/0.hdf5   reversible task, `which_llm_description` = "2", float64, confidences,
                            finger tips (hand closure), one frame with a low left-hand confidence
  part1/fold_towel/1.hdf5   plain task, float32 transforms, no confidences or finger tips
  expected.json             reference chunks computed here with numpy/scipy (SPEC section 2), and
                            the pixel where each frame's right wrist projects in the head camera

The reference is independent of the Rust code: it uses 4x4 matrices and scipy's
Rotation.as_euler("xyz") exactly as SPEC section 2 defines the components.
"""

import json
import pathlib

import h5py
import numpy as np
from scipy.spatial.transform import Rotation as R

ROOT = pathlib.Path(__file__).resolve().parents[2] / "crates/data/tests/fixtures/egodex"
N = 40
W, H = 64, 48
K = np.array([[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]])


def pose(xyz, rotvec):
    m = np.eye(4)
    m[:3, :3] = R.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = xyz
    return m


def tracks(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(N) / 30.0
    # Head camera: OpenCV axes, looking roughly along world +z, drifting and turning slowly.
    cam = np.stack([pose([0.05 * np.sin(ti), 0.02 * ti, 0.0], [0.02 * ti, 0.1 * np.sin(ti), 0.01]) for ti in t])
    # Wrists in front of the camera (z = 0.5 m), moving and rotating.
    left = np.stack([pose([-0.1 + 0.05 * np.sin(2 * ti), 0.05, 0.5 + 0.02 * ti], [0.3 * ti, 0.2, -0.1 * ti]) for ti in t])
    right = np.stack([pose([0.1 + 0.03 * ti, -0.02 * np.cos(3 * ti), 0.45], [0.1, -0.4 * ti, 0.2 * np.sin(ti)]) for ti in t])
    # A touch of rounding noise, as recorded matrices have (well within the 1e-3 tolerance).
    for m in (left, right):
        m[:, :3, :3] += rng.normal(scale=1e-6, size=(N, 3, 3))
    return cam, left, right


def chunk(cam, left, right, valid, t, k, gripper=None):
    """The SPEC section 2 components of frame t with horizon k, hold-last padding."""
    n = len(cam)
    cam_inv = np.linalg.inv(cam[t])
    w3, e6, gr, pad = [], [], [], []
    for i in range(1, k + 1):
        f = min(t + i, n - 1)
        pad.append(bool(t + i >= n or not valid[t] or not valid[f]))
        row3, row6 = [], []
        for W_ in (left, right):
            d = (cam_inv @ W_[f])[:3, 3] - (cam_inv @ W_[t])[:3, 3]
            row3 += d.tolist()
            rel = np.linalg.inv(W_[t]) @ W_[f]
            # Re-orthonormalize before scipy (it would otherwise project the noisy matrix itself).
            u, _, vt = np.linalg.svd(rel[:3, :3])
            row6 += rel[:3, 3].tolist() + R.from_matrix(u @ vt).as_euler("xyz").tolist()
        w3.append(row3)
        e6.append(row6)
        if gripper is not None:
            gr.append(gripper[f].tolist())
    return {"wrist3d": w3, "eef6d": e6, "gripper": gr if gripper is not None else None, "is_pad": pad}


def project(cam, wrist):
    p = (np.linalg.inv(cam) @ wrist)[:3, 3]
    uv = K @ (p / p[2])
    return [float(uv[0]), float(uv[1])]


def main():
    out = {"episodes": []}
    d = ROOT / "part1/fold_towel"
    d.mkdir(parents=True, exist_ok=True)
    for idx, dtype in [(0, np.float64), (1, np.float32)]:
        cam, left, right = tracks(idx)
        path = d / f"{idx}.hdf5"
        with h5py.File(path, "w") as f:
            f["transforms/camera"] = cam.astype(dtype)
            f["transforms/leftHand"] = left.astype(dtype)
            f["transforms/rightHand"] = right.astype(dtype)
            f["camera/intrinsic"] = K.astype(dtype)
            # Unused joints are present in real files; the reader must ignore them.
            f["transforms/hip"] = np.stack([np.eye(4)] * N).astype(dtype)
            valid = np.ones(N, bool)
            gripper = None
            if idx == 0:
                cl = np.full(N, 0.9, np.float32)
                cl[12] = 0.2
                valid[12] = False
                f["confidences/leftHand"] = cl
                f["confidences/rightHand"] = np.full(N, 0.8, np.float32)
                # Thumb and index tips: left hand closes from frame 20 (tips 1 cm apart), right stays open.
                gripper = np.zeros((N, 2))
                for side, hand in (("left", left), ("right", right)):
                    thumb = hand.copy()
                    index = hand.copy()
                    for i in range(N):
                        gap = 0.01 if (side == "left" and i >= 20) else 0.08
                        index[i, 0, 3] += gap
                        if side == "left":
                            gripper[i, 0] = 1.0 if i >= 20 else 0.0
                    f[f"transforms/{side}ThumbTip"] = thumb.astype(dtype)
                    f[f"transforms/{side}IndexFingerTip"] = index.astype(dtype)
                f.attrs["llm_type"] = "reversible"
                f.attrs["which_llm_description"] = "2"
                f.attrs["llm_description"] = "Fold the towel in half."
                f.attrs["llm_description2"] = "Unfold the towel."
            else:
                f.attrs["llm_type"] = "irreversible"
                f.attrs["llm_description"] = "Fold the towel in half."
        stored = [m.astype(dtype).astype(np.float64) for m in (cam, left, right)]
        cases = []
        for t, k in [(0, 4), (10, 4), (11, 3), (30, 16), (38, 4), (39, 2)]:
            c = chunk(*stored, valid, t, k, gripper)
            c.update({"frame": t, "horizon": k})
            cases.append(c)
        out["episodes"].append({
            "file": f"part1/fold_towel/{idx}.hdf5",
            "instruction": "Unfold the towel." if idx == 0 else "Fold the towel in half.",
            "frames": N,
            "cases": cases,
            "right_wrist_pixels": [project(stored[0][i], stored[2][i]) for i in range(N)],
        })
    out["intrinsics"] = {"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0, "width": W, "height": H}
    (ROOT / "expected.json").write_text(json.dumps(out, indent=1))
    print("wrote", ROOT)


if __name__ == "__main__":
    main()
