#!/usr/bin/env bash
# EDS and DCF interop:
# 1. `gateway eds show --format json` against python canopen's reading
#    (canopen.import_od) of the same file, entry by entry
#    (scripts/interop/eds_compare.py): the EDS that `drive-sim eds` writes,
#    and the two third-party EDS files of ../shared/fixtures/eds/ (not part
#    of the project: a user's clone has no ../shared, and there this part
#    says it is skipped; with CI=true a missing folder is a failure).
# 2. Lely's checker (dcfchk of dcf-tools, warnings as errors) passes the EDS
#    that `drive-sim eds` writes and the ros2_canopen fixture.
# 3. A bring-up against the simulated world with node 2's `[[drives]] eds`
#    and an init list; `gateway dcf export` of node 2; dcfchk passes the DCF;
#    python canopen re-imports it and every configured value agrees with
#    what bring-up wrote (scripts/interop/dcf_check.py).
#
# Usage: scripts/interop-eds.sh   (MOVING_SLIDE_BINS: prebuilt binaries)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="$(bash scripts/python-env.sh | tail -n 1)"
if [ -n "${MOVING_SLIDE_BINS:-}" ]; then
    BIN="$MOVING_SLIDE_BINS"
else
    echo "interop-eds: building drive-sim and gateway" >&2
    cargo build --quiet -p drive-sim -p gateway --bins
    BIN="$(cargo metadata --format-version 1 --no-deps | "$PY" -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')/debug"
fi
WORK="$(mktemp -d "${TMPDIR:-/tmp}/interop-eds.XXXXXX")"
UP_PID=""
cleanup() {
    local rc=$?
    if [ -n "$UP_PID" ] && kill -0 "$UP_PID" 2>/dev/null; then
        kill "$UP_PID" 2>/dev/null || true
        wait "$UP_PID" 2>/dev/null || true
    fi
    if [ "$rc" -ne 0 ]; then
        for f in up.err home.err; do
            [ -f "$WORK/$f" ] && { echo "---- $f" >&2; tail -n 30 "$WORK/$f" >&2; }
        done
    fi
    rm -rf "$WORK"
    exit "$rc"
}
trap cleanup EXIT INT TERM
files=("$WORK/drive-sim.eds")
"$BIN/drive-sim" eds --out "$WORK/drive-sim.eds"
FIXTURES="$ROOT/../shared/fixtures/eds"
if [ -d "$FIXTURES" ]; then
    for f in "$FIXTURES"/*.eds; do files+=("$f"); done
elif [ "${CI:-}" = "true" ]; then
    echo "interop-eds: $FIXTURES is missing (CI=true: a failure)" >&2
    exit 1
else
    echo "interop-eds: $FIXTURES is absent (a clone without ../shared): the third-party EDS files are skipped" >&2
fi
rc=0
for f in "${files[@]}"; do
    "$BIN/gateway" eds show "$f" --format json > "$WORK/show.json"
    "$PY" scripts/interop/eds_compare.py "$f" "$WORK/show.json" 2>"$WORK/py.err" || rc=1
done
# The checker's exit status: 0 for drive-sim's own EDS, 2 for a file that
# does not read, 1 for python canopen's sample (a test file without object
# lists, with SubNumbers that differ from its sub-objects).
check() { # expected-status file
    local st=0
    "$BIN/gateway" eds check "$2" > "$WORK/check.txt" 2>&1 || st=$?
    if [ "$st" -ne "$1" ]; then
        echo "interop-eds: gateway eds check $2 exited $st, expected $1:" >&2
        cat "$WORK/check.txt" >&2
        rc=1
    else
        tail -n 1 "$WORK/check.txt" >&2
    fi
}
check 0 "$WORK/drive-sim.eds"
printf '[1000]\nParameterName=Device type\nDataType=0x0007\n' > "$WORK/broken.eds"
check 2 "$WORK/broken.eds"
[ -d "$FIXTURES" ] && check 1 "$FIXTURES/python-canopen-sample.eds"
# Lely's checker: warnings are errors; -n gives $NODEID a value (an EDS has
# no [DeviceComissioning]).
DCFCHK="$(dirname "$PY")/dcfchk"
lely() { # file [node]
    local st=0
    if [ -n "${2:-}" ]; then
        PYTHONWARNINGS=error "$DCFCHK" -n "$2" "$1" > "$WORK/lely.txt" 2>&1 || st=$?
    else
        PYTHONWARNINGS=error "$DCFCHK" "$1" > "$WORK/lely.txt" 2>&1 || st=$?
    fi
    if [ "$st" -ne 0 ]; then
        echo "interop-eds: dcfchk $1 exited $st:" >&2
        tail -n 20 "$WORK/lely.txt" >&2
        rc=1
    else
        echo "interop-eds: dcfchk passes $(basename "$1")" >&2
    fi
}
lely "$WORK/drive-sim.eds" 1
[ -d "$FIXTURES" ] && lely "$FIXTURES/ros2-canopen-cia402-slave.eds" 2

# A bring-up with node 2's EDS and an init list, then its DCF.
PORT="$("$PY" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')"
BUS="socketcand://127.0.0.1:$PORT/can0"
RUST_LOG=info "$BIN/drive-sim" up --bus "$BUS" --seed 4 2>"$WORK/up.err" &
UP_PID=$!
for _ in $(seq 1 400); do
    grep -q "world up" "$WORK/up.err" 2>/dev/null && break
    kill -0 "$UP_PID" 2>/dev/null || { echo "interop-eds: drive-sim up exited" >&2; exit 1; }
    sleep 0.05
done
{
    "$BIN/gateway" config --print-default
    printf '\n[[drives]]\nnode = 2\neds = "drive-sim.eds"\n'
    printf 'sdo = [ { object = "0x6065", value = "30000" }, { object = "0x2004", value = "0" }, { object = "0x2001", value = "0.03" } ]\n'
} > "$WORK/gateway.toml"
"$BIN/gateway" home --bus "$BUS" --pace fast --config "$WORK/gateway.toml" \
    --report-dir "$WORK/report" > "$WORK/home.out" 2>"$WORK/home.err"
kill "$UP_PID" 2>/dev/null || true
wait "$UP_PID" 2>/dev/null || true
UP_PID=""
"$BIN/gateway" dcf export --node 2 --summary "$WORK/report/summary.json" \
    --config "$WORK/gateway.toml" "$WORK/node2.dcf" >&2
lely "$WORK/node2.dcf"
"$PY" scripts/interop/dcf_check.py "$WORK/node2.dcf" "$WORK/report/summary.json" 2 >&2 || rc=1
[ "$rc" -eq 0 ] && echo "interop-eds: OK (${#files[@]} files, a DCF round trip)" >&2
exit "$rc"
