#!/usr/bin/env bash
# Fuzz every parser that reads the bus or a file (cargo-fuzz / libFuzzer).
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]
#
# Default: 10 s for each target in fuzz/Cargo.toml, as scripts/test.sh runs
# it. A longer run, e.g. `scripts/fuzz.sh 600`, is documented in
# docs/RELIABILITY.md. Exits non-zero on the first crash; the crashing input
# is left in fuzz/artifacts/TARGET/.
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
    cargo install cargo-fuzz --version 0.13.2 --locked
fi
export RUSTC_BOOTSTRAP=1
cd "$repo/fuzz"
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(cargo fuzz list)
fi
cargo fuzz build -O
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    echo "fuzz.sh: $t for ${secs}s" >&2
    cargo fuzz run -O "$t" "corpus/$t" -- -max_total_time="$secs" -print_final_stats=1 2>&1 \
        | grep -E '^(Done|stat::number_of_executed_units)|ERROR|panicked|SUMMARY' || true
    if [ -n "$(ls -A "artifacts/$t" 2>/dev/null)" ]; then
        echo "fuzz.sh: $t crashed; input in fuzz/artifacts/$t/" >&2
        exit 1
    fi
done
echo "fuzz.sh: ${#targets[@]} targets, no crash"
