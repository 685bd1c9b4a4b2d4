#!/usr/bin/env bash
# The tests that need a real kernel SocketCAN bus (vcan0), run on the host
# when its kernel has vcan, otherwise inside a virtme-ng VM (scripts/vcan.sh).
#
# Everything is built here on the host first (the guest has no cargo and
# compiling under software emulation is far slower); the guest only runs
# binaries by path. Results and logs land in out/vcan/.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
out=${VCAN_OUT:-$repo/out/vcan}
rm -rf "$out"; mkdir -p "$out"

echo "vcan-tests: building the SocketCAN test binary and the release binaries the guest runs (drive-sim, gateway)" >&2
bus_test=$(cargo test -p bus --features vcan-tests --test vcan --no-run --locked \
    --message-format=json 2>/dev/null \
    | "$(command -v python3)" -c 'import json,sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "vcan":
        print(m["executable"])')
[ -x "$bus_test" ] || { echo "vcan-tests: could not build the bus vcan test binary" >&2; exit 1; }
# The same command as scripts/test.sh's build stage: another set of
# packages or targets unifies other features and rebuilds (100 s in CI).
cargo build --release --locked -p drive-sim -p gateway --bins
python=$(bash scripts/python-env.sh | tail -n 1)

cat > "$out/env.sh" <<ENV
BUS_TEST=$bus_test
PYTHON=$python
BIN=${CARGO_TARGET_DIR:-$repo/target}/release
REPO=$repo
ENV
VCAN_OUT="$out" bash scripts/vcan.sh bash "$repo/scripts/vcan-guest.sh"
