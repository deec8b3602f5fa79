#!/usr/bin/env bash
# Manual smoke test of hvla's SocketCAN backend on a virtual CAN interface.
#
# For a person on a Linux machine with the vcan module and can-utils (`sudo apt-get install
# can-utils`); CI does not run it (CI machines have no vcan). It needs root for `modprobe` and
# `ip link`; run it from the repository root:
#
#     sudo tools/vcan_smoke.sh            # builds hvla, uses vcan0
#     sudo HVLA=target/release/hvla IFACE=vcan1 tools/vcan_smoke.sh
#
# What it checks, by eye and by the final count:
#   1. `hvla can dump socketcan:IFACE` opens the interface (error frames and kernel RX stamps on).
#   2. Frames sent with `cansend` come out as the JSON lines `hvla can decode` prints, with `t_s`
#      (CLOCK_MONOTONIC seconds of this host, from the kernel RX stamp).
#   3. An extended-ID frame is counted as rx_malformed and not printed.
#   4. `--count` ends the dump; the counters line goes to stderr.
# Then, with the interface down, `hvla can dump` refuses with the `ip link set ... up` hint.
set -euo pipefail

IFACE="${IFACE:-vcan0}"
HVLA="${HVLA:-}"

if [[ -z "$HVLA" ]]; then
    cargo build -p hvla-daemon
    HVLA="${CARGO_TARGET_DIR:-target}/debug/hvla"
fi
command -v cansend >/dev/null || { echo "cansend not found: sudo apt-get install can-utils" >&2; exit 2; }

modprobe vcan
if ! ip link show "$IFACE" >/dev/null 2>&1; then
    ip link add dev "$IFACE" type vcan
fi
ip link set "$IFACE" up

out="$(mktemp)"
err="$(mktemp)"
trap 'rm -f "$out" "$err"' EXIT

# Four standard frames are printed; the extended one (8-digit ID) is counted as malformed.
"$HVLA" can dump "socketcan:$IFACE" --count 4 --duration-s 10 >"$out" 2>"$err" &
dump=$!
sleep 0.5 # let the dump open its socket before the frames go out
cansend "$IFACE" 2A5#00015F90FFFFFFFF
cansend "$IFACE" 12345678#00
cansend "$IFACE" 2A1#0100000000000000
cansend "$IFACE" 151#0101640000000000
cansend "$IFACE" 4AF#01
wait "$dump"

echo "--- stdout (JSON lines) ---"
cat "$out"
echo "--- stderr ---"
cat "$err"

lines=$(wc -l <"$out")
if [[ "$lines" -ne 4 ]]; then
    echo "FAIL: expected 4 JSON lines, got $lines" >&2
    exit 1
fi
grep -q '"id":"0x2A5"' "$out" || { echo "FAIL: 0x2A5 missing" >&2; exit 1; }
grep -q 'rx_malformed=1' "$err" || { echo "FAIL: the extended frame was not counted as rx_malformed" >&2; exit 1; }

# A down interface is refused with what to do.
ip link set "$IFACE" down
if "$HVLA" can dump "socketcan:$IFACE" --count 1 2>"$err"; then
    echo "FAIL: a down interface was opened" >&2
    exit 1
fi
grep -q "ip link set $IFACE up" "$err" || { echo "FAIL: no hint in: $(cat "$err")" >&2; exit 1; }
cat "$err"
ip link set "$IFACE" up

echo "vcan smoke test passed on $IFACE"
