#!/usr/bin/env bash
# The soak: the main job (scripts/demo.sh: `gateway run --identify --pace
# fast` on a fresh `drive-sim up` world) N times back to back, one world per
# run, with whatever load the machine has (run a parallel build beside it to
# load it). Every run's report stays in out/soak/seed-K/; one line per run in
# out/soak/soak.tsv: seed, exit code, wall time, the 1-minute load average
# at its start and end, and the failure (summary.json's `failure`, or the
# gateway log's last error when there is no summary).
#
#   scripts/soak.sh [N] [FIRST_SEED]     # default 20 runs from seed 1
#
# Exit code 0 only when every run succeeded.
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-20}
first=${2:-1}
out=out/soak
mkdir -p "$out"
tsv="$out/soak.tsv"
printf 'seed\texit\twall_s\tload_start\tload_end\tfailure\n' > "$tsv"
failed=0
for k in $(seq "$first" $(( first + n - 1 ))); do
    dir="$out/seed-$k"
    load_start=$(cut -d' ' -f1 /proc/loadavg)
    t0=$(date +%s)
    rc=0
    DEMO_OUT="$dir" scripts/demo.sh "$k" > "$out/seed-$k.out" 2>&1 || rc=$?
    wall=$(( $(date +%s) - t0 ))
    load_end=$(cut -d' ' -f1 /proc/loadavg)
    why=$(python3 - "$dir/summary.json" "$dir/gateway.log" <<'PY'
import json, sys
try:
    s = json.load(open(sys.argv[1]))
    print(s.get("failure") or ("" if s.get("finished", True) else "did not finish"))
except (OSError, ValueError):
    try:
        errs = [l for l in open(sys.argv[2], errors="replace") if "ERROR" in l]
        print(errs[-1].strip()[:200] if errs else "no summary.json")
    except OSError:
        print("no summary.json, no gateway log")
PY
)
    printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$k" "$rc" "$wall" "$load_start" "$load_end" "$why" >> "$tsv"
    echo "soak: seed $k exit $rc in ${wall} s (load $load_start -> $load_end) ${why}"
    [ "$rc" = 0 ] || failed=$(( failed + 1 ))
done
echo "soak: $(( n - failed )) of $n runs succeeded; $tsv"
[ "$failed" = 0 ]
