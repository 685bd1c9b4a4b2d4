#!/usr/bin/env bash
# python-can interop test of the socketcand hub and the project's socketcand
# client :
#   - python-can (PyPI, venv .venv via scripts/python-env.sh) with
#     interface="socketcand" connects to `drive-sim hub`,
#   - receives frames sent by the project's client (bus example interop_peer),
#   - sends frames the project's client receives and checks,
#   - reads the hub's candump log with CanutilsLogReader and finds the same frames,
#   - writes a log with python-can's CanutilsLogWriter (direction suffixes, a
#     remote, an extended, an error and a CAN FD frame) that `gateway decode`
#     reads with no bad line.
# Exits non-zero on any mismatch. Works offline once the venv exists (pip needs
# PyPI on the first run). Usage: scripts/interop.sh   (from anywhere)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

PY="$(bash scripts/python-env.sh)"

if [ -n "${MOVING_SLIDE_BINS:-}" ]; then
    # prebuilt (scripts/test.sh): the debug binaries and examples of one build
    HUB_BIN="$MOVING_SLIDE_BINS/drive-sim"
    PEER_BIN="$MOVING_SLIDE_BINS/examples/interop_peer"
    GATEWAY_BIN="$MOVING_SLIDE_BINS/gateway"
    for b in "$HUB_BIN" "$PEER_BIN" "$GATEWAY_BIN"; do
        [ -x "$b" ] || { echo "interop: MOVING_SLIDE_BINS=$MOVING_SLIDE_BINS: no $b" >&2; exit 1; }
    done
else
    echo "interop: building drive-sim and the interop peer" >&2
    cargo build --quiet -p drive-sim -p gateway --bins -p bus --example interop_peer
    TARGET_DIR="$(cargo metadata --format-version 1 --no-deps | "$PY" -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')"
    HUB_BIN="$TARGET_DIR/debug/drive-sim"
    PEER_BIN="$TARGET_DIR/debug/examples/interop_peer"
    GATEWAY_BIN="$TARGET_DIR/debug/gateway"
fi

WORK="$(mktemp -d "${TMPDIR:-/tmp}/interop.XXXXXX")"
HUB_PID=""
PEER_PID=""
cleanup() {
    local rc=$?
    for pid in $PEER_PID $HUB_PID; do
        if kill -0 "$pid" 2>/dev/null; then
            kill "$pid" 2>/dev/null || true
            wait "$pid" 2>/dev/null || true
        fi
    done
    if [ "$rc" -ne 0 ]; then
        for f in hub.err peer.out peer.err hub.log; do
            [ -f "$WORK/$f" ] && { echo "---- $f" >&2; tail -n 40 "$WORK/$f" >&2; }
        done
    fi
    rm -rf "$WORK"
    exit "$rc"
}
trap cleanup EXIT INT TERM

# A free port: bind 0, read it back, release it (the hub binds it right after).
PORT="$("$PY" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')"
LOG="$WORK/hub.log"

RUST_LOG="${RUST_LOG:-info}" "$HUB_BIN" hub --listen "127.0.0.1:$PORT" --candump "$LOG" 2>"$WORK/hub.err" &
HUB_PID=$!

wait_for() { # file pattern seconds pid
    local i=0
    while ! grep -q "$2" "$1" 2>/dev/null; do
        kill -0 "$4" 2>/dev/null || { echo "interop: process $4 exited before '$2'" >&2; return 1; }
        i=$((i + 1))
        [ "$i" -gt $(($3 * 20)) ] && { echo "interop: no '$2' in $1 after $3 s" >&2; return 1; }
        sleep 0.05
    done
}
wait_for "$WORK/hub.err" "hub ready" 20 "$HUB_PID"

"$PEER_BIN" "socketcand://127.0.0.1:$PORT/rustpeer" >"$WORK/peer.out" 2>"$WORK/peer.err" &
PEER_PID=$!
wait_for "$WORK/peer.out" "READY" 20 "$PEER_PID"

py_rc=0
"$PY" scripts/interop/socketcand_interop.py --port "$PORT" --log "$LOG" || py_rc=$?

peer_rc=0
wait "$PEER_PID" || peer_rc=$?
PEER_PID=""
cat "$WORK/peer.err" >&2

# Stop the hub with SIGTERM: it must shut down cleanly (exit 0) and flush.
kill -TERM "$HUB_PID"
hub_rc=0
wait "$HUB_PID" || hub_rc=$?
HUB_PID=""
grep -q "hub stopped" "$WORK/hub.err" || { echo "interop: hub did not report a clean stop" >&2; hub_rc=1; }

# A log python-can writes: `gateway decode` reads every line of it.
decode_rc=0
"$PY" scripts/interop/canutils_writer.py "$WORK/python-can.log" >&2 || decode_rc=$?
if [ "$decode_rc" -eq 0 ]; then
    "$GATEWAY_BIN" decode "$WORK/python-can.log" > "$WORK/decoded.txt" || decode_rc=$?
    cat "$WORK/decoded.txt" >&2
    grep -q "summary: 11 frames, 0 bad lines, 1 error frames, 1 CAN FD frames" "$WORK/decoded.txt" \
        || { echo "interop: gateway decode did not read python-can's log as 11 frames, 0 bad lines, 1 error frame, 1 CAN FD frame" >&2; decode_rc=1; }
fi
echo "interop: python=$py_rc rust_peer=$peer_rc hub=$hub_rc decode=$decode_rc" >&2
if [ "$py_rc" -ne 0 ] || [ "$peer_rc" -ne 0 ] || [ "$hub_rc" -ne 0 ] || [ "$decode_rc" -ne 0 ]; then
    exit 1
fi
echo "interop: OK" >&2
