#!/usr/bin/env bash
# Homing campaign (paper §3, Fig. 6): N seeded random start poses, each over
# the real processes — `drive-sim up` (hub on a free loopback port, plant, four
# drives) and `gateway run --pace fast` — then `gateway campaign-report`
# aggregates success, limit hits, faults, origin errors, the RMS of the return
# error and the largest start-pose error, and draws Fig. 6 from several runs.
#
#   scripts/homing-campaign.sh [-j JOBS] [N=100] [FIRST_SEED=1] [OUT=out/campaign]
#
# -j JOBS runs that many worlds side by side (default 1), each with its own
# hub on its own free loopback port and its own directory; the results are
# merged in seed order whatever order the runs end in. On this 2-core
# machine -j 2 uses both cores (BENCHMARKS.md, "Campaigns").
#
# BIN=DIR uses prebuilt binaries instead of building. GATEWAY_ARGS adds
# options to every `gateway run`, e.g. GATEWAY_ARGS=--identify (the start pose
# is then also reconstructed over the identified geometry, campaign.json's
# identified_start_pose_*). WORLD_ARGS adds options to every `drive-sim up`,
# e.g. WORLD_ARGS=--ideal (the ideal world; the realistic one is the default).
# Children are started by this script and stopped by their PIDs (never by name).
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=1
while getopts "j:" opt; do
    case $opt in
        j) JOBS=$OPTARG ;;
        *) echo "usage: $0 [-j JOBS] [N] [FIRST_SEED] [OUT]" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
if ! [[ $JOBS =~ ^[1-9][0-9]*$ ]]; then
    echo "homing-campaign: -j wants a positive number of worlds side by side, got '$JOBS'" >&2
    exit 2
fi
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

# One seed: its world, its gateway run, a line when it ends. Runs in a
# subshell of its own (side by side with -j); a TERM or INT stops its two
# children (the waits below are interruptible, a foreground child is not).
run_seed() {
    local seed=$1 d="$OUT/seed-$1" sim= gw= rc port bus start attempt
    stop() {
        [[ -n $gw ]] && { kill "$gw" 2>/dev/null || true; wait "$gw" 2>/dev/null || true; }
        [[ -n $sim ]] && { kill "$sim" 2>/dev/null || true; wait "$sim" 2>/dev/null || true; }
        gw=; sim=
    }
    trap stop EXIT
    trap 'exit 143' TERM INT
    rm -rf "$d"; mkdir -p "$d"
    # A free port can be taken by a world beside this one before its hub
    # binds it: then the simulator does not come up, and a new port is tried.
    for attempt in 1 2 3; do
        port=$(free_port)
        bus="socketcand://127.0.0.1:$port/can0"
        "$BIN/drive-sim" up --sched-batch --bus "$bus" --seed "$seed" --initial-pose random \
            --truth "$d/truth.csv" --calibration "$d/calibration.toml" "${world[@]}" >"$d/drive-sim.log" 2>&1 &
        sim=$!
        for _ in $(seq 150); do
            [[ -f $d/calibration.toml ]] && break
            kill -0 "$sim" 2>/dev/null || break
            sleep 0.1
        done
        [[ -f $d/calibration.toml ]] && kill -0 "$sim" 2>/dev/null && break
        stop; rm -f "$d/calibration.toml"
        echo "seed $seed: the simulator did not start on port $port (attempt $attempt); see $d/drive-sim.log" >&2
    done
    if [[ -z $sim ]]; then
        printf 'seed %d: the simulator did not start\n' "$seed"
        return 1
    fi
    sleep 0.3
    start=$(date +%s)
    # The campaign is about homing, calibration and verification:
    # the short path of the vcan stage keeps the tracking part brief.
    # shellcheck disable=SC2086 # GATEWAY_ARGS is a list of options
    timeout 1200 "$BIN/gateway" run ${GATEWAY_ARGS:-} --path scripts/vcan-path.ngc --bus "$bus" --pace fast \
        --calibration-data "$d/calibration.toml" \
        --truth "$d/truth.csv" --report-dir "$d" >"$d/gateway.out" 2>"$d/gateway.log" &
    gw=$!
    if wait "$gw"; then rc=0; else rc=$?; fi
    gw=
    stop
    printf 'seed %d: gateway exit %d in %d s\n' "$seed" "$rc" "$(( $(date +%s) - start ))"
    rm -f "$d/telemetry.csv.gz"; gzip -f "$d/telemetry.csv" 2>/dev/null || true
}

workers=()
cleanup() {
    local p
    for p in "${workers[@]}"; do kill "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
}
trap cleanup EXIT
trap 'exit 143' TERM INT
campaign_start=$(date +%s)
dirs=()
for ((seed = FIRST; seed < FIRST + N; seed++)); do
    while (( $(jobs -rp | wc -l) >= JOBS )); do wait -n || true; done
    run_seed "$seed" &
    workers+=($!)
    dirs+=("$OUT/seed-$seed")
done
wait || true
workers=()
echo "homing-campaign: $N seeds with -j $JOBS in $(( $(date +%s) - campaign_start )) s of wall time"
"$BIN/gateway" campaign-report --out "$OUT" --paths 8 "${dirs[@]}"
