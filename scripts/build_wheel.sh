#!/usr/bin/env bash
# Builds the release wheel for the oldest glibc the toolchain can target: maturin links with zig
# against glibc 2.17's symbols (manylinux2014), so the one abi3 wheel installs on CentOS 7,
# Debian 9, Ubuntu 18.04 and newer, while a plain build is tagged with the build machine's glibc
# (manylinux_2_34 on Debian 12). Installs maturin and zig (the `ziglang` package) into a local
# venv; then checks the wheel's tag and that it imports in a fresh venv. About a quarter of an
# hour on two cores (the workspace is rebuilt for the explicit target). Writes target/wheels-release.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/venv-wheel
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check 'maturin>=1.9,<2' 'ziglang>=0.11'
out=target/wheels-release
rm -rf "$out"
PATH="$(pwd)/$venv/bin:$PATH" "$venv/bin/maturin" build --release --locked --zig \
    --compatibility manylinux2014 -m crates/gyrocal-py/Cargo.toml -o "$out"
wheel="$(ls "$out"/gyrocal-*.whl)"
case "$wheel" in
    *manylinux_2_17*) ;;
    *) echo "$wheel: expected a manylinux_2_17 wheel" >&2; exit 1 ;;
esac
check="$(mktemp -d)"
python3 -m venv "$check/venv"
"$check/venv/bin/python" -m pip install --quiet --disable-pip-version-check "$wheel"
(cd "$check" && "$check/venv/bin/python" -I -c "import gyrocal; print('gyrocal', gyrocal.__version__, 'imports')")
rm -rf "$check"
ls -l "$wheel"
