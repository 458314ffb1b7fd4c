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
#    PIPELINE_RUNS runs of SECONDS per grade in GRADES;
# 3. speckled images (the same example, --source rendered): the tactical gyro with the attitude
#    measured by the whole image pipeline from rendered images whose spots speckle (fixed to
#    the screens, then new every frame) at each contrast of SPECKLE_CONTRASTS; SPECKLE_RUNS runs
#    of SPECKLE_SECONDS.
#
# Usage: scripts/gyro_monte_carlo.sh [RUNS] [SECONDS] [PIPELINE_RUNS] [GRADES] [SPECKLE_RUNS]
#        [SPECKLE_SECONDS] [SPECKLE_CONTRASTS]
# Defaults: 100 600 10 "tactical navigation consumer" 16 20 "0.3 0.6" (about an hour on two
# cores: a ten-minute run at the spot level takes about 90 s of one core, most of it the
# centroid bounds; a rendered run of 20 s about a minute).
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-100}
seconds=${2:-600}
pipeline_runs=${3:-10}
grades=${4:-tactical navigation consumer}
speckle_runs=${5:-16}
speckle_seconds=${6:-20}
speckle_contrasts=${7:-0.3 0.6}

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
    echo "Written by \`scripts/gyro_monte_carlo.sh $runs $seconds $pipeline_runs \"$grades\" $speckle_runs $speckle_seconds \"$speckle_contrasts\"\` on $(date -u +%Y-%m-%d)."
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

# The speckled attitude's noise hides a tactical gyro's rate noise (the fit reports it only
# bounded): the datasheet value is given, as for the navigation grade. Each contrast with the
# pattern fixed to the screens, then with a new pattern every frame (a rotating diffuser).
for contrast in $speckle_contrasts; do
    for per_frame in false true; do
        log=$(cargo run --release --locked -p gyrocal-sim --example pipeline_monte_carlo -- \
            --source rendered --speckle "$contrast" --per-frame "$per_frame" \
            --runs "$speckle_runs" --seconds "$speckle_seconds" --grade tactical \
            --rate-noise known 2>&1) || status=$?
        pattern="fixed to the screens"
        [ "$per_frame" = true ] && pattern="a new pattern every frame"
        section "Speckled images, contrast $contrast, $pattern: tactical grade (\`gyrocal-sim\` example \`pipeline_monte_carlo --source rendered\`)" "$log"
    done
done
mv "$doc.tmp" "$doc"
exit "$status"
