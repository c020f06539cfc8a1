#!/usr/bin/env python3
"""Reference for the extraction benchmark: NumPy + h5py, one sample per `__getitem__` call, the
way a PyTorch Dataset over EgoDex files is usually written. Also writes the benchmark files.

  python3 tools/data/bench_extraction.py make DIR [--files 20 --frames 600]   # synthetic EgoDex
  python3 tools/data/bench_extraction.py run DIR [--horizon 16]               # prints JSON

Each sample (file, t): read frames t..t+k of camera, leftHand, rightHand (h5py slices, file
handles kept open), and compute wrist3d (k x 6) and eef6d (k x 12, scipy as_euler("xyz")) with
hold-last padding -- the same work `cargo bench -p bridgevla-data --bench data` times in Rust.
"""

import argparse
import json
import pathlib
import time

import h5py
import numpy as np
from scipy.spatial.transform import Rotation as R


def make(d, files, frames):
    d = pathlib.Path(d) / "task"
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(files):
        t = np.arange(frames) / 30.0
        def track(off):
            m = np.tile(np.eye(4), (frames, 1, 1))
            m[:, :3, :3] = R.from_rotvec(np.stack([0.3 * np.sin(t + off), 0.2 * t, 0.1 + 0 * t], 1)).as_matrix()
            m[:, :3, 3] = np.stack([0.1 * np.sin(t + off), 0.05 * t, 0.5 + 0.02 * np.cos(2 * t)], 1) + rng.normal(scale=1e-3, size=(frames, 3))
            return m
        with h5py.File(d / f"{i}.hdf5", "w") as f:
            f["transforms/camera"] = track(0.0)
            f["transforms/leftHand"] = track(1.0)
            f["transforms/rightHand"] = track(2.0)
            f["camera/intrinsic"] = np.array([[736.6, 0, 960], [0, 736.6, 540], [0, 0, 1.0]])
            f.attrs["llm_description"] = "benchmark"


class EgoDexActions:
    """A per-sample dataset: __getitem__(i) -> (wrist3d, eef6d, is_pad)."""

    def __init__(self, root, k):
        self.files = sorted(pathlib.Path(root).rglob("*.hdf5"))
        self.h5 = [h5py.File(p, "r") for p in self.files]
        self.k = k
        self.index = [(fi, t) for fi, f in enumerate(self.h5) for t in range(f["transforms/camera"].shape[0])]

    def __len__(self):
        return len(self.index)

    def __getitem__(self, i):
        fi, t = self.index[i]
        f = self.h5[fi]
        n = len(f["transforms/camera"])
        end = min(t + self.k + 1, n)
        cam = f["transforms/camera"][t]
        hands = [f["transforms/leftHand"][t:end], f["transforms/rightHand"][t:end]]
        steps = np.minimum(np.arange(1, self.k + 1), end - t - 1)
        cam_inv = np.linalg.inv(cam)
        w3 = np.zeros((self.k, 6))
        e6 = np.zeros((self.k, 12))
        for s, h in enumerate(hands):
            p = np.einsum("ij,njk->nik", cam_inv, h)[:, :3, 3]
            w3[:, 3 * s:3 * s + 3] = p[steps] - p[0]
            rel = np.einsum("ij,njk->nik", np.linalg.inv(h[0]), h[steps])
            e6[:, 6 * s:6 * s + 3] = rel[:, :3, 3]
            e6[:, 6 * s + 3:6 * s + 6] = R.from_matrix(rel[:, :3, :3]).as_euler("xyz")
        is_pad = t + np.arange(1, self.k + 1) >= n
        return w3, e6, is_pad


class Preloaded(EgoDexActions):
    """The same, with every file's transforms read into memory first (a stronger baseline)."""

    def __init__(self, root, k):
        super().__init__(root, k)
        self.h5 = [{key: f[key][()] for key in ("transforms/camera", "transforms/leftHand", "transforms/rightHand")} for f in self.h5]


def run(d, k):
    for name, cls in (("numpy+h5py per-sample", EgoDexActions), ("numpy preloaded per-sample", Preloaded)):
        t0 = time.perf_counter()
        ds = cls(d, k)
        for i in range(len(ds)):
            ds[i]
        dt = time.perf_counter() - t0
        print(json.dumps({"impl": name, "samples": len(ds), "seconds": dt, "samples_per_s": len(ds) / dt}))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("cmd", choices=["make", "run"])
    ap.add_argument("dir")
    ap.add_argument("--files", type=int, default=20)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--horizon", type=int, default=16)
    a = ap.parse_args()
    make(a.dir, a.files, a.frames) if a.cmd == "make" else run(a.dir, a.horizon)
