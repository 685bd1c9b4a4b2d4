#!/usr/bin/env bash
# The on-line identification (gateway/src/sequence/online.rs, README "the
# demo") against the excitation run: for each seed, one main job `gateway run
# --identify=online` and one `gateway run --identify=excitation` on the same
# simulated world, side by side (-j N worlds at once, each on its own hub
# port); then a table of record-pose, workspace-pose and start-pose errors
# against the truth, from each run's summary.json.
#
# With --series SEED instead: on one world (SEED), three consecutive
# `gateway run --identify=online` from three start poses, the estimate and its
# records persisted between them (identification.online.persist), then a
# fourth run with node 2's encoder losing 600 counts at 60 s (drive-sim's
# count-loss fault): a table of each run's records, rejections, errors and
# whether the estimate was persisted or held.
#
# Usage: scripts/online-id-campaign.sh [-j N] [--out DIR] SEED...
#        scripts/online-id-campaign.sh --series SEED [--out DIR]
#   (release binaries: cargo build --release -p drive-sim -p gateway --bins)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
jobs=2
out="$ROOT/out/online-id"
seeds=()
series=""
while [ $# -gt 0 ]; do
    case "$1" in
        -j) jobs="$2"; shift 2 ;;
        --series) series="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        *) seeds+=("$1"); shift ;;
    esac
done
[ ${#seeds[@]} -gt 0 ] || [ -n "$series" ] || { echo "usage: $0 [-j N] [--out DIR] SEED... | --series SEED" >&2; exit 2; }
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
    "$BIN/drive-sim" up --sched-batch --bus "$bus" --seed "$1" --truth "$d/truth.csv" \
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

if [ -n "$series" ]; then
    d="$out/series$series"
    rm -rf "$d"; mkdir -p "$d"
    "$BIN/gateway" config --print-default |
        sed 's|^\[identification.online\]$|[identification.online]\npersist = "online.toml"|' > "$d/gateway.toml"
    k=0
    for spec in "0.03,-0.02,0.05|" "-0.04,0.03,-0.06|" "0.01,0.05,0.1|" "0.02,0.02,-0.03|2:count-loss=600@60s"; do
        k=$((k + 1))
        pose="${spec%%|*}"; fault="${spec#*|}"
        r="$d/run$k"; mkdir -p "$r"
        port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')"
        bus="socketcand://127.0.0.1:$port/can0"
        extra=(); [ -n "$fault" ] && extra=(--fault "$fault")
        "$BIN/drive-sim" up --sched-batch --bus "$bus" --seed "$series" --initial-pose "$pose" "${extra[@]}" \
            --truth "$r/truth.csv" --calibration "$r/calibration.toml" > "$r/drive-sim.log" 2>&1 &
        up=$!
        for _ in $(seq 200); do [ -f "$r/calibration.toml" ] && break; sleep 0.05; done
        rc=0
        "$BIN/gateway" run --identify=online --bus "$bus" --pace fast --config "$d/gateway.toml" \
            --calibration-data "$r/calibration.toml" --truth "$r/truth.csv" \
            --report-dir "$r" > "$r/gateway.out" 2> "$r/gateway.log" || rc=$?
        kill "$up" 2>/dev/null || true; wait "$up" 2>/dev/null || true
        cp "$d/online.toml" "$r/online-after.toml" 2>/dev/null || true
        echo "online-id-campaign: series $series run $k (start $pose${fault:+, $fault}): exit $rc" >&2
    done
    python3 - "$d" <<'PY'
import json, sys, os
d = sys.argv[1]
f = lambda v: "—" if not isinstance(v, (int, float)) else f"{v:.3f}"
print("| run | success | records this run | earlier | used | rejected | record poses rms mm | workspace rms mm | start pose mm | move from previous mm | held | persisted |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
for k in range(1, 5):
    try:
        s = json.load(open(os.path.join(d, f"run{k}", "summary.json")))
    except Exception:
        print(f"| {k} | no summary |"); continue
    i = s.get("identification", {}); o = i.get("online") or {}
    print(f"| {k} | {s.get('success')} | {o.get('records_this_run')} | {o.get('records_earlier_runs')} | "
          f"{o.get('records_used')} | {o.get('rejected')} | {f(i.get('record_pose_error_rms_mm'))} | "
          f"{f(i.get('workspace_pose_error_rms_mm'))} | {f(i.get('start_pose_error_mm'))} | "
          f"{f(o.get('change_from_previous_mm'))} | {'yes' if o.get('held') else 'no'} | {'yes' if o.get('persisted') else 'no'} |"
          + ("" if i.get("success") else f" {i.get('error')}") + (f" run failure: {s.get('failure')}" if not s.get('success') else ""))
PY
    exit 0
fi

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
