#!/usr/bin/env bash
# Which chunk compression to record with, measured: the same simulated recording (the paper's rig,
# BIN x BIN binned, SECONDS of spots at 200 Hz, no calibration sequence) written with each chunk
# compression, then for each file its size, what `gyrocal inspect` measures reading it costs
# (one core), and the wall time of `gyrocal attitude` on it (all cores; best of three, the file in
# the page cache). Prints a Markdown table (docs/recording-format.md, "Which compression to record
# with", holds its result). Release build.
#
# Usage: scripts/compression_advice.sh [SECONDS] [BIN]
# Defaults: 2 2 (about a minute on two cores).
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-2}
bin=${2:-2}
cargo build --release --locked -p gyrocal-cli >&2
target=${CARGO_TARGET_DIR:-target}
gyrocal="$target/release/gyrocal"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# Wall time of a command (s), best of three.
best_of_three() {
    local best=""
    for _ in 1 2 3; do
        local t0 t1
        t0=$(date +%s.%N)
        "$@" >/dev/null 2>&1
        t1=$(date +%s.%N)
        best=$(python3 -c "t = $t1 - $t0; b = '$best'; print(min(t, float(b)) if b else t)")
    done
    printf '%.3f' "$best"
}

echo "| chunks | file (MiB) | ratio to none | simulate (s) | reading, one core (MB/s of records) | \`attitude\` (s) | times real time |"
echo "|---|---|---|---|---|---|---|"
none_size=""
for c in none lz4 zstd; do
    rec="$work/$c.mcap"
    sim=$(best_of_three "$gyrocal" simulate -o "$rec" --duration-s "$seconds" --bin "$bin" \
        --frames-per-marker 0 --compression "$c" --quiet --force)
    size=$(stat -c %s "$rec")
    [ -z "$none_size" ] && none_size=$size
    rate=$("$gyrocal" inspect "$rec" --json | python3 -c '
import json, sys
r = json.load(sys.stdin).get("reading_cost") or []
print(", ".join("%.0f" % (x["records_bytes_per_s"] / 1e6) for x in r) or "-")')
    att=$(best_of_three "$gyrocal" attitude "$work/$c.rig.toml" "$rec" -o "$work/$c.att.mcap" --force --quiet)
    python3 -c "
size, none, att, sec = $size, $none_size, $att, $seconds
print('| $c | %.1f | %.2f | $sim | $rate | %.3f | %.2f |' % (size / 2**20, size / none, att, sec / att))"
done
