#!/usr/bin/env bash
# Runs every test: the Rust workspace (core, io, CLI, viewer's headless UI tests, bindings),
# the core's no_std builds, a headless screenshot of the viewer under Xvfb (installing xvfb and
# Mesa's software Vulkan driver with apt-get when missing and run as root; likewise Chromium and
# poppler-utils for the certificate's browser tests), then the Python
# package built as a wheel into a local venv and tested with pytest, along with the CLI's
# outputs (debug build, passed as GYROCAL_BIN), and the wheel alone in a fresh venv running the
# docs/python.md walk-through. Needs cargo and python3 (3.9 or later) with venv; fetches crates
# and Python packages from their registries.
set -euo pipefail
cd "$(dirname "$0")/.."

# Each step's line carries the time since the start (minutes:seconds), so a slow step shows.
step() { printf '\n==> [%d:%02d] %s\n' $((SECONDS / 60)) $((SECONDS % 60)) "$*"; }

# need WHAT PKG...: installs the Debian packages PKG... with apt-get when run as root (as CI
# does), else says what WHAT needs and stops.
need() {
    local what="$1"; shift
    [ "$#" -gt 0 ] || return 0
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y --no-install-recommends "$@" >/dev/null \
            || { apt-get update >/dev/null && apt-get install -y --no-install-recommends "$@" >/dev/null; }
    else
        echo "$what needs $*: install them (apt-get install $*)" >&2
        exit 1
    fi
}

step "Rust tests (all crates)"
cargo test --workspace --locked

step "gyrocal-core without std (no allocator, then alloc only)"
cargo build -p gyrocal-core --no-default-features --locked
cargo build -p gyrocal-core --no-default-features --features alloc --locked

step "Viewer: a headless --screenshot of a generated run under Xvfb"
# The window renders through wgpu; without a GPU, Mesa's software Vulkan driver does it inside a
# virtual X server. Installed here when missing (CI runs this as root on Debian).
viewer_pkgs=()
command -v xvfb-run >/dev/null || viewer_pkgs+=(xvfb)
[ -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] || [ -e /usr/share/vulkan/icd.d/lvp_icd.json ] \
    || viewer_pkgs+=(mesa-vulkan-drivers)
ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1' || viewer_pkgs+=(libvulkan1)
need "the viewer's screenshot test" "${viewer_pkgs[@]}"
# The viewer and its example as the Rust tests built them: building them apart would resolve
# their dependencies' features apart too, and compile a hundred crates again.
cargo test --workspace --locked --no-run --quiet
viewer_bin="${CARGO_TARGET_DIR:-target}/debug"
viewer_dir="$(mktemp -d)"
"$viewer_bin/examples/long_run" "$viewer_dir" --duration-s 20 --rate-hz 100 --gyro-hz 400
xvfb-run -a -s "-screen 0 1600x1000x24" "$viewer_bin/gyrocal-viewer" \
    --screenshot "$viewer_dir/shot.png" --time 10 --tab gyro --size 1200x760 --timeout-s 300 \
    "$viewer_dir/long.attitude.mcap"
# Non-trivial: a PNG of the window's size whose pixels are not one flat colour.
python3 tests/python/png_check.py "$viewer_dir/shot.png" 1000 600 50
rm -rf "$viewer_dir"

step "Browser and PDF tools for the certificate's tests"
# tests/python/test_certificate.py opens a certificate in headless Chromium and reads its PDF
# with poppler's pdftotext and pdfinfo. Installed here when missing, as the viewer's X server is.
browser_pkgs=()
command -v chromium >/dev/null || command -v chromium-browser >/dev/null || browser_pkgs+=(chromium)
command -v pdftotext >/dev/null && command -v pdfinfo >/dev/null || browser_pkgs+=(poppler-utils)
need "the certificate's browser tests" "${browser_pkgs[@]}"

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
# The binary the Rust tests built (as for the viewer above: the same features, nothing compiled).
cargo test --workspace --locked --no-run --quiet
GYROCAL_BIN="$(pwd)/${CARGO_TARGET_DIR:-target}/debug/gyrocal"
case "${CARGO_TARGET_DIR:-}" in /*) GYROCAL_BIN="$CARGO_TARGET_DIR/debug/gyrocal" ;; esac
export GYROCAL_BIN

step "Python tests"
"$venv/bin/python" -m pytest tests/python -q

step "The wheel alone in a fresh venv outside the repository: the docs/python.md walk-through"
# Only the wheel and what it depends on (NumPy) are installed, the working directory is outside
# the repository and -I keeps the repository off sys.path: the package must stand on its own.
repo="$(pwd)"
fresh="$(mktemp -d)"
python3 -m venv "$fresh/venv"
fresh_install() { "$fresh/venv/bin/python" -m pip install --quiet --disable-pip-version-check "$@"; }
fresh_install target/wheels/gyrocal-*.whl || fresh_install --no-cache-dir target/wheels/gyrocal-*.whl
(cd "$fresh" && "$fresh/venv/bin/python" -I "$repo/tests/python/walkthrough.py" "$repo/docs/python.md")
rm -rf "$fresh"

step "All tests passed"
