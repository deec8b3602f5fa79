#!/usr/bin/env python3
"""Reads a LeRobot v2.1 export (`hvla dataset export DIR --format v2.1 --out OUT`) back with pyarrow, independently
of hvla's Rust reader: the layout LeRobot 0.3 / the RoboCOIN toolkit load (ecosystem.md section 1.2).

Checks meta/info.json (codebase_version v2.1, totals, path templates), meta/tasks.jsonl, meta/episodes.jsonl,
meta/episodes_stats.jsonl (min/max/mean/std/count per feature, videos (3, 1, 1)), and per episode the data file
(every declared non-video feature present with its shape, FixedSizeList<float32, N> for vectors, length = rows,
frame_index 0.., timestamp = frame_index / fps within 1e-4, consecutive timestamps 1/fps apart) and the videos.
Prints one line per problem and exits 1, or prints a summary and `check_v21_export: ok`.

    tools/.venv-dataset/bin/python tools/check_v21_export.py OUT [--expect-episodes N] [--expect-frames N]
"""

import argparse
import json
import pathlib
import sys

import pyarrow as pa
import pyarrow.parquet as pq


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=pathlib.Path)
    ap.add_argument("--expect-episodes", type=int)
    ap.add_argument("--expect-frames", type=int)
    args = ap.parse_args()
    root = args.root
    problems = []
    info = json.loads((root / "meta/info.json").read_text())
    if info.get("codebase_version") != "v2.1":
        problems.append(f"info.json codebase_version is {info.get('codebase_version')!r}, expected 'v2.1'")
    fps = info["fps"]
    chunks_size = info["chunks_size"]
    feats = info["features"]
    video_keys = [k for k, f in feats.items() if f["dtype"] == "video"]
    for key in ["total_episodes", "total_frames", "total_tasks", "total_chunks", "total_videos", "data_path"]:
        if key not in info:
            problems.append(f"info.json has no {key}")
    read = lambda name: [json.loads(l) for l in (root / "meta" / name).read_text().splitlines() if l.strip()]
    tasks = read("tasks.jsonl")
    episodes = read("episodes.jsonl")
    stats = read("episodes_stats.jsonl")
    if [t["task_index"] for t in tasks] != list(range(len(tasks))):
        problems.append("tasks.jsonl task_index is not 0, 1, 2, ...")
    if len(tasks) != info["total_tasks"]:
        problems.append(f"tasks.jsonl has {len(tasks)} tasks, info.json says {info['total_tasks']}")
    if len(episodes) != info["total_episodes"]:
        problems.append(f"episodes.jsonl has {len(episodes)} episodes, info.json says {info['total_episodes']}")
    if args.expect_episodes is not None and len(episodes) != args.expect_episodes:
        problems.append(f"{len(episodes)} episodes, expected {args.expect_episodes}")
    if info["total_videos"] != len(episodes) * len(video_keys):
        problems.append(f"total_videos {info['total_videos']} != episodes x cameras")
    task_names = {t["task"] for t in tasks}
    total = 0
    for ep, st in zip(episodes, stats):
        e = ep["episode_index"]
        if st["episode_index"] != e:
            problems.append(f"episodes_stats.jsonl row for {st['episode_index']} where episode {e} is")
        for t in ep["tasks"]:
            if t not in task_names:
                problems.append(f"episode {e}: task {t!r} is not in tasks.jsonl")
        chunk = e // chunks_size
        path = root / info["data_path"].format(episode_chunk=chunk, episode_index=e)
        table = pq.read_table(path)
        n = table.num_rows
        total += n
        if n != ep["length"]:
            problems.append(f"episode {e}: {n} rows, episodes.jsonl says {ep['length']}")
        for key, f in feats.items():
            if f["dtype"] == "video":
                vpath = root / info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=e)
                if not vpath.is_file():
                    problems.append(f"episode {e}: {vpath} is missing")
            elif key not in table.column_names:
                problems.append(f"episode {e}: no column {key}")
            else:
                typ = table.schema.field(key).type
                dim = f["shape"][0]
                if dim > 1 and not (pa.types.is_fixed_size_list(typ) and typ.list_size == dim):
                    problems.append(f"episode {e}: {key} is {typ}, expected a fixed-size list of {dim}")
            s = st["stats"].get(key)
            if s is None or sorted(s) != ["count", "max", "mean", "min", "std"]:
                problems.append(f"episode {e}: episodes_stats has {sorted(s) if s else None} for {key}")
            elif f["dtype"] == "video" and len(s["mean"]) != 3:
                problems.append(f"episode {e}: video stats of {key} are not (3, 1, 1)")
            elif f["dtype"] != "video" and s["count"] != [n]:
                problems.append(f"episode {e}: stats count of {key} is {s['count']}, expected [{n}]")
        fi = table.column("frame_index").to_pylist()
        ts = table.column("timestamp").to_pylist()
        if fi != list(range(n)):
            problems.append(f"episode {e}: frame_index is not 0..{n - 1}")
        if any(abs(t - i / fps) > 1e-4 for t, i in zip(ts, fi)):
            problems.append(f"episode {e}: timestamp != frame_index / fps")
        if any(abs((b - a) - 1 / fps) > 1e-4 for a, b in zip(ts, ts[1:])):
            problems.append(f"episode {e}: consecutive timestamps are not 1/fps apart")
    if total != info["total_frames"]:
        problems.append(f"{total} rows in all, info.json total_frames {info['total_frames']}")
    if args.expect_frames is not None and total != args.expect_frames:
        problems.append(f"{total} frames, expected {args.expect_frames}")
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        sys.exit(1)
    print(f"{len(episodes)} episodes, {total} frames, {len(tasks)} tasks, videos {video_keys}")
    print("check_v21_export: ok")


if __name__ == "__main__":
    main()
