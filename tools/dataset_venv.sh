#!/usr/bin/env bash
# Creates tools/.venv-dataset with pyarrow and h5py (tools/requirements-dataset.txt) for the dataset Python checks
# (daemon/tests/recorder.rs runs tools/check_lerobot_dataset.py with it). `.ci/run` runs it before `cargo test`; a
# no-op when the pins are already installed. Needs python3 with the venv module (Debian: python3-venv) and PyPI.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=tools/.venv-dataset
if [[ ! -x "$VENV/bin/python" ]]; then
    python3 -m venv "$VENV" || {
        echo "dataset_venv: FAIL: python3 -m venv failed; install the venv module (Debian: apt-get install python3-venv)" >&2
        exit 2
    }
fi
"$VENV/bin/pip" install --quiet --disable-pip-version-check -r tools/requirements-dataset.txt
"$VENV/bin/python" -c 'import pyarrow, h5py; print("dataset_venv: ok, pyarrow", pyarrow.__version__, "h5py", h5py.__version__)'
