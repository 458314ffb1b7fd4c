#!/usr/bin/env bash
# Runs every fuzz target (fuzz/fuzz_targets) for SECONDS each, all at once, then merges what they
# found into the kept corpus (fuzz/corpus, minimised) and copies any crash, timeout or
# out-of-memory input into fuzz/regressions, where the normal test command replays it.
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
#
# Usage: scripts/fuzz.sh [SECONDS] [TARGET...]   (default 3600 s, every target)
# Limits: 10 s per input, 1 GiB per allocation, 2 GiB resident.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-3600}
shift || true
targets=("$@")
[ "${#targets[@]}" -gt 0 ] || targets=(recording text_inputs estimators)

(cd fuzz && cargo +nightly fuzz build -O)
bin=fuzz/target/x86_64-unknown-linux-gnu/release
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for t in "${targets[@]}"; do
    mkdir -p "fuzz/corpus/$t" "$work/$t/new" "$work/$t/artifacts"
    # New inputs go to a scratch directory; the kept corpus is read-only seed material here.
    "$bin/$t" "$work/$t/new" "fuzz/corpus/$t" -max_total_time="$seconds" -timeout=10 \
        -malloc_limit_mb=1024 -rss_limit_mb=2048 -print_final_stats=1 \
        -artifact_prefix="$work/$t/artifacts/" >"$work/$t/log" 2>&1 &
done
wait || true
for t in "${targets[@]}"; do
    log="$work/$t/log"
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 || true)
    found=$(find "$work/$t/artifacts" -type f | wc -l)
    printf '%-12s %8s s  %10s executions  %s  %s crash/timeout/oom inputs\n' \
        "$t" "$seconds" "$execs" "$cov" "$found"
    if [ "$found" -gt 0 ]; then
        mkdir -p "fuzz/regressions/$t"
        cp "$work/$t/artifacts/"* "fuzz/regressions/$t/"
        grep -m1 -A3 -E 'panicked|ERROR: libFuzzer' "$log" || true
    fi
    # Keep a minimal corpus covering what the old one and this run's finds cover.
    mkdir -p "$work/$t/min"
    "$bin/$t" -set_cover_merge=1 -timeout=10 -malloc_limit_mb=1024 -rss_limit_mb=2048 \
        "$work/$t/min" "fuzz/corpus/$t" "$work/$t/new" >/dev/null 2>&1
    rm -rf "fuzz/corpus/$t"
    mv "$work/$t/min" "fuzz/corpus/$t"
    echo "             corpus: $(find "fuzz/corpus/$t" -type f | wc -l) inputs"
done
