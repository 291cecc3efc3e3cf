#!/usr/bin/env bash
# Every test: the Python environment the Python-actor tests need, the Rust workspace's tests
# (which include the Rust/Python parity and end-to-end tests), then the Python package's own.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/python-env.sh --atari
export HEC_PYTHON="$PWD/.venv/bin/python"
# The Python tests run the hec binary that cargo test builds.
export HEC_BIN="$PWD/target/debug/hec"
scripts/check-layers.sh
cargo test --workspace
.venv/bin/python -m pytest -q actor/python/tests
