#!/usr/bin/env python3
"""Loads a LeRobot v2.1 export of an hvla dataset (`hvla dataset export DIR --format v2.1 --out OUT`) with LeRobot
0.3.3 itself, offline: the loader the RoboCOIN toolkit (a LeRobot 0.3.4 fork) shares.

Not run in CI (LeRobot pulls in PyTorch). By hand:

    python3.11 -m venv /tmp/lerobot-v21 && /tmp/lerobot-v21/bin/pip install -r tools/requirements-lerobot-v21.txt
    HF_HUB_OFFLINE=1 /tmp/lerobot-v21/bin/python tools/lerobot_v21_load.py OUT

Prints the version LeRobot read, frame / episode counts, each episode's task, the keys and shapes of a frame, the
global stats LeRobot aggregated from episodes_stats.jsonl, and the decoded video frame times of a few frames;
the last line is `lerobot_v21_load: ok`.
"""

import argparse
import os
import pathlib

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import lerobot  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=pathlib.Path)
    ap.add_argument("--repo-id", default="hvla/exported-v21")
    args = ap.parse_args()
    root = args.root.resolve()

    ds = LeRobotDataset(args.repo_id, root=root)
    meta = ds.meta
    print(f"lerobot {getattr(lerobot, '__version__', '?')}, dataset codebase_version {meta.info['codebase_version']}")
    print(f"frames {ds.num_frames}, episodes {ds.num_episodes}, fps {ds.fps}, robot_type {meta.robot_type}")
    for e, ep in meta.episodes.items():
        print(f"episode {e}: length {ep['length']}, tasks {ep['tasks']}")
    first = ds[0]
    for key, value in first.items():
        shape = tuple(value.shape) if hasattr(value, "shape") else value
        print(f"  frame 0 {key}: {shape}")
    print(f"stats observation.state mean[0:3] {meta.stats['observation.state']['mean'][:3]}")
    cam = [k for k in meta.video_keys]
    for idx in [0, ds.num_frames // 2, ds.num_frames - 1]:
        item = ds[idx]
        print(
            f"frame {idx}: episode {int(item['episode_index'])} frame_index {int(item['frame_index'])} "
            f"timestamp {float(item['timestamp']):.4f} task {item['task']!r} "
            + " ".join(f"{k} {tuple(item[k].shape)} mean {float(item[k].mean()):.3f}" for k in cam)
        )
    print("lerobot_v21_load: ok")


if __name__ == "__main__":
    main()
