"""LeRobot's ACT behind openpi's websocket protocol, so that `bridgevla eval --server ws://HOST:PORT` runs it in
our simulator through the same chunk execution as our own checkpoints.

Per query: the request's poses (`observation/eef_pose/left|right`, xyz + quaternion xyzw) and grippers
(`observation/gripper`) make ACT's `observation.state` exactly as `export_act_dataset.py` made it for training,
its views (`observation/images/<view>`, uint8 H×W×3) the image features the checkpoint was trained on. ACT's
chunk of absolute end-effector targets is turned into bridgevla's reply layout: `eef6d` (k×12, each target
relative to the pose of the query, x y z roll pitch yaw with extrinsic x-y-z Euler angles, SPEC §2),
`gripper` (k×2, ACT's raw outputs; 1 = closed) and `actions` (k×14).

The serving loop is `tools/serve/openpi_style_server.py`'s (openpi's `WebsocketPolicyServer` behaviour).

    python tools/act/act_server.py --checkpoint runs/act/checkpoints/last/pretrained_model --port 8002
    bridgevla eval --server ws://127.0.0.1:8002 --tasks aloha_transfer_cube --trials 20 --execute-steps 100

Prints `listening PORT` once bound (`--port 0` lets the OS pick).
"""

import argparse
import asyncio
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "serve"))
from export_act_dataset import rotation_from_6d, state_vector  # noqa: E402
from openpi_style_server import serve  # noqa: E402


def pose_matrix(pose_xyzw: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(pose_xyzw[3:]).as_matrix()
    m[:3, 3] = pose_xyzw[:3]
    return m


def relative_eef6d(current: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """`(W[t])⁻¹ · target` as x y z roll pitch yaw for each target (xyz + rot6d rows)."""
    inv = np.linalg.inv(pose_matrix(current))
    out = np.empty((len(targets), 6))
    for i, t in enumerate(targets):
        m = np.eye(4)
        m[:3, :3] = rotation_from_6d(t[3:9])
        m[:3, 3] = t[:3]
        rel = inv @ m
        out[i, :3] = rel[:3, 3]
        out[i, 3:] = Rotation.from_matrix(rel[:3, :3]).as_euler("xyz")
    return out


class ActPolicy:
    def __init__(self, checkpoint: Path, device: str):
        from lerobot.policies.act.modeling_act import ACTPolicy
        from lerobot.policies.factory import make_pre_post_processors

        self.policy = ACTPolicy.from_pretrained(str(checkpoint))
        self.policy.to(device)
        self.policy.eval()
        self.pre, self.post = make_pre_post_processors(
            self.policy.config,
            pretrained_path=str(checkpoint),
            preprocessor_overrides={"device_processor": {"device": device}},
        )
        self.image_keys = list(self.policy.config.image_features)
        self.horizon = self.policy.config.chunk_size

    def infer(self, obs: dict) -> dict:
        def need(key):
            if key not in obs:
                raise KeyError(f"the request has no `{key}` (ACT needs the poses, grippers and views)")
            return np.asarray(obs[key])

        left = need("observation/eef_pose/left").astype(np.float64)
        right = need("observation/eef_pose/right").astype(np.float64)
        gripper = need("observation/gripper").astype(np.float64)
        batch = {"observation.state": torch.from_numpy(state_vector(left, right, gripper)), "task": obs.get("prompt", "")}
        for key in self.image_keys:
            view = need("observation/images/" + key.removeprefix("observation.images."))
            if view.ndim != 3 or view.shape[2] != 3:
                raise ValueError(f"observation/images/{key}: expected H×W×3 uint8, got shape {view.shape}")
            batch[key] = torch.from_numpy(np.ascontiguousarray(view)).permute(2, 0, 1).float() / 255.0
        batch = self.pre(batch)
        with torch.inference_mode():
            chunk = self.policy.predict_action_chunk(batch)
        chunk = self.post(chunk)[0].numpy().astype(np.float64)
        eef6d = np.concatenate([relative_eef6d(left, chunk[:, 0:9]), relative_eef6d(right, chunk[:, 9:18])], axis=1)
        grip = chunk[:, 18:20]
        return {
            "actions": np.concatenate([eef6d, grip], axis=1).astype(np.float32),
            "eef6d": eef6d.astype(np.float32),
            "gripper": grip.astype(np.float32),
        }


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="a `pretrained_model` folder lerobot-train saved")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8002)
    ap.add_argument("--fps", type=float, default=50.0, help="the rate of ACT's chunk steps (the dataset's fps)")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    policy = ActPolicy(args.checkpoint, args.device)
    await serve(policy, {"model": "lerobot-act", "horizon": policy.horizon, "action_hz": args.fps}, args.host, args.port)


if __name__ == "__main__":
    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        sys.exit(0)
