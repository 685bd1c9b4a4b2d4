#!/usr/bin/env bash
# The on-line identification against the excitation run (docs/ARCHITECTURE.md,
# "Identification"): for each seed, one main job `gateway run
# --identify=online` and one `gateway run --identify=excitation` on the same
# simulated world, side by side (-j N worlds at once, each on its own hub
# port); then a table of record-pose, workspace-pose and start-pose errors
# against the truth, from each run's summary.json.
#
# Usage: scripts/online-id-campaign.sh [-j N] [--out DIR] SEED...
#   (release binaries: cargo build --release -p drive-sim -p gateway --bins)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
jobs=2
out="$ROOT/out/online-id"
seeds=()
while [ $# -gt 0 ]; do
    case "$1" in
        -j) jobs="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        *) seeds+=("$1"); shift ;;
    esac
done
[ ${#seeds[@]} -gt 0 ] || { echo "usage: $0 [-j N] [--out DIR] SEED..." >&2; exit 2; }
BIN="${CARGO_TARGET_DIR:-$ROOT/target}/release"
[ -x "$BIN/gateway" ] && [ -x "$BIN/drive-sim" ] || {
    echo "online-id-campaign: build first: cargo build --release -p drive-sim -p gateway --bins" >&2; exit 2; }
mkdir -p "$out"

one() { # seed mode
    local d="$out/seed$1-$2"
    rm -rf "$d"; mkdir -p "$d"
    local port
    port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')"
    local bus="socketcand://127.0.0.1:$port/can0"
    "$BIN/drive-sim" up --bus "$bus" --seed "$1" --truth "$d/truth.csv" \
        --calibration "$d/calibration.toml" > "$d/drive-sim.log" 2>&1 &
    local up=$!
    for _ in $(seq 200); do [ -f "$d/calibration.toml" ] && break; sleep 0.05; done
    local rc=0
    "$BIN/gateway" run --identify="$2" --bus "$bus" --pace fast \
        --calibration-data "$d/calibration.toml" --truth "$d/truth.csv" \
        --report-dir "$d" > "$d/gateway.out" 2> "$d/gateway.log" || rc=$?
    kill "$up" 2>/dev/null || true
    wait "$up" 2>/dev/null || true
    echo "online-id-campaign: seed $1 $2: exit $rc" >&2
}

export -f one
export out BIN
printf '%s\n' "${seeds[@]}" | while read -r s; do printf '%s online\n%s excitation\n' "$s" "$s"; done |
    xargs -P "$jobs" -L 1 bash -c 'one "$0" "$1"'

python3 - "$out" "${seeds[@]}" <<'PY'
import json, sys, os
out, seeds = sys.argv[1], sys.argv[2:]
def get(seed, mode):
    p = os.path.join(out, f"seed{seed}-{mode}", "summary.json")
    try:
        return json.load(open(p)).get("identification", {})
    except Exception:
        return {}
f = lambda v: "—" if not isinstance(v, (int, float)) else f"{v:.3f}"
print("| seed | mode | records | record poses rms mm | workspace poses rms mm | start pose mm | nominal workspace mm |")
print("|---|---|---|---|---|---|---|")
ratios = []
for s in seeds:
    row = {}
    for mode in ("online", "excitation"):
        i = get(s, mode)
        row[mode] = i
        print(f"| {s} | {mode} | {i.get('records', '—')} | {f(i.get('record_pose_error_rms_mm'))} | "
              f"{f(i.get('workspace_pose_error_rms_mm'))} | {f(i.get('start_pose_error_mm'))} | "
              f"{f(i.get('nominal_workspace_pose_error_rms_mm'))} |"
              + ("" if i.get("success") else f" failed: {i.get('error')}"))
    a, b = row["online"].get("workspace_pose_error_rms_mm"), row["excitation"].get("workspace_pose_error_rms_mm")
    if isinstance(a, float) and isinstance(b, float) and b > 0:
        ratios.append((s, a / b))
for s, r in ratios:
    print(f"seed {s}: on-line / excitation workspace pose error = {r:.2f}")
PY
