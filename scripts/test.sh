#!/usr/bin/env bash
# Runs every test: the Rust workspace (core, io, CLI, viewer's headless UI tests, bindings),
# the core's no_std builds, then the Python package built as a wheel into a local venv and
# tested with pytest, along with the CLI's outputs (debug build, passed as GYROCAL_BIN). Needs
# cargo and python3 (3.9 or later) with venv; fetches crates and Python packages from their
# registries.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

step "Rust tests (all crates)"
cargo test --workspace --locked

step "gyrocal-core without std (no allocator, then alloc only)"
cargo build -p gyrocal-core --no-default-features --locked
cargo build -p gyrocal-core --no-default-features --features alloc --locked

step "Python wheel in a fresh virtual environment"
venv=target/venv-test
python3 -m venv "$venv"
# The venv's bundled pip is enough for these packages; not upgrading it keeps one download (and
# one way for a mirror to fail) out of the run. A failed install is retried once, afresh.
pip_install() { "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$@"; }
pip_install -r tests/python/requirements.txt || pip_install --no-cache-dir -r tests/python/requirements.txt
rm -rf target/wheels
"$venv/bin/maturin" build --release --locked -m crates/gyrocal-py/Cargo.toml -o target/wheels
"$venv/bin/python" -m pip install --quiet --force-reinstall --no-deps target/wheels/gyrocal-*.whl

step "CLI for the Python tests of its outputs"
cargo build --locked -p gyrocal-cli
GYROCAL_BIN="$(pwd)/${CARGO_TARGET_DIR:-target}/debug/gyrocal"
case "${CARGO_TARGET_DIR:-}" in /*) GYROCAL_BIN="$CARGO_TARGET_DIR/debug/gyrocal" ;; esac
export GYROCAL_BIN

step "Python tests"
"$venv/bin/python" -m pytest tests/python -q
