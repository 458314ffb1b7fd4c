#!/usr/bin/env bash
# Monte Carlo of the gyro calibration (tactical grade, 5" attitude noise at 100 Hz, 400 Hz gyro):
# RUNS runs of SECONDS each (defaults 100 and 600), optimised build; prints the statistics and
# writes them into docs/gyro-monte-carlo.md.
#
# Usage: scripts/gyro_monte_carlo.sh [RUNS] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-100}
seconds=${2:-600}
# The test asserts what the runs must show; its statistics are kept whether it passes or not.
status=0
log=$(GYROCAL_MC_RUNS=$runs GYROCAL_MC_SECONDS=$seconds \
    cargo test --release --locked -p gyrocal-core --test gyro_calibration \
    monte_carlo_of_the_tactical_scenario -- --nocapture 2>&1) || status=$?
out=$(printf '%s\n' "$log" | sed -n '/^runs /,/^typical/p')
verdict=$(printf '%s\n' "$log" | grep -E "panicked|test result" | head -3)
echo "$out"
echo "$verdict"
{
    echo "# Gyro calibration: Monte Carlo"
    echo
    echo "Written by \`scripts/gyro_monte_carlo.sh $runs $seconds\` on $(date -u +%Y-%m-%d)"
    echo "(the scenario: \`crates/gyrocal-core/tests/gyro_calibration.rs\`, \`monte_carlo_of_the_tactical_scenario\`)."
    echo
    echo '```text'
    echo "$out"
    echo "$verdict"
    echo '```'
} > docs/gyro-monte-carlo.md
exit "$status"
