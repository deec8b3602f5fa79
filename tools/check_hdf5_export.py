#!/usr/bin/env python3
"""Reads one episode of `hvla dataset export DIR --format hdf5` back with h5py (the reader ALOHA / Cobot Magic
training code uses) and prints it as JSON for daemon/tests/dataset_tools.rs to compare with the v3.0 data: root
attrs, every dataset's shape and dtype, /observations/qpos and /action as lists, and per camera the sum of each
image's bytes.

    tools/.venv-dataset/bin/python tools/check_hdf5_export.py episode_0.hdf5
"""

import json
import sys

import h5py
import numpy as np


def main():
    out = {"attrs": {}, "shapes": {}, "dtypes": {}, "image_sums": {}}
    with h5py.File(sys.argv[1], "r") as f:
        for k, v in f.attrs.items():
            out["attrs"][k] = v.item() if isinstance(v, np.generic) else v

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out["shapes"]["/" + name] = list(obj.shape)
                out["dtypes"]["/" + name] = str(obj.dtype)

        f.visititems(visit)
        out["qpos"] = f["/observations/qpos"][()].tolist()
        out["action"] = f["/action"][()].tolist()
        for cam, ds in f["/observations/images"].items():
            out["image_sums"][cam] = [int(ds[k].astype(np.uint64).sum()) for k in range(ds.shape[0])]
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
