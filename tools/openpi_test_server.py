#!/usr/bin/env python3
"""A policy server for the remote backend's tests, on the wire format of the real openpi-client package.

Built on `openpi_client.msgpack_numpy` (pack/unpack, the library's own NumPy extension) and the
`websockets` package openpi uses, and shaped like openpi's `WebsocketPolicyServer`: on connect it
sends its metadata as one binary frame; each binary request (a packed observation) gets one packed
reply; on an exception it sends the traceback as a text frame and closes with 1011. It checks every
observation against SPEC section 4's schema (keys, dtypes, shapes, a masked wrist image all zeros),
so a reply at all means the Rust encoder's bytes decoded as the schema says.

Modes (`--mode`, or per request: a prompt `hvla-test:<mode>` overrides it):
  normal              cam_delta: zero deltas, grippers 1, key_action = state_cam, plus an `echo` dict
                      (obs_id, prompt, per-image means, wrist_mask, state_cam, joints)
  joint_abs           joint_abs: every row = the observation's joints, grippers 1
  slow                sleeps --slow-s, then answers as normal
  oversized           a normal reply plus --oversize-bytes of padding
  text-error          raises: the traceback goes out as a text frame, then close 1011 (openpi's behaviour)
  malformed:<kind>    missing_key | wrong_dtype | wrong_shape | nan | bad_action_space | not_a_map |
                      not_msgpack | bad_ndarray | big_endian
  --exit-after N      the process exits (status 3) when request N+1 arrives, without answering:
                      a server crash or restart, seen from the client

Prints `LISTENING <port>` on stdout once bound (`--port 0` picks a free port). Bounded: it exits by
itself after --max-runtime-s, and with --exit-on-stdin-eof when its stdin closes (the test died).
Only binds to loopback unless --host says otherwise.
"""

import argparse
import asyncio
import importlib.metadata
import os
import sys
import threading
import time
import traceback

import numpy as np
import websockets
import websockets.asyncio.server as ws_server
import websockets.frames
from openpi_client import msgpack_numpy

CAMERAS = ("cam_high", "cam_left_wrist", "cam_right_wrist")
OBS_KEYS = {"obs_id", "prompt", "state_cam", "joints", "images", "wrist_mask"}


def check_array(name, value, dtype, shape):
    if not isinstance(value, np.ndarray):
        raise ValueError(f"observation schema: {name} is {type(value).__name__}, not a numpy array")
    if value.dtype != np.dtype(dtype) or value.shape != shape:
        raise ValueError(f"observation schema: {name} is {value.dtype.str}{list(value.shape)}, expected {dtype}{list(shape)}")


def check_observation(obs, image_hw):
    if not isinstance(obs, dict):
        raise ValueError(f"observation schema: not a dict but {type(obs).__name__}")
    keys = set(obs.keys())
    if keys != OBS_KEYS:
        raise ValueError(f"observation schema: keys {sorted(map(str, keys))}, expected {sorted(OBS_KEYS)}")
    if not isinstance(obs["obs_id"], int) or obs["obs_id"] < 0:
        raise ValueError(f"observation schema: obs_id is {obs['obs_id']!r}")
    if not isinstance(obs["prompt"], str):
        raise ValueError(f"observation schema: prompt is {type(obs['prompt']).__name__}")
    check_array("state_cam", obs["state_cam"], "<f4", (14,))
    check_array("joints", obs["joints"], "<f4", (14,))
    check_array("wrist_mask", obs["wrist_mask"], "|u1", (2,))
    if not set(obs["wrist_mask"].tolist()) <= {0, 1}:
        raise ValueError(f"observation schema: wrist_mask {obs['wrist_mask'].tolist()} is not 0/1")
    images = obs["images"]
    if not isinstance(images, dict) or set(images.keys()) != set(CAMERAS):
        raise ValueError(f"observation schema: images keys {sorted(images) if isinstance(images, dict) else images!r}")
    for cam in CAMERAS:
        check_array(f"images.{cam}", images[cam], "|u1", (image_hw[0], image_hw[1], 3))
    for i, cam in enumerate(CAMERAS[1:]):
        if obs["wrist_mask"][i] == 0 and images[cam].any():
            raise ValueError(f"observation schema: {cam} is masked out but not all zeros")


def normal_reply(obs, action_hz):
    actions = np.zeros((16, 14), dtype=np.float32)
    actions[:, 6] = 1.0
    actions[:, 13] = 1.0
    return {
        "actions": actions,
        "action_space": "cam_delta",
        "action_hz": action_hz,
        "key_action": obs["state_cam"].copy(),
        "echo": {
            "obs_id": obs["obs_id"],
            "prompt": obs["prompt"],
            "image_mean": {cam: float(obs["images"][cam].mean()) for cam in CAMERAS},
            "wrist_mask": obs["wrist_mask"].tolist(),
            "state_cam": obs["state_cam"].tolist(),
            "joints": obs["joints"].tolist(),
        },
    }


def malformed_reply(kind, obs, action_hz):
    reply = normal_reply(obs, action_hz)
    if kind == "missing_key":
        del reply["actions"]
    elif kind == "wrong_dtype":
        reply["actions"] = reply["actions"].astype(np.float64)
    elif kind == "wrong_shape":
        reply["actions"] = reply["actions"][:15]
    elif kind == "nan":
        reply["actions"][3, 5] = np.nan
    elif kind == "bad_action_space":
        reply["action_space"] = "joint_delta"
    elif kind == "not_a_map":
        return [1, 2, 3]
    elif kind == "bad_ndarray":
        # An array map whose data is short of its shape: what a buggy packer would send.
        return {"actions": {b"__ndarray__": True, b"data": b"\0" * 10, b"dtype": "<f4", b"shape": (16, 14)},
                "action_space": "cam_delta", "action_hz": action_hz}
    elif kind == "big_endian":
        reply["actions"] = reply["actions"].astype(">f4")
    else:
        raise ValueError(f"unknown malformed kind {kind!r}")
    return reply


class Server:
    def __init__(self, args):
        self.args = args
        self.requests = 0
        self.metadata = {
            "server": "hvla openpi test server",
            "openpi_client": importlib.metadata.version("openpi-client"),
            "mode": args.mode,
            "action_hz": args.action_hz,
        }

    async def handler(self, websocket):
        packer = msgpack_numpy.Packer()
        await websocket.send(packer.pack(self.metadata))
        while True:
            try:
                message = await websocket.recv()
                self.requests += 1
                if self.args.exit_after is not None and self.requests > self.args.exit_after:
                    print(f"exit-after: request {self.requests} arrived, exiting", file=sys.stderr, flush=True)
                    os._exit(3)
                start = time.monotonic()
                obs = msgpack_numpy.unpackb(message)
                check_observation(obs, self.args.image_hw)
                mode = self.args.mode
                if obs["prompt"].startswith("hvla-test:"):
                    mode = obs["prompt"][len("hvla-test:"):]
                if mode == "text-error":
                    raise RuntimeError("hvla test server: text-error mode, raised on purpose")
                if mode == "slow":
                    await asyncio.sleep(self.args.slow_s)
                if mode.startswith("malformed:"):
                    kind = mode.split(":", 1)[1]
                    if kind == "not_msgpack":
                        # A map header promising 5 entries, then one key: truncated msgpack.
                        await websocket.send(b"\x85\xa7actions")
                        continue
                    reply = malformed_reply(kind, obs, self.args.action_hz)
                elif mode == "joint_abs":
                    actions = np.tile(obs["joints"], (16, 1)).astype(np.float32)
                    actions[:, 6] = 1.0
                    actions[:, 13] = 1.0
                    reply = {"actions": actions, "action_space": "joint_abs", "action_hz": self.args.action_hz}
                elif mode in ("normal", "slow", "oversized"):
                    reply = normal_reply(obs, self.args.action_hz)
                    if mode == "oversized":
                        reply["padding"] = b"\0" * self.args.oversize_bytes
                else:
                    raise ValueError(f"unknown mode {mode!r}")
                if isinstance(reply, dict):
                    reply["server_timing"] = {"infer_ms": (time.monotonic() - start) * 1000}
                await websocket.send(packer.pack(reply))
            except websockets.ConnectionClosed:
                break
            except Exception:
                # As openpi's WebsocketPolicyServer: the traceback as text, then an internal-error close.
                await websocket.send(traceback.format_exc())
                await websocket.close(
                    code=websockets.frames.CloseCode.INTERNAL_ERROR,
                    reason="Internal server error. Traceback included in previous frame.",
                )
                break

    async def run(self):
        async with ws_server.serve(
            self.handler, self.args.host, self.args.port, compression=None, max_size=None
        ) as server:
            port = server.sockets[0].getsockname()[1]
            print(f"LISTENING {port}", flush=True)
            await asyncio.sleep(self.args.max_runtime_s)
        print("max runtime reached, exiting", file=sys.stderr, flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--mode", default="normal")
    p.add_argument("--action-hz", type=float, default=30.0)
    p.add_argument("--slow-s", type=float, default=2.0)
    p.add_argument("--oversize-bytes", type=int, default=2 << 20)
    p.add_argument("--exit-after", type=int, default=None)
    p.add_argument("--image-hw", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    p.add_argument("--max-runtime-s", type=float, default=120.0)
    p.add_argument("--exit-on-stdin-eof", action="store_true")
    args = p.parse_args()
    if args.exit_on_stdin_eof:
        def watch():
            sys.stdin.read()
            os._exit(0)
        threading.Thread(target=watch, daemon=True).start()
    asyncio.run(Server(args).run())


if __name__ == "__main__":
    main()
