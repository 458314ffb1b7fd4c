#!/usr/bin/env bash
# Monte Carlo of the gyro calibration, optimised build; prints the statistics and writes them
# into docs/gyro-monte-carlo.md. Two studies:
#
# 1. the analytic scenario (example crates/gyrocal-core/examples/tactical_monte_carlo.rs): a
#    fixed tactical gyro at 400 Hz, attitude at 100 Hz with 5" isotropic noise; RUNS runs of
#    SECONDS;
# 2. the image pipeline's noise (example crates/gyrocal-sim/examples/pipeline_monte_carlo.rs):
#    the paper rig's
#    cameras, spots carrying the centroid noise the pipeline achieves, the pipeline's own
#    association and attitude with its covariances, and the simulator's gyro of each grade
#    (errors drawn per run, with bias instability, rate random walk, quantisation);
#    PIPELINE_RUNS runs of SECONDS per grade in GRADES.
#
# Usage: scripts/gyro_monte_carlo.sh [RUNS] [SECONDS] [PIPELINE_RUNS] [GRADES]
# Defaults: 100 600 10 "tactical navigation consumer" (about 40 minutes on two cores: a
# ten-minute run at the spot level takes about 90 s of one core, most of it the centroid bounds).
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-100}
seconds=${2:-600}
pipeline_runs=${3:-10}
grades=${4:-tactical navigation consumer}

# Each study checks what its runs must show (`checks passed`, or the panic naming the failed
# check); the statistics are kept whether it passes or not.
status=0
section() { # title, log
    local out verdict
    out=$(printf '%s\n' "$2" | sed -n '/^\(runs\|grade\) /,/^typical/p')
    verdict=$(printf '%s\n' "$2" | grep -E "panicked|^checks passed" | head -3)
    printf '%s\n%s\n' "$out" "$verdict" >&2
    {
        echo "## $1"
        echo
        echo '```text'
        echo "$out"
        echo "$verdict"
        echo '```'
        echo
    } >>"$doc.tmp"
}

doc=docs/gyro-monte-carlo.md
{
    echo "# Gyro calibration: Monte Carlo"
    echo
    echo "Written by \`scripts/gyro_monte_carlo.sh $runs $seconds $pipeline_runs \"$grades\"\` on $(date -u +%Y-%m-%d)."
    echo "Each estimate's error is compared with its reported standard deviation; the NSE is"
    echo "the normalised squared error of the estimated parameters (22 expected)."
    echo
} >"$doc.tmp"

log=$(cargo run --release --locked -p gyrocal-core --example tactical_monte_carlo -- \
    --runs "$runs" --seconds "$seconds" 2>&1) || status=$?
section "Analytic scenario: tactical gyro, 5\" attitude noise (\`gyrocal-core\` example \`tactical_monte_carlo\`)" "$log"

for grade in $grades; do
    # A navigation gyro's rate noise is below what 10" of attitude noise resolves: the
    # calibration is given its datasheet value (the simulated one), as a user would.
    rate_noise=estimated
    [ "$grade" = navigation ] && rate_noise=known
    log=$(cargo run --release --locked -p gyrocal-sim --example pipeline_monte_carlo -- \
        --runs "$pipeline_runs" --seconds "$seconds" --grade "$grade" \
        --rate-noise "$rate_noise" 2>&1) || status=$?
    section "The image pipeline's noise: $grade grade (\`gyrocal-sim\` example \`pipeline_monte_carlo\`)" "$log"
done
mv "$doc.tmp" "$doc"
exit "$status"
