"""An openpi-style Python policy server around a deliberately cheap policy, for `bridgevla bench serve`.

openpi itself is not on PyPI, so this re-implements the behaviour of its
`openpi.serving.websocket_policy_server.WebsocketPolicyServer` with the same building blocks it uses
(`websockets`' asyncio server without compression or a size limit, `openpi_client.msgpack_numpy`):

- on connect, send the metadata dict packed with msgpack-numpy;
- per message: unpack, time the synchronous `policy.infer(obs)` call (it runs on the event loop, as in
  openpi), add `server_timing = {"infer_ms", "prev_total_ms"}`, pack and send;
- on an exception: send the traceback as a text frame and close with 1011;
- `GET /healthz` answers 200.

The policy validates nothing and computes nothing: it sleeps `--infer-ms` (the Rust model's median time,
so both servers' model time is equal and the round trip minus `infer_ms` is pure server overhead) and
returns zero arrays in bridgevla's reply layout (`actions` k×14, `eef6d` k×12, `gripper` k×2), which the
Rust client requires.

Prints `listening PORT` on stdout once bound (with `--port 0` the OS picks the port).

    python tools/serve/openpi_style_server.py --port 8001 --infer-ms 10 --horizon 4
"""

import argparse
import asyncio
import http
import sys
import time
import traceback

import numpy as np
import websockets.asyncio.server as ws_server
import websockets.frames
from openpi_client import msgpack_numpy


class CheapPolicy:
    """Costs `infer_ms` of wall time and returns zero chunks of horizon k."""

    def __init__(self, infer_ms: float, horizon: int):
        self.seconds = infer_ms / 1000.0
        self.horizon = horizon

    def infer(self, obs: dict) -> dict:
        if self.seconds > 0:
            time.sleep(self.seconds)
        k = self.horizon
        return {
            "actions": np.zeros((k, 14), dtype=np.float32),
            "eef6d": np.zeros((k, 12), dtype=np.float32),
            "gripper": np.zeros((k, 2), dtype=np.float32),
        }


def make_handler(policy, metadata):
    async def handler(conn: ws_server.ServerConnection):
        packer = msgpack_numpy.Packer()
        await conn.send(packer.pack(metadata))
        last_cycle_s = None
        while True:
            try:
                cycle_start = time.monotonic()
                obs = msgpack_numpy.unpackb(await conn.recv())
                t0 = time.monotonic()
                reply = policy.infer(obs)
                infer_s = time.monotonic() - t0
                timing = {"infer_ms": infer_s * 1000.0}
                if last_cycle_s is not None:
                    timing["prev_total_ms"] = last_cycle_s * 1000.0
                reply["server_timing"] = timing
                await conn.send(packer.pack(reply))
                last_cycle_s = time.monotonic() - cycle_start
            except websockets.ConnectionClosed:
                return
            except Exception:
                await conn.send(traceback.format_exc())
                await conn.close(code=websockets.frames.CloseCode.INTERNAL_ERROR, reason="Internal server error")
                return

    return handler


def healthz(conn, request):
    if request.path == "/healthz":
        return conn.respond(http.HTTPStatus.OK, "OK\n")
    return None


async def serve(policy, metadata: dict, host: str, port: int) -> None:
    """Serves `policy.infer` until cancelled; prints `listening PORT` once bound."""
    async with ws_server.serve(
        make_handler(policy, metadata),
        host,
        port,
        compression=None,
        max_size=None,
        process_request=healthz,
    ) as server:
        print(f"listening {server.sockets[0].getsockname()[1]}", flush=True)
        await server.serve_forever()


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8001)
    ap.add_argument("--infer-ms", type=float, default=0.0)
    ap.add_argument("--horizon", type=int, default=4)
    args = ap.parse_args()
    policy = CheapPolicy(args.infer_ms, args.horizon)
    await serve(policy, {"model": "openpi-style-cheap", "horizon": args.horizon}, args.host, args.port)


if __name__ == "__main__":
    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        sys.exit(0)
