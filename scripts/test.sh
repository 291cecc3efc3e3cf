#!/usr/bin/env bash
# Every test: the Python environment the Python-actor tests need, the crate layering, the Rust
# workspace's tests (which include the Rust/Python parity and end-to-end tests), then the
# Python package's own. Each step says what it runs and about how long it takes on a 2-core
# machine; a failing step prints its own error and the step's name.
set -euo pipefail
cd "$(dirname "$0")/.."
started=$SECONDS
step=""
trap 'rc=$?; if [ $rc -ne 0 ]; then echo "scripts/test.sh: FAILED in step \"$step\" (exit $rc, after $((SECONDS - started)) s)" >&2; fi' EXIT
run() { # name, rough duration, command...
  step=$1
  echo "== test.sh: $1 ($2; $((SECONDS - started)) s so far)"
  shift 2
  "$@"
}
run "the Python environment (.venv, from PyPI)" "about 1 min the first time, seconds after" \
  scripts/python-env.sh --atari
export HEC_PYTHON="$PWD/.venv/bin/python"
# The Python tests run the hec binary that cargo test builds.
export HEC_BIN="$PWD/target/debug/hec"
run "the crate layering (scripts/check-layers.sh)" "about 5 min on a fresh checkout" \
  scripts/check-layers.sh
run "cargo test --workspace" "about 13 min on a fresh checkout, building included" \
  cargo test --workspace
run "the Python package's tests (pytest actor/python/tests)" "under a minute" \
  .venv/bin/python -m pytest -q actor/python/tests
step=""
echo "== test.sh: every test passed ($((SECONDS - started)) s)"
