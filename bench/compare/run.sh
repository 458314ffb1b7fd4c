#!/usr/bin/env bash
# Compares gyrocal with its peers on identical inputs in one run and prints the table of ratios
# (docs/benchmarks.md): calibration (OpenCV calibrateCamera), triangulation (OpenCV
# undistortPoints + triangulatePoints), spot detection (OpenCV threshold, connected components,
# moments; and the memory read bandwidth), reading recordings (Python mcap +
# mcap-ros2-support), gyro calibration of an hour of data, and the whole pipeline against real
# time. Run on demand from the repository root or anywhere in it; not part of CI.
#
# Builds the release CLI, the `peers` benchmark of gyrocal-io and the Python wheel; installs
# opencv-python-headless, numpy, mcap, mcap-ros2-support and maturin into a venv under the
# target directory; writes the table to TARGET/bench-compare/table.md (raw results beside it, in
# table.json) or to the file given as the first argument.
#
# Usage: bench/compare/run.sh [TABLE.md]
set -euo pipefail
cd "$(dirname "$0")/../.."
target=${CARGO_TARGET_DIR:-target}
case "$target" in /*) ;; *) target="$(pwd)/$target" ;; esac
work="$target/bench-compare"
out=${1:-$work/table.md}
mkdir -p "$work"

step() { printf '\n==> %s\n' "$*" >&2; }

step "release builds: gyrocal, peers"
cargo build --release --locked -p gyrocal-cli
gyrocal="$target/release/gyrocal"
# `cargo bench --no-run` builds the benchmark and names its executable in the JSON messages.
peers=$(cargo bench --locked -p gyrocal-io --bench peers --no-run --message-format=json |
    python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "peers" and m.get("executable"):
        print(m["executable"])')
[ -x "$peers" ] || { echo "run.sh: the peers benchmark was not built" >&2; exit 1; }

step "Python environment with the peers"
venv="$target/venv-compare"
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
pip_install() { "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$@"; }
packages=(opencv-python-headless numpy mcap mcap-ros2-support "maturin>=1.9.4,<2")
pip_install "${packages[@]}" || pip_install --no-cache-dir "${packages[@]}"

step "gyrocal wheel"
rm -rf "$work/wheels"
"$venv/bin/maturin" build --release --locked -m crates/gyrocal-py/Cargo.toml -o "$work/wheels"
"$venv/bin/python" -m pip install --quiet --force-reinstall --no-deps "$work"/wheels/gyrocal-*.whl

step "comparisons"
# One thread for NumPy's BLAS and OpenMP: their idle worker threads spin and take a core from
# whichever tool is being timed (the comparisons set OpenCV to one thread themselves).
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
"$venv/bin/python" bench/compare/compare.py --gyrocal "$gyrocal" --peers "$peers" --work "$work" \
    --out "$out" --command "bench/compare/run.sh"
