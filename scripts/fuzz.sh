#!/usr/bin/env bash
# Fuzz every parser that reads the bus or a file (cargo-fuzz / libFuzzer).
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]
#
# Default: 10 s for each target in fuzz/Cargo.toml, as scripts/test.sh runs
# it. A longer run, e.g. `scripts/fuzz.sh 600`, is documented in
# docs/RELIABILITY.md. Exits non-zero on the first crash (the crashing input
# is left in fuzz/artifacts/TARGET/), on a run that fails without one, on a
# target that executes no input, and when there is no target.
#
# Only the machine's stable toolchain exists: cargo-fuzz needs nightly-only
# flags (-Zsanitizer=address), which RUSTC_BOOTSTRAP=1 unlocks on stable.
# cargo-fuzz itself is installed from crates.io when missing.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
secs=${1:-10}
shift || true
if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz.sh: installing cargo-fuzz (a few minutes, once)" >&2
    t0=$SECONDS
    cargo install cargo-fuzz --version 0.13.2 --locked
    echo "fuzz.sh: install step: cargo-fuzz in $((SECONDS - t0)) s" >&2
else
    echo "fuzz.sh: install step: cargo-fuzz already installed (0 s)" >&2
fi
export RUSTC_BOOTSTRAP=1
cd "$repo/fuzz"
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(cargo fuzz list)
fi
if [ ${#targets[@]} -eq 0 ]; then
    echo "fuzz.sh: no fuzz target found (cargo fuzz list is empty)" >&2
    exit 1
fi
cargo fuzz build -O
log=$(mktemp)
trap 'rm -f "$log"' EXIT
total=0
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    # fuzz/seeds/TARGET (committed): valid inputs of each kind and the
    # inputs of earlier findings, read first; new inputs go to the
    # working corpus fuzz/corpus/TARGET (not committed).
    seeds=()
    [ -d "seeds/$t" ] && seeds=("seeds/$t")
    echo "fuzz.sh: $t for ${secs}s" >&2
    rc=0
    cargo fuzz run -O "$t" "corpus/$t" "${seeds[@]}" -- -max_total_time="$secs" -print_final_stats=1 \
        > "$log" 2>&1 || rc=$?
    grep -E '^(Done|stat::number_of_executed_units)|ERROR|panicked|SUMMARY' "$log" || true
    if [ -n "$(ls -A "artifacts/$t" 2>/dev/null)" ]; then
        echo "fuzz.sh: $t crashed; input in fuzz/artifacts/$t/" >&2
        exit 1
    fi
    # a run that failed without a crash input (a build or start-up error)
    # or that executed nothing is a failure too
    if [ "$rc" != 0 ]; then
        echo "fuzz.sh: $t: cargo fuzz run failed (exit $rc); its last lines:" >&2
        tail -20 "$log" >&2
        exit 1
    fi
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    if ! [ "${execs:-0}" -gt 0 ] 2>/dev/null; then
        echo "fuzz.sh: $t executed no input" >&2
        tail -20 "$log" >&2
        exit 1
    fi
    total=$(( total + execs ))
done
echo "fuzz.sh: ${#targets[@]} targets, $total inputs executed, no crash"
