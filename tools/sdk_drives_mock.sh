#!/usr/bin/env bash
# The official AgileX SDK drives `hvla mock` over socketcand (tools/sdk_drives_mock.py); `.ci/run` runs it.
#
# From the repository root: `tools/sdk_drives_mock.sh`. It creates tools/.venv if missing, installs the
# pinned tools/requirements.txt (piper_sdk 0.6.2, python-can 4.6.1; a no-op when they are there), builds
# the hvla binary (debug; set HVLA=path/to/hvla to use another one), and runs the check with a hard
# time limit. Exit status: the script's (0 = PASS); its last line is the PASS/FAIL summary.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=tools/.venv
if [[ ! -x "$VENV/bin/python" ]]; then
    python3 -m venv "$VENV" || {
        echo "sdk_drives_mock: FAIL: python3 -m venv failed; install the venv module (Debian: apt-get install python3-venv)" >&2
        exit 2
    }
fi
"$VENV/bin/pip" install --quiet --disable-pip-version-check -r tools/requirements.txt

HVLA="${HVLA:-}"
if [[ -z "$HVLA" ]]; then
    cargo build --locked -p hvla-daemon
    HVLA="${CARGO_TARGET_DIR:-target}/debug/hvla"
fi

# A healthy run takes about 5 s; the limit only catches a hang.
exec timeout 120 "$VENV/bin/python" tools/sdk_drives_mock.py --hvla "$HVLA"
