#!/usr/bin/env python3
"""Checks a LeRobot v3.0 dataset the way Python readers see it: pyarrow for the parquet files, ffprobe for videos.

An independent reader of what hvla's recorder writes (daemon/tests/recorder.rs runs it): the data files' arrow
schema against meta/info.json (fixed-size float32 lists for vectors, scalars for shape [1]), the pandas index
metadata of meta/tasks.parquet (LeRobot resolves task strings through it), the episodes parquet's columns and
ranges, timestamps = frame_index / fps, and per video: frame count = rows, constant frame rate from 0.

    python3 tools/check_lerobot_dataset.py DIR [--expect-episodes N]

Prints one line per problem and exits 1, or prints "ok: ..." and exits 0. Needs pyarrow (pip install pyarrow) and
ffprobe (apt install ffmpeg).
"""

import argparse
import json
import pathlib
import struct
import subprocess
import sys

import pyarrow as pa
import pyarrow.parquet as pq


def ffprobe(path):
    out = subprocess.run(
        ["ffprobe", "-v", "error", "-select_streams", "v:0", "-count_frames", "-show_entries",
         "stream=nb_read_frames,r_frame_rate,width,height,codec_name", "-of", "json", str(path)],
        check=True, capture_output=True, text=True).stdout
    stream = json.loads(out)["streams"][0]
    pts = subprocess.run(
        ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "packet=pts_time", "-of", "csv=p=0",
         str(path)], check=True, capture_output=True, text=True).stdout
    times = sorted(float(x.strip().rstrip(",")) for x in pts.split() if x.strip())
    return stream, times


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=pathlib.Path)
    ap.add_argument("--expect-episodes", type=int)
    args = ap.parse_args()
    root = args.root
    problems = []
    info = json.loads((root / "meta/info.json").read_text())
    fps = info["fps"]
    features = info["features"]
    if info.get("codebase_version") != "v3.0":
        problems.append(f"codebase_version {info.get('codebase_version')!r}")

    tasks_table = pq.read_table(root / "meta/tasks.parquet")
    pandas_meta = json.loads(tasks_table.schema.metadata[b"pandas"])
    if pandas_meta.get("index_columns") != ["task"]:
        problems.append(f"tasks.parquet: pandas index_columns {pandas_meta.get('index_columns')}, expected ['task']")
    tasks = dict(zip(tasks_table.column("task_index").to_pylist(), tasks_table.column("task").to_pylist()))
    try:  # optional: the index the way LeRobot reads it (pandas is not in tools/requirements-dataset.txt)
        import pandas  # noqa: F401
    except ImportError:
        pandas = None
    if pandas is not None:
        df = pq.read_table(root / "meta/tasks.parquet").to_pandas()
        if df.index.name != "task":
            problems.append(f"tasks.parquet: pandas index is {df.index.name!r}, expected 'task'")

    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    if args.expect_episodes is not None and len(episodes) != args.expect_episodes:
        problems.append(f"{len(episodes)} episodes, expected {args.expect_episodes}")
    if info["total_episodes"] != len(episodes):
        problems.append(f"info total_episodes {info['total_episodes']} vs {len(episodes)} rows in meta/episodes")
    video_keys = [k for k, f in features.items() if f["dtype"] == "video"]
    frames_total = 0
    for i, ep in enumerate(episodes):
        e = ep["episode_index"]
        if e != i:
            problems.append(f"episode row {i} has index {e}")
        if ep["dataset_from_index"] != frames_total:
            problems.append(f"episode {e}: dataset_from_index {ep['dataset_from_index']} vs {frames_total}")
        data_rel = info["data_path"].format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])
        table = pq.read_table(root / data_rel)
        if table.num_rows != ep["length"]:
            problems.append(f"episode {e}: {data_rel} has {table.num_rows} rows, length {ep['length']}")
        for key, f in features.items():
            if f["dtype"] == "video":
                continue
            if key not in table.column_names:
                problems.append(f"episode {e}: column {key} missing")
                continue
            t = table.schema.field(key).type
            shape = f["shape"][0]
            want = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}.get(f["dtype"])
            if shape == 1:
                ok = t == want
            else:
                ok = pa.types.is_fixed_size_list(t) and t.list_size == shape and t.value_type == want
            if not ok:
                problems.append(f"episode {e}: column {key} is {t}, info.json says {f['dtype']} {f['shape']}")
        fi = table.column("frame_index").to_pylist()
        ts = table.column("timestamp").to_pylist()
        # float32 as LeRobot stores it: round k / fps through a 4-byte float.
        want = [struct.unpack("f", struct.pack("f", k / fps))[0] for k in range(len(fi))]
        if fi != list(range(len(fi))):
            problems.append(f"episode {e}: frame_index is not 0..{len(fi) - 1}")
        if ts != want:
            problems.append(f"episode {e}: timestamp != frame_index / fps")
        idx = table.column("index").to_pylist()
        if idx != list(range(frames_total, frames_total + len(idx))):
            problems.append(f"episode {e}: index not contiguous from {frames_total}")
        for t in set(table.column("task_index").to_pylist()):
            if t not in tasks:
                problems.append(f"episode {e}: task_index {t} not in tasks.parquet")
        frames_total += table.num_rows
        for key in video_keys:
            rel = info["video_path"].format(video_key=key, chunk_index=ep[f"videos/{key}/chunk_index"],
                                            file_index=ep[f"videos/{key}/file_index"])
            stream, times = ffprobe(root / rel)
            n = int(stream["nb_read_frames"])
            if n != ep["length"]:
                problems.append(f"episode {e}: {rel} has {n} frames for {ep['length']} rows")
            num, den = (int(x) for x in stream["r_frame_rate"].split("/"))
            if num != fps * den:
                problems.append(f"episode {e}: {rel} frame rate {stream['r_frame_rate']}, expected {fps}")
            bad = [(k, t) for k, t in enumerate(times) if abs(t - k / fps) > 1e-4]
            if bad:
                problems.append(f"episode {e}: {rel} not CFR from 0: frame {bad[0][0]} at {bad[0][1]}")
    if info["total_frames"] != frames_total:
        problems.append(f"info total_frames {info['total_frames']} vs {frames_total}")
    stats = json.loads((root / "meta/stats.json").read_text())
    for key in features:
        s = stats.get(key)
        if s is None:
            problems.append(f"stats.json: no {key}")
            continue
        for name in ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"]:
            if name not in s:
                problems.append(f"stats.json: {key} has no {name}")
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        sys.exit(1)
    print(f"ok: {len(episodes)} episodes, {frames_total} frames, tasks {sorted(tasks.values())}, videos {video_keys}")


if __name__ == "__main__":
    main()
