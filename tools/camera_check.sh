#!/usr/bin/env bash
# Manual check of the V4L2 camera driver on a machine with a UVC camera (no CI machine has one).
#
# From the repository root:
#   tools/camera_check.sh                         # list the cameras and their stable names
#   tools/camera_check.sh serial:AY3E5120024      # open by USB serial, capture 300 frames, judge
#   tools/camera_check.sh port:pci-0000:00:14.0-usb-0:3:1.0 --format yuyv --lock --frames 600
#
# Needs: libclang-dev (to build the `v4l` crate; installed here when root and missing), the user in
# the `video` group, optionally v4l-utils (v4l2-ctl, for the raw listing). Arguments after the selector
# go to `v4l_probe capture` (--frames N, --fps F, --min-fps F, --format mjpeg|yuyv, --lock, --timeout-ms MS,
# --jpeg OUT.jpg). It writes camera_check.jpg (one frame) and prints, per run: the modes offered, the
# one chosen, the measured fps, gaps and dropped frames, receive-time stamp fallbacks, stamp deltas and
# stamp age at delivery, exposure and white balance before and after the lock. The last line is PASS
# (fps within 3 % of the wanted rate, no gaps, every stamp the driver's) or FAIL: why; exit 0 / 1.
#
# Things to try by hand, and what each must print:
# - Unplug the camera mid-run: `FAIL: frame N: cam_high is gone (... unplugged ...)`.
# - Run it twice at once on one camera: the second says `... is busy: another process streams from it`.
# - A wrong serial: `no such camera (no camera with serial …; cameras here: …)`.
# - --lock in a room whose light changes: the exposure values after the lock stay put (else FAIL).
# - Three cameras on one USB controller with --format yuyv: `not enough USB bandwidth (ENOSPC)`.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! dpkg -s libclang-dev >/dev/null 2>&1; then
    if [[ $EUID -eq 0 ]] && command -v apt-get >/dev/null; then
        apt-get update -qq && apt-get install -y -qq libclang-dev >/dev/null
    else
        echo "camera_check: the v4l crate needs libclang-dev (bindgen): sudo apt-get install libclang-dev" >&2
        exit 2
    fi
fi

cargo build --locked -p hvla-drivers --features camera-v4l --example v4l_probe
PROBE="${CARGO_TARGET_DIR:-target}/debug/examples/v4l_probe"

if [[ $# -eq 0 ]]; then
    if command -v v4l2-ctl >/dev/null; then
        v4l2-ctl --list-devices || true
    fi
    exec "$PROBE" list
fi

selector="$1"
shift
if command -v v4l2-ctl >/dev/null && [[ "$selector" == /* ]]; then
    v4l2-ctl -d "$selector" --list-formats-ext --list-ctrls || true
fi
# A healthy 300-frame run takes 10 s; the limit only catches a hang.
exec timeout 300 "$PROBE" capture "$selector" --jpeg camera_check.jpg "$@"
