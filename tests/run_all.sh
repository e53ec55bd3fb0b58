#!/usr/bin/env bash
# The whole test suite, from a fresh clone: checks formatting, lints, the API docs and the
# docs' links, builds everything, installs the Python test dependencies into a venv under
# target/, runs the Rust tests, then the pymavlink tests. Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== toolchain components (rustfmt, clippy)"
for component in rustfmt clippy; do
    if ! cargo "${component/rustfmt/fmt}" --version >/dev/null 2>&1; then
        rustup component add "$component"
    fi
done

echo "== format"
cargo fmt --all --check

echo "== clippy (warnings are errors)"
cargo clippy --all-targets --workspace --locked -- -D warnings

echo "== API docs (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --workspace --locked

echo "== docs links and file references"
cargo test --locked --test doc_links

echo "== build (release: the Python tests fly the real binaries)"
cargo build --release --workspace --locked

echo "== rust tests"
cargo test --workspace --locked

echo "== python test environment (target/venv)"
venv=target/venv
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r tests/py/requirements.txt
# Ray for the cluster sweep test (about 20 s to install from PyPI on the CI-class machine).
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r tests/py/requirements-ray.txt

echo "== chromium (the view's page test, tests/py/test_view.py)"
if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
            || echo "chromium could not be installed: the page test will skip"
    else
        echo "chromium missing and not installable here (needs root and apt-get): the page test will skip"
    fi
fi

echo "== python tests"
export SWARMCTL_BIN="$PWD/target/release/swarmctl"
export SWARM_SITL_BIN="$PWD/target/release/swarm-sitl"
export MAVLINK20=1
set +e
"$venv/bin/python" -m pytest -q tests/py
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "no python tests collected"; exit 1
fi
exit "$rc"
