#!/usr/bin/env bash
# Homing campaign (paper §3, Fig. 6): N seeded random start poses, each over
# the real processes — `drive-sim up` (hub on a free loopback port, plant, four
# drives) and `gateway run --pace fast` — then `gateway campaign-report`
# aggregates success, limit hits, faults, origin errors, the RMS of the return
# error and the largest start-pose error, and draws Fig. 6 from several runs.
#
#   scripts/homing-campaign.sh [N=100] [FIRST_SEED=1] [OUT=out/campaign]
#
# BIN=DIR uses prebuilt binaries instead of building. GATEWAY_ARGS adds
# options to every `gateway run`, e.g. GATEWAY_ARGS=--identify (the start pose
# is then also reconstructed over the identified geometry, campaign.json's
# identified_start_pose_*). WORLD_ARGS adds options to every `drive-sim up`,
# e.g. WORLD_ARGS=--ideal (the ideal world; the realistic one is the default).
# Children are started by this script and stopped by their PIDs (never by name).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-100}
FIRST=${2:-1}
OUT=${3:-out/campaign}
PROFILE=${PROFILE:-release}
if [[ -n ${BIN:-} ]]; then
    echo "using prebuilt binaries in $BIN"
elif [[ $PROFILE == release ]]; then
    cargo build --release -p drive-sim -p gateway --bins
    BIN=${CARGO_TARGET_DIR:-target}/release
else
    cargo build -p drive-sim -p gateway --bins
    BIN=${CARGO_TARGET_DIR:-target}/debug
fi
mkdir -p "$OUT"
read -r -a world <<< "${WORLD_ARGS:-}"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()'; }
SIM_PID=
cleanup() { if [[ -n $SIM_PID ]]; then kill "$SIM_PID" 2>/dev/null || true; wait "$SIM_PID" 2>/dev/null || true; fi; }
trap cleanup EXIT
dirs=()
for ((seed = FIRST; seed < FIRST + N; seed++)); do
    d="$OUT/seed-$seed"
    rm -rf "$d"; mkdir -p "$d"
    port=$(free_port)
    bus="socketcand://127.0.0.1:$port/can0"
    "$BIN/drive-sim" up --bus "$bus" --seed "$seed" --initial-pose random \
        --truth "$d/truth.csv" --calibration "$d/calibration.toml" "${world[@]}" >"$d/drive-sim.log" 2>&1 &
    SIM_PID=$!
    for _ in $(seq 150); do [[ -f $d/calibration.toml ]] && break; sleep 0.1; done
    sleep 0.3
    start=$(date +%s)
    # The campaign is about homing, calibration and verification:
    # the short path of the vcan stage keeps the tracking part brief.
    # shellcheck disable=SC2086 # GATEWAY_ARGS is a list of options
    if timeout 1200 "$BIN/gateway" run ${GATEWAY_ARGS:-} --path scripts/vcan-path.ngc --bus "$bus" --pace fast \
        --calibration-data "$d/calibration.toml" \
        --truth "$d/truth.csv" --report-dir "$d" >"$d/gateway.out" 2>"$d/gateway.log"; then rc=0; else rc=$?; fi
    cleanup; SIM_PID=
    printf 'seed %d: gateway exit %d in %d s\n' "$seed" "$rc" "$(( $(date +%s) - start ))"
    rm -f "$d/telemetry.csv.gz"; gzip -f "$d/telemetry.csv" 2>/dev/null || true
    dirs+=("$d")
done
"$BIN/gateway" campaign-report --out "$OUT" --paths 8 "${dirs[@]}"
