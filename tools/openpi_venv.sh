#!/usr/bin/env bash
# Creates tools/.venv-openpi with the pinned openpi-client (tools/requirements-openpi.txt) for the remote
# backend's tests (policy/tests/remote_backend.rs). `.ci/run` runs it before `cargo test`; a no-op when the
# pins are already installed. Needs python3 with the venv module (Debian: python3-venv) and PyPI.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=tools/.venv-openpi
if [[ ! -x "$VENV/bin/python" ]]; then
    python3 -m venv "$VENV" || {
        echo "openpi_venv: FAIL: python3 -m venv failed; install the venv module (Debian: apt-get install python3-venv)" >&2
        exit 2
    }
fi
"$VENV/bin/pip" install --quiet --disable-pip-version-check -r tools/requirements-openpi.txt
"$VENV/bin/python" -c 'import openpi_client.msgpack_numpy, openpi_client.websocket_client_policy, websockets; print("openpi_venv: ok,", "openpi-client", __import__("importlib.metadata").metadata.version("openpi-client"), "websockets", websockets.__version__)'
