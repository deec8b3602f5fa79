#!/usr/bin/env python3
"""The control for the remote backend's tests: openpi-client's own WebsocketClientPolicy against tools/openpi_test_server.py.

If the real client gets the server's metadata, sends SPEC section 4 observations and reads replies
(cam_delta, joint_abs) and the server's text-frame error as its RuntimeError, then the server speaks
openpi's protocol, and what the Rust backend does against it is what it would do against openpi.

Usage: openpi_control_client.py --port PORT [--host 127.0.0.1]. Last line: `openpi_control_client: PASS`
or `openpi_control_client: FAIL: why` (exit status 1).
"""

import argparse
import sys

import numpy as np
from openpi_client import websocket_client_policy


def observation(obs_id, prompt):
    images = {
        "cam_high": np.full((480, 640, 3), 7, dtype=np.uint8),
        "cam_left_wrist": np.full((480, 640, 3), 9, dtype=np.uint8),
        "cam_right_wrist": np.zeros((480, 640, 3), dtype=np.uint8),
    }
    return {
        "obs_id": obs_id,
        "prompt": prompt,
        "state_cam": np.arange(14, dtype=np.float32) * 0.1,
        "joints": np.arange(14, dtype=np.float32) * 0.01,
        "images": images,
        "wrist_mask": np.array([1, 0], dtype=np.uint8),
    }


def check(cond, what):
    if not cond:
        raise AssertionError(what)


def run(host, port):
    policy = websocket_client_policy.WebsocketClientPolicy(host=host, port=port)
    meta = policy.get_server_metadata()
    check(meta.get("server") == "hvla openpi test server", f"metadata {meta!r}")

    reply = policy.infer(observation(1, "pick up the bottles"))
    check(reply["action_space"] == "cam_delta", f"action_space {reply['action_space']!r}")
    check(reply["actions"].dtype == np.float32 and reply["actions"].shape == (16, 14), "actions f32[16,14]")
    check(float(reply["action_hz"]) == 30.0, "action_hz 30")
    check(np.array_equal(reply["key_action"], np.arange(14, dtype=np.float32) * 0.1), "key_action echoes state_cam")
    echo = reply["echo"]
    check(echo["obs_id"] == 1 and echo["prompt"] == "pick up the bottles", f"echo {echo!r}")
    check(echo["image_mean"] == {"cam_high": 7.0, "cam_left_wrist": 9.0, "cam_right_wrist": 0.0}, "image means")
    check("infer_ms" in reply["server_timing"], "server_timing")

    reply = policy.infer(observation(2, "hvla-test:joint_abs"))
    check(reply["action_space"] == "joint_abs", "joint_abs")
    row = np.arange(14, dtype=np.float32) * 0.01
    row[6] = row[13] = 1.0
    check(np.array_equal(reply["actions"], np.tile(row, (16, 1))), "joint_abs rows = joints, grippers 1")

    try:
        policy.infer(observation(3, "hvla-test:text-error"))
    except RuntimeError as e:
        check("Error in inference server" in str(e) and "text-error mode" in str(e), f"error text {e}")
    else:
        raise AssertionError("text-error mode did not raise in the client")

    # The server closed that connection (1011), as openpi's does; a new client works again.
    policy = websocket_client_policy.WebsocketClientPolicy(host=host, port=port)
    check(policy.infer(observation(4, "again"))["echo"]["obs_id"] == 4, "a fresh client after the error")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, required=True)
    args = p.parse_args()
    try:
        run(args.host, args.port)
    except Exception as e:  # noqa: BLE001 - the summary line names whatever failed
        print(f"openpi_control_client: FAIL: {type(e).__name__}: {e}", flush=True)
        sys.exit(1)
    print("openpi_control_client: PASS", flush=True)


if __name__ == "__main__":
    main()
