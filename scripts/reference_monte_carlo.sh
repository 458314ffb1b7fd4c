#!/usr/bin/env bash
# The Monte Carlo of the uncertainty budget (docs/uncertainty.md): at each marker survey error,
# RUNS runs of SECONDS of the paper's rig at 50 Hz with a tactical gyro, every error redrawn in
# every run (survey, marker pixels, beam angles, attitude noise), the cameras calibrated afresh
# (each on its own, and the rig self-calibrated, on the same runs), the gyro fitted and its budget
# made; prints the Markdown tables of docs/uncertainty.md.
#
# Further options go to the example: `--source rendered --bin 2` renders every run's images and
# runs the production chain on them (calibration from the rendered markers, self-calibration,
# pipeline, gyro fit, budget).
#
#   scripts/reference_monte_carlo.sh [RUNS] [SECONDS] [SURVEY_MM,...] [OPTION ...]
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-8}"
seconds="${2:-20}"
survey="${3:-0,0.1,0.3,0.5}"
shift $(( $# < 3 ? $# : 3 ))
cargo run --release --locked -q -p gyrocal-sim --example reference_monte_carlo -- \
    --runs "$runs" --seconds "$seconds" --rate-hz 50 --survey-mm "$survey" "$@"
