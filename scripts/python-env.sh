#!/usr/bin/env bash
# The Python side of the tests: a virtual environment at .venv with the hec_gym package
# (actor/python) and its test tools (numpy, grpcio, protobuf, gymnasium, grpcio-tools, pytest),
# all from PyPI. Flags add extras: --mujoco (MuJoCo and gymnasium-robotics: the Ant experiments),
# --atari (ale-py, which ships the Atari ROMs: hec experiment atari-timing).
set -euo pipefail
cd "$(dirname "$0")/.."
extras="dev"
for flag in "$@"; do
  case "$flag" in
    --mujoco) extras="$extras,mujoco" ;;
    --atari) extras="$extras,atari" ;;
    *) echo "python-env.sh: unknown flag $flag (expected --mujoco, --atari)" >&2; exit 2 ;;
  esac
done
if [[ ! -x .venv/bin/python ]]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e "actor/python[$extras]"
.venv/bin/python -c 'import hec_gym.actor, gymnasium, grpc, numpy; print("python env ready:", __import__("sys").version.split()[0])'
