#!/usr/bin/env bash
# What the paper's free swing resolves of the rate model's further terms (the scale factors'
# asymmetry and nonlinearity, the g-squared term), optimised build; prints the tables and
# writes them into docs/rate-model-monte-carlo.md. For each grade in GRADES, RUNS spot-level
# runs of SECONDS of the binned paper rig (example
# crates/gyrocal-sim/examples/rate_model_monte_carlo.rs) with the simulator's gyro of that
# grade, its errors drawn per run at the grade's magnitudes (docs/simulator.md, "Gyro"), each
# fitted three times: the static model, with the asymmetry and nonlinearity, and with the
# g-squared term too.
#
# Usage: scripts/rate_model_monte_carlo.sh [RUNS] [SECONDS] [GRADES]
# Defaults: 6 600 "consumer tactical navigation" (about 10 minutes on two cores).
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-6}
seconds=${2:-600}
grades=${3:-consumer tactical navigation}

doc=docs/rate-model-monte-carlo.md
{
    echo "# The rate model's further terms on the free swing: Monte Carlo"
    echo
    echo "Written by \`scripts/rate_model_monte_carlo.sh $runs $seconds \"$grades\"\` on $(date -u +%Y-%m-%d)."
    echo "Per fit: how many estimated parameters lie within 3 standard deviations of the truth,"
    echo "the NSE (normalised squared error of the estimated parameters; their number expected),"
    echo "and per further coefficient the RMS of the drawn truth, the mean reported standard"
    echo "deviation, on how many axes the truth exceeds 3 of them (resolved) and on how many the"
    echo "estimate lies within 3 of them. docs/gyro.md, \"The rate model's further terms\", reads"
    echo "the tables."
    echo
} >"$doc.tmp"
for grade in $grades; do
    log=$(cargo run --release --locked -p gyrocal-sim --example rate_model_monte_carlo -- \
        --runs "$runs" --seconds "$seconds" --grade "$grade" 2>&1)
    out=$(printf '%s\n' "$log" | sed -n '/^grade /,$p')
    printf '%s\n\n' "$out" >&2
    {
        echo "## $grade grade"
        echo
        echo '```text'
        echo "$out"
        echo '```'
        echo
    } >>"$doc.tmp"
done
mv "$doc.tmp" "$doc"
