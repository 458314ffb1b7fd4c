#!/usr/bin/env bash
# Peak memory of `gyrocal attitude` against the recording's length: simulates two recordings of
# the paper's rig, one four times as long as the other, computes the attitude of each and prints
# the peak resident memory of each run and their ratio. The pipeline reads the recording through
# the MCAP index and keeps two batches of frames in memory, so the ratio stays near 1.
#
# Usage: scripts/bench_memory.sh [SHORT_SECONDS] [BIN]   (defaults 5 and 2)
set -euo pipefail
cd "$(dirname "$0")/.."
short=${1:-5}
bin=${2:-2}
long=$(python3 -c "print($short * 4)")
cargo build --release --locked -p gyrocal-cli
gyrocal=${CARGO_TARGET_DIR:-target}/release/gyrocal
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
declare -A rss
for d in "$short" "$long"; do
    "$gyrocal" simulate -o "$work/r$d.mcap" --bin "$bin" --duration-s "$d" --frames-per-marker 0 \
        >/dev/null 2>&1
    size=$(stat -c %s "$work/r$d.mcap")
    json=$("$gyrocal" attitude "$work/r$d.rig.toml" "$work/r$d.mcap" -o "$work/a$d.mcap" --json)
    read -r frames posed peak secs < <(python3 -c '
import json, sys
d = json.loads(sys.argv[1])
print(d["summary"]["frames"], d["summary"]["posed"], d["peak_rss_bytes"], round(d["seconds"], 2))' "$json")
    rss[$d]=$peak
    printf '%6s s: recording %6.1f MiB, %5d frames (%5d posed) in %6s s, peak RSS %6.1f MiB\n' \
        "$d" "$(python3 -c "print($size / 2**20)")" "$frames" "$posed" "$secs" \
        "$(python3 -c "print($peak / 2**20)")"
done
python3 - "$short" "$long" "${rss[$short]}" "${rss[$long]}" <<'PY'
import sys
s, l, a, b = sys.argv[1:]
print(f"peak RSS ratio, {l} s / {s} s: {int(b) / int(a):.3f}")
PY
