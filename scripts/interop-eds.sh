#!/usr/bin/env bash
# EDS interop: `gateway eds show --format json` against python canopen's
# reading (canopen.import_od) of the same file, entry by entry
# (scripts/interop/eds_compare.py): the EDS that `drive-sim eds` writes, and
# the two third-party EDS files of ../shared/fixtures/eds/ (not part of the
# project: a user's clone has no ../shared, and there this part says it is
# skipped; with CI=true a missing folder is a failure).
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
trap 'rm -rf "$WORK"' EXIT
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
[ "$rc" -eq 0 ] && echo "interop-eds: OK (${#files[@]} files)" >&2
exit "$rc"
