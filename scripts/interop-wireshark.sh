#!/usr/bin/env bash
# Wireshark interop: a bring-up and homing over the socketcand hub, captured
# twice as pcapng (LINKTYPE_CAN_SOCKETCAN): by the hub itself
# (`drive-sim up --pcapng`) and by `gateway decode --pcapng` from the hub's
# candump log. Debian's tshark reads both with its CANopen dissector
# (`-d can.subdissector,canopen`); scripts/interop/check_pcapng.py checks
# that each holds every frame of the candump log, in order, with its
# identifier, data and microsecond timestamp, and that tshark names the NMT,
# SDO, SYNC, PDO and heartbeat frames.
#
# Installs tshark (apt, as root) when it is missing. Usage:
#   scripts/interop-wireshark.sh        (from anywhere; MOVING_SLIDE_BINS as set
#                                        by scripts/test.sh, or it builds)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

PY="$(bash scripts/python-env.sh)"

if ! command -v tshark >/dev/null 2>&1; then
    t0=$SECONDS
    command -v apt-get >/dev/null 2>&1 || { echo "interop-wireshark: tshark missing and no apt-get" >&2; exit 1; }
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -qq tshark >/dev/null 2>&1 \
        || { apt-get update -qq && apt-get install -y -qq tshark >/dev/null; }
    echo "interop-wireshark: install step: tshark in $((SECONDS - t0)) s" >&2
else
    echo "interop-wireshark: install step: tshark already installed (0 s)" >&2
fi

if [ -n "${MOVING_SLIDE_BINS:-}" ]; then
    BIN="$MOVING_SLIDE_BINS"
else
    echo "interop-wireshark: building drive-sim and gateway" >&2
    cargo build --quiet -p drive-sim -p gateway --bins
    BIN="$(cargo metadata --format-version 1 --no-deps | "$PY" -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')/debug"
fi
for b in drive-sim gateway; do
    [ -x "$BIN/$b" ] || { echo "interop-wireshark: no $BIN/$b" >&2; exit 1; }
done

WORK="$(mktemp -d "${TMPDIR:-/tmp}/interop-wireshark.XXXXXX")"
SIM_PID=""
cleanup() {
    local rc=$?
    if [ -n "$SIM_PID" ] && kill -0 "$SIM_PID" 2>/dev/null; then
        kill "$SIM_PID" 2>/dev/null || true
        wait "$SIM_PID" 2>/dev/null || true
    fi
    if [ "$rc" -ne 0 ]; then
        for f in sim.log gateway.log check.log; do
            [ -f "$WORK/$f" ] && { echo "---- $f" >&2; tail -n 40 "$WORK/$f" >&2; }
        done
    fi
    rm -rf "$WORK"
    exit "$rc"
}
trap cleanup EXIT INT TERM

PORT="$("$PY" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')"
BUS="socketcand://127.0.0.1:$PORT/can0"
"$BIN/drive-sim" up --bus "$BUS" --seed 5 --candump "$WORK/bus.candump" --pcapng "$WORK/hub.pcapng" \
    --calibration "$WORK/calibration.toml" > "$WORK/sim.log" 2>&1 &
SIM_PID=$!
# `drive-sim up` logs "world up" once the hub, the plant and the drives are.
for _ in $(seq 600); do
    grep -q "world up" "$WORK/sim.log" 2>/dev/null && break
    kill -0 "$SIM_PID" 2>/dev/null || { echo "interop-wireshark: drive-sim up exited" >&2; exit 1; }
    sleep 0.05
done
grep -q "world up" "$WORK/sim.log" || { echo "interop-wireshark: no 'world up' from drive-sim up in 30 s" >&2; exit 1; }

"$BIN/gateway" home --bus "$BUS" --pace fast --report-dir "$WORK/home" > "$WORK/gateway.log" 2>&1 \
    || { echo "interop-wireshark: gateway home failed" >&2; exit 1; }
# SIGTERM: the hub flushes both captures and exits.
kill -TERM "$SIM_PID"
wait "$SIM_PID" || true
SIM_PID=""

"$BIN/gateway" decode "$WORK/bus.candump" --pcapng "$WORK/decoded.pcapng" > "$WORK/decoded.txt"
# Each capture read twice: the payload as bytes (the data dissector), then
# named by the CANopen dissector.
for cap in hub decoded; do
    for sub in data canopen; do
        tshark -r "$WORK/$cap.pcapng" -d "can.subdissector,$sub" -T fields -E separator='|' \
            -e frame.time_epoch -e can.id -e can.len -e data.data -e _ws.col.Info \
            > "$WORK/$cap.$sub.tshark" 2> "$WORK/$cap.tshark.err" \
            || { cat "$WORK/$cap.tshark.err" >&2; echo "interop-wireshark: tshark could not read $cap.pcapng" >&2; exit 1; }
    done
done
"$PY" scripts/interop/check_pcapng.py "$WORK/bus.candump" "$WORK/hub" "$WORK/decoded" \
    | tee "$WORK/check.log"
echo "interop-wireshark: OK" >&2
