#!/usr/bin/env bash
# Every test of the project, from a fresh clone: the README's test command and
# what CI runs (.ci/run calls this and nothing else).
#
# Stages, each fatal on failure:
#   1. lint:    cargo fmt --check, cargo clippy -D warnings
#   2. tests:   every unit, property and system test of the workspace
#   3. interop: python-can and python canopen against the project (venv made
#               here), tshark reading its pcapng captures (apt, when missing)
#   4. fuzz:    a short run of every fuzz target (scripts/fuzz.sh)
#   5. vcan:    real kernel SocketCAN (vcan0), natively or in a virtme-ng VM
#
# Ends (also on a failure) with a table of the stages and their wall times.
# The nextest profile `ci` is in .config/nextest.toml (a time limit per test,
# at most two simulated worlds at once, failures repeated at the end).
#
# Set-up it does itself: Python packages into .venv (scripts/python-env.sh).
# Nothing is skipped silently: a stage that cannot run fails.
set -euo pipefail
cd "$(dirname "$0")/.."

started=$(date +%s)
# Each stage's name and start; the table at the end gives their wall times.
names=(); starts=()
stage() {
    names+=("$*"); starts+=("$(date +%s)")
    printf '\n=== %s (at %d s) ===\n' "$*" "$(( $(date +%s) - started ))"
}
table() {
    local i end
    printf '\n%-72s %8s\n' "stage" "wall s"
    for i in "${!names[@]}"; do
        end=${starts[$((i + 1))]:-$(date +%s)}
        printf '%-72s %8d\n' "${names[$i]:0:72}" "$(( end - starts[i] ))"
    done
    printf '%-72s %8d\n' "total" "$(( $(date +%s) - started ))"
}
# On failure too: the table says how far it got.
trap table EXIT

stage "lint: cargo fmt --check"
cargo fmt --all --check

stage "lint: cargo clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings

stage "build: the binaries the system tests and the interop stages run"
# One debug build; no test or script builds again (the vcan stage builds
# the release binaries it boots with).
cargo build --workspace --locked --bins --examples
target_dir=${CARGO_TARGET_DIR:-target}
[[ $target_dir == /* ]] || target_dir="$PWD/$target_dir"
export MOVING_SLIDE_BINS="$target_dir/debug"
export DRIVE_SIM_BIN="$MOVING_SLIDE_BINS/drive-sim"

stage "tests: workspace"
if command -v cargo-nextest >/dev/null 2>&1; then
    cargo nextest run --workspace --locked --no-fail-fast --profile ci
    cargo test --workspace --locked --doc
else
    cargo test --workspace --locked --no-fail-fast
fi

for s in scripts/interop.sh scripts/interop-canopen.sh scripts/interop-eds.sh scripts/interop-wireshark.sh; do
    stage "interop: $s"
    bash "$s"
done

stage "fuzz: every parser that reads the bus or a file (scripts/fuzz.sh)"
bash scripts/fuzz.sh "${FUZZ_SECONDS:-10}"

stage "vcan: real SocketCAN (scripts/vcan-tests.sh)"
bash scripts/vcan-tests.sh

printf '\n=== all stages passed in %d s ===\n' "$(( $(date +%s) - started ))"
