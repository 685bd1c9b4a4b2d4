#!/usr/bin/env bash
# The main job: the full simulated sequence with its report.
#
#   scripts/demo.sh [SEED]          # SEED picks the unknown start pose and the
#                                   # simulated errors (default: random)
#
# Builds in release, chooses the bus (vcan0 when the kernel has it and it is
# up, otherwise the socketcand hub on a free loopback port, and says which),
# starts the simulated world (`drive-sim up`: plant and four CiA 402 drives),
# runs `gateway run --pace fast` (bring-up, homing, calibration, backward
# verification, then the nine-segment path with the five controller rows:
# mpc (Ts 20 ms, N 10), mpc_fast (4 ms, N 25), pi_projected and pi_raw (every
# 2 ms SYNC, with the model's feed-forward), pi_projected_ts20 (the paper's
# PI at 20 ms)), stops everything, prints a short summary (the tracking
# errors on every SYNC of the truth log, position and contour) and the path
# of the report. Exit code 0 only when every phase succeeded.
#
# Output: out/demo/ — summary.json, telemetry.csv, tracking.csv,
# homing_path.csv, the truth log, the mechanical calibration data, the
# figures (fig6_homing_xy.svg, fig7_homing_calibration.svg, fig8a_path_xy.svg,
# fig8b_torques.svg, fig8c_tracking_error.svg, fig9_solve_time.svg, fig10_bus_load.svg), bus.candump and the
# processes' logs.
set -euo pipefail
cd "$(dirname "$0")/.."
seed=${1:-$(( RANDOM * 32768 + RANDOM ))}
out=${DEMO_OUT:-out/demo}

echo "demo: building (release)"
cargo build --release --locked -p drive-sim -p gateway --bins
bin=${CARGO_TARGET_DIR:-target}/release
rm -rf "$out"; mkdir -p "$out"

sim=; dump=
cleanup() {
    [ -n "$sim" ] && { kill "$sim" 2>/dev/null || true; wait "$sim" 2>/dev/null || true; }
    [ -n "$dump" ] && { kill "$dump" 2>/dev/null || true; wait "$dump" 2>/dev/null || true; }
    return 0
}
trap cleanup EXIT

candump_opt=()
if ip -brief link show vcan0 2>/dev/null | grep -q 'UP'; then
    bus=vcan0
    echo "demo: bus vcan0 (kernel SocketCAN)"
    if command -v candump >/dev/null; then
        candump -L -r 16777216 vcan0 > "$out/bus.candump" & dump=$!
    else
        echo "demo: candump not installed (can-utils): no bus.candump"
    fi
else
    port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')
    bus="socketcand://127.0.0.1:$port/can0"
    echo "demo: no vcan0 here: bus $bus (the socketcand hub on loopback)"
    candump_opt=(--candump "$out/bus.candump" --pcapng "$out/bus.pcapng")
fi

echo "demo: seed $seed, unknown start pose chosen at random by the simulator"
"$bin/drive-sim" up --sched-batch --bus "$bus" --seed "$seed" --initial-pose random \
    --truth "$out/truth.csv" --calibration "$out/calibration.toml" "${candump_opt[@]}" \
    > "$out/drive-sim.log" 2>&1 &
sim=$!
for _ in $(seq 300); do [ -f "$out/calibration.toml" ] && break; sleep 0.1; done
[ -f "$out/calibration.toml" ] || { echo "demo: the simulator did not start; see $out/drive-sim.log"; exit 1; }

started=$(date +%s)
rc=0
# --identify: the excitation run and the on-line geometric identification
# after verification; the controllers then track with the identified geometry.
"$bin/gateway" run --identify --bus "$bus" --pace fast --calibration-data "$out/calibration.toml" \
    --truth "$out/truth.csv" --report-dir "$out" > "$out/gateway.out" 2> "$out/gateway.log" || rc=$?
wall=$(( $(date +%s) - started ))
cleanup; sim=; dump=

python3 - "$out/summary.json" "$wall" <<'PY' || rc=1
import json, sys
s = json.load(open(sys.argv[1]))
h, c, v = s.get("homing", {}), s.get("calibration", {}), s.get("verification", {})
rows = [
    ("homing", "success" if h.get("success") else "FAILED", f'{h.get("time_s", float("nan")):.2f} s'),
    ("homing integrator growth", "", f'{h.get("integrator_growth", float("nan")):.4f} N·m'),
    ("calibration", "success" if c.get("success") else "FAILED",
     "origin error " + ", ".join(f"{e:+.2f}" for e in c.get("origin_error_counts", [])) + " counts"),
    ("  mechanical data error", "", ", ".join(f"{e:+.2f}" for e in c.get("reference_error_counts", [])) + " counts"),
    ("verification", "success" if v.get("success") else "FAILED",
     f'return error {v.get("return_error_mm", float("nan")):.3f} mm'),
    ("  reconstructed start pose", "", f'error {v.get("start_pose_error_mm", float("nan")):.3f} mm'),
]
nan = float("nan")
i = s.get("identification", {})
if i.get("run"):
    g = lambda k: i.get(k) if isinstance(i.get(k), (int, float)) else nan
    rows.append(("identification", "success" if i.get("success") else "FAILED",
                 f'{i.get("records")} records, anchors {g("anchor_error_rms_um"):.0f} µm rms '
                 f'(nominal {g("nominal_anchor_error_rms_um"):.0f}), record poses {g("record_pose_error_rms_mm"):.3f} mm rms '
                 f'(nominal {g("nominal_record_pose_error_rms_mm"):.3f}), cond {g("condition_number"):.0f}, '
                 f'{i.get("unobservable_directions")} directions unobservable'
                 + (f' — {i["error"]}' if i.get("error") else "")))
t = s.get("tracking", {})
rows.append(("world", "", str(s.get("run", {}).get("world"))))
for c in t.get("rows") or ["mpc", "mpc_fast", "pi_projected", "pi_raw", "pi_projected_ts20"]:
    m = t.get(c)
    if not isinstance(m, dict):
        rows.append((f"tracking {c}", "not run", ""))
        continue
    f = lambda k, d=m: d.get(k) if isinstance(d.get(k), (int, float)) else nan
    e = m.get("estimate", {})
    rows.append((f"tracking {c}", f'Ts {f("ts_s") * 1e3:.0f} ms',
                 f'true rms {f("rms_error_mm"):.3f} max {f("max_error_mm"):.3f} contour rms {f("contour_rms_error_mm"):.3f} '
                 f'max {f("contour_max_error_mm"):.3f} mm (estimate rms {f("rms_error_mm", e):.3f}), '
                 f'energy {f("energy_nm2s"):.4f} N²m²s, antagonism {f("antagonism_share"):.4f}, '
                 f'peak {f("peak_torque_nm"):.3f} N·m, fallbacks {m.get("fallback_cycles")}, '
                 f'step p50/p99 {f("solve_time_us_p50"):.0f}/{f("solve_time_us_p99"):.0f} µs'))
if t.get("error_basis"):
    rows.append(("  error basis", "", t["error_basis"]))
print()
for name, status, value in rows:
    print(f"  {name:<28} {status:<9} {value}")
print(f"  wall time of gateway run    {sys.argv[2]} s")
if s.get("failure"):
    print(f"  failure: {s['failure']}")
sys.exit(0 if s.get("success") else 1)
PY
# The report's first screen as a picture, when Chromium is installed
# (Debian's `chromium`; nothing is installed for it).
for browser in chromium chromium-browser; do
    if command -v "$browser" >/dev/null; then
        "$browser" --headless --no-sandbox --disable-gpu --hide-scrollbars --window-size=1400,900 \
            --screenshot="$out/report-first-screen.png" "file://$(realpath "$out")/report.html" \
            >/dev/null 2>&1 \
            && echo "demo: first screen of the report in $out/report-first-screen.png" \
            || echo "demo: $browser took no screenshot"
        break
    fi
done
echo
echo "demo: report in $out/ (report.html, summary.json, tracking.csv, figures fig6_homing_xy.svg, fig7_homing_calibration.svg, fig8a_path_xy.svg, fig8b_torques.svg, fig8c_tracking_error.svg, fig9_solve_time.svg, fig10_bus_load.svg, bus.candump)"
[ "$rc" = 0 ] && echo "demo: every phase succeeded" || echo "demo: FAILED (exit $rc); see $out/gateway.log"
exit "$rc"
