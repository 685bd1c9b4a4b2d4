#!/usr/bin/env bash
# The tracking rows on evaluation seeds: for each SEED, the simulated world
# (`drive-sim up --seed SEED --initial-pose random` on the socketcand hub on
# a free loopback port, plus WORLD_ARGS, e.g. WORLD_ARGS=--ideal) and
# `gateway compare --pace fast` (homing, calibration, then the five default
# controller rows on the nine-segment path), then one line per row from
# summary.json: the errors on every SYNC of the truth log (position rms/max,
# contour rms/max), energy, antagonism, peak torque, step times.
#
#   scripts/track-eval.sh 1 2 3            # evaluation seeds (1-10)
#   WORLD_ARGS=--ideal scripts/track-eval.sh 7
#
# Output: out/track-eval/seed-SEED/ (each session's report) and
# out/track-eval/table.tsv (every row of every seed). Needs the release
# binaries (cargo build --release -p drive-sim -p gateway --bins).
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${EVAL_BIN:-${CARGO_TARGET_DIR:-target}/release}
out=${TRACK_EVAL_OUT:-out/track-eval}
mkdir -p "$out"
read -r -a world <<< "${WORLD_ARGS:-}"
for seed in "$@"; do
    dir="$out/seed-$seed"; rm -rf "$dir"; mkdir -p "$dir"
    port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')
    bus="socketcand://127.0.0.1:$port/can0"
    "$bin/drive-sim" up --sched-batch --bus "$bus" --seed "$seed" --initial-pose random \
        --truth "$dir/truth.csv" --calibration "$dir/calibration.toml" "${world[@]}" \
        > "$dir/drive-sim.log" 2>&1 &
    sim=$!
    for _ in $(seq 300); do [ -f "$dir/calibration.toml" ] && break; sleep 0.1; done
    rc=0
    "$bin/gateway" compare --bus "$bus" --pace fast --calibration-data "$dir/calibration.toml" \
        --truth "$dir/truth.csv" --report-dir "$dir" ${GATEWAY_ARGS:-} > "$dir/gateway.out" 2> "$dir/gateway.log" || rc=$?
    kill "$sim" 2>/dev/null || true; wait "$sim" 2>/dev/null || true
    echo "seed $seed: gateway exit $rc"
done
python3 - "$out" "$@" <<'PY'
import json, sys, os
out, seeds = sys.argv[1], sys.argv[2:]
keys = ["rms_error_mm", "max_error_mm", "contour_rms_error_mm", "contour_max_error_mm", "phi_rms_error_mrad",
        "energy_nm2s", "antagonism_share", "peak_torque_nm", "solve_time_us_p50", "solve_time_us_p99", "solve_time_us_max",
        "rest_ripple_um", "fallback_cycles"]
lines = ["seed\tworld\trow\t" + "\t".join(keys)]
for seed in seeds:
    p = os.path.join(out, f"seed-{seed}", "summary.json")
    if not os.path.exists(p):
        print(f"seed {seed}: no summary"); continue
    s = json.load(open(p))
    t = s.get("tracking", {})
    for r in t.get("rows", []):
        m = t.get(r, {})
        f = lambda k: m.get(k) if isinstance(m.get(k), (int, float)) else float("nan")
        lines.append(f"{seed}\t{s['run'].get('world')}\t{r}\t" + "\t".join(f"{f(k):.4g}" for k in keys))
        print(f"seed {seed} {r:<18} rms {f('rms_error_mm'):.4f} max {f('max_error_mm'):.4f} contour {f('contour_rms_error_mm'):.4f}/{f('contour_max_error_mm'):.4f} mm "
              f"energy {f('energy_nm2s'):.4f} antag {f('antagonism_share'):.4f} peak {f('peak_torque_nm'):.3f} "
              f"step p50/p99 {f('solve_time_us_p50'):.0f}/{f('solve_time_us_p99'):.0f} µs ripple {f('rest_ripple_um'):.2f} µm")
open(os.path.join(out, "table.tsv"), "a").write("\n".join(lines) + "\n")
PY
