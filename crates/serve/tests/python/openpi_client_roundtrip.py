"""Drives a bridgevla server with openpi's own client package (openpi-client), unchanged.

Usage: python openpi_client_roundtrip.py HOST PORT
Prints one JSON line describing what came back; the Rust test checks it.
"""
import json
import sys

import numpy as np
from openpi_client import websocket_client_policy

host, port = sys.argv[1], int(sys.argv[2])
policy = websocket_client_policy.WebsocketClientPolicy(host=host, port=port)
meta = policy.get_server_metadata()

head = np.zeros((8, 6, 3), dtype=np.uint8)
head[0, 0, 0] = 200
obs = {
    "observation/images/head": head,
    "observation/eef_pose/left": np.array([0.3, 0.2, 0.9, 0.0, 0.0, 0.0, 1.0], dtype=np.float32),
    "observation/eef_pose/right": np.array([-0.3, 0.2, 0.9, 0.0, 0.0, 0.0, 1.0], dtype=np.float64),
    "prompt": "open the microwave door 5",
    "return_wrist3d": True,
}
out = policy.infer(obs)
print(json.dumps({
    "metadata_horizon": int(meta["horizon"]),
    "keys": sorted(out.keys()),
    "actions_shape": list(out["actions"].shape),
    "actions_dtype": out["actions"].dtype.str,
    "first": float(out["actions"][0, 0]),
    "gripper_row0": out["actions"][0, 12:].tolist(),
    "target_shape": list(out["eef_target/left"].shape),
    "wrist3d_shape": list(out["wrist3d"].shape),
    "infer_ms": float(out["server_timing"]["infer_ms"]),
}))
