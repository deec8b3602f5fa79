#!/bin/sh
# Brings PiPER CAN interfaces up (or down with --down): classic CAN, 1 Mbit/s, bus-off recovery after 100 ms,
# a TX queue deep enough for one 200 Hz tick of both arms' frames. Usage: can-up.sh [--down] IFACE...
# Needs CAP_NET_ADMIN (run by hvla-can.service as root); hvla itself never configures interfaces.
set -eu
down=0
if [ "${1:-}" = "--down" ]; then down=1; shift; fi
[ "$#" -gt 0 ] || { echo "usage: $0 [--down] IFACE..." >&2; exit 2; }
for iface in "$@"; do
    if [ ! -e "/sys/class/net/$iface" ]; then
        echo "$iface: no such interface. Plug in the USB-CAN adapter and check assets/can/90-piper-can.rules" >&2
        exit 1
    fi
    ip link set "$iface" down
    [ "$down" -eq 1 ] && continue
    ip link set "$iface" type can bitrate 1000000 restart-ms 100
    ip link set "$iface" txqueuelen 64
    ip link set "$iface" up
    echo "$iface: up, 1 Mbit/s, restart-ms 100"
done
