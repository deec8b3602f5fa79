#!/usr/bin/env python3
"""Loads an hvla-recorded dataset with LeRobot itself (0.6.1), offline: the real consumer's view of the files.

Not run in CI (LeRobot pulls in PyTorch). By hand:

    python3.12 -m venv /tmp/lerobot-venv && /tmp/lerobot-venv/bin/pip install -r tools/requirements-lerobot.txt
    HF_HUB_OFFLINE=1 /tmp/lerobot-venv/bin/python tools/lerobot_load.py DIR

Prints the frame and episode counts, each episode's task string, a 16-step action chunk (`delta_timestamps`) at an
episode's start and end (padded past the end, with `action_is_pad`), and the decoded video frame times.
"""

import argparse
import os
import pathlib

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=pathlib.Path)
    ap.add_argument("--repo-id", default="hvla/recorded")
    args = ap.parse_args()
    root = args.root.resolve()

    plain = LeRobotDataset(args.repo_id, root=root)
    fps = plain.fps
    print(f"episodes {plain.num_episodes}, frames {plain.num_frames}, fps {fps}")
    print("features:", ", ".join(sorted(plain.features)))
    camera_keys = plain.meta.camera_keys
    for ep in range(plain.num_episodes):
        start = int(plain.meta.episodes[ep]["dataset_from_index"])
        item = plain[start]
        print(f"episode {ep}: task {item['task']!r}, state {tuple(item['observation.state'].shape)}")

    chunk = [k / fps for k in range(16)]
    deltas = {"action": chunk}
    for key in camera_keys:
        deltas[key] = [0.0]
    chunked = LeRobotDataset(args.repo_id, root=root, delta_timestamps=deltas)
    last_ep_end = int(chunked.meta.episodes[0]["dataset_to_index"]) - 1
    for name, i in [("first frame", 0), ("last frame of episode 0", last_ep_end)]:
        item = chunked[i]
        pad = item["action_is_pad"].tolist()
        print(f"{name}: action chunk {tuple(item['action'].shape)}, padded steps {sum(pad)} of {len(pad)}")
        for key in camera_keys:
            print(f"  {key}: frame {tuple(item[key].shape)} at timestamp {float(item['timestamp']):.4f} s")
    print("decoded frame times ok (LeRobot checks them against the timestamps within 1e-4 s)")


if __name__ == "__main__":
    main()
