#!/usr/bin/env bash
# python canopen (PyPI) as master against one `drive-sim drive` process over the
# socketcand hub, with the plant running . See
# scripts/interop/canopen_drive.py for the checks. Cleans up every process it
# started (trap) and exits non-zero on any failure.
# Usage: scripts/interop-canopen.sh   (from anywhere; venv via scripts/python-env.sh)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="$(bash scripts/python-env.sh)"

if [ -n "${DRIVE_SIM_BIN:-}" ]; then
    BIN="$DRIVE_SIM_BIN"   # a prebuilt binary (e.g. release), skips the build
else
    echo "interop-canopen: building drive-sim" >&2
    cargo build --quiet -p drive-sim
    TARGET_DIR="$(cargo metadata --format-version 1 --no-deps | "$PY" -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')"
    BIN="$TARGET_DIR/debug/drive-sim"
fi

WORK="$(mktemp -d "${TMPDIR:-/tmp}/interop-canopen.XXXXXX")"
PIDS=""
cleanup() {
    local rc=$?
    for pid in $PIDS; do
        if kill -0 "$pid" 2>/dev/null; then
            kill "$pid" 2>/dev/null || true
            wait "$pid" 2>/dev/null || true
        fi
    done
    if [ "$rc" -ne 0 ]; then
        for f in hub.err plant.err drive.err; do
            [ -f "$WORK/$f" ] && { echo "---- $f" >&2; tail -n 30 "$WORK/$f" >&2; }
        done
    fi
    rm -rf "$WORK"
    exit "$rc"
}
trap cleanup EXIT INT TERM

PORT="$("$PY" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')"
LINK="$WORK/plant.sock"

"$BIN" hub --listen "127.0.0.1:$PORT" 2>"$WORK/hub.err" &
PIDS="$PIDS $!"
"$BIN" plant --link "$LINK" --seed 1 --initial-pose 0,0,0 --drives 1 --truth "$WORK/truth.csv" 2>"$WORK/plant.err" &
PIDS="$PIDS $!"
for _ in $(seq 200); do
    [ -S "$LINK" ] && (echo > "/dev/tcp/127.0.0.1/$PORT") 2>/dev/null && break
    sleep 0.05
done

"$PY" scripts/interop/canopen_drive.py --port "$PORT" --eds drive-sim/eds/drive-sim.eds --ready "$WORK/ready" &
PY_PID=$!
PIDS="$PIDS $PY_PID"
for _ in $(seq 200); do [ -f "$WORK/ready" ] && break; kill -0 "$PY_PID" 2>/dev/null || break; sleep 0.05; done

"$BIN" drive --node 1 --bus "socketcand://127.0.0.1:$PORT/can0" --link "$LINK" 2>"$WORK/drive.err" &
PIDS="$PIDS $!"

py_rc=0
wait "$PY_PID" || py_rc=$?
if [ "$py_rc" -ne 0 ]; then
    echo "interop-canopen: FAILED" >&2
    exit 1
fi
echo "interop-canopen: OK" >&2
