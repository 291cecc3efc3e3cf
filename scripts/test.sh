#!/usr/bin/env bash
# Every test: the Python environment the Python-actor tests need, the Rust workspace's tests
# (which include the Rust/Python parity and end-to-end tests), then the Python package's own.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/python-env.sh --atari
export HEC_PYTHON="$PWD/.venv/bin/python"
cargo test --workspace
.venv/bin/python -m pytest -q actor/python/tests
