#!/usr/bin/env bash
# Builds the image `hec-gym:local` with no registry: the Python actors (hec_gym, Gymnasium,
# numpy, grpcio) beside the hec binary. The root file system is assembled here from
#   - the release binary built here and the shared libraries it links (as deploy/make-image.sh),
#   - this machine's CPython, its prefix copied to the same path (its RUNPATH and landmarks
#     point there; tests, caches and installed packages left out), linked as
#     /usr/local/bin/python3,
#   - hec_gym and its dependencies, installed into that prefix's site-packages by pip (from
#     PyPI, the only index this needs),
#   - every shared library that those binaries and extension modules load, from `ldd`,
# and packaged FROM scratch by deploy/Dockerfile.gym-runtime. deploy/Dockerfile.gym is the
# ordinary build for machines with a registry.
# Usage: deploy/make-gym-image.sh [tag]   (default hec-gym:local; HEC_IMAGE_PYTHON picks the
#        interpreter, default python3)
set -euo pipefail
cd "$(dirname "$0")/.."
TAG=${1:-hec-gym:local}
PY=${HEC_IMAGE_PYTHON:-python3}
cargo build --release --locked --bin hec
EXE=$("$PY" -c 'import os, sys; print(os.path.realpath(sys.executable))')
PREFIX=$("$PY" -c 'import sys; print(sys.base_prefix)')
VER=$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
CTX=$(mktemp -d)
trap 'rm -rf "$CTX"' EXIT
ROOT="$CTX/rootfs"
mkdir -p "$ROOT/usr/local/bin" "$ROOT/etc" "$ROOT/tmp" "$ROOT/dev/shm" "$ROOT$PREFIX" "$CTX/data"
chmod 1777 "$ROOT/tmp"
cp target/release/hec "$ROOT/usr/local/bin/hec"
tar -C "$PREFIX" \
  --exclude="./lib/python$VER/test" --exclude="./lib/python$VER/site-packages" \
  --exclude="./lib/python$VER/idlelib" --exclude="./lib/python$VER/tkinter" \
  --exclude="./lib/python$VER/ensurepip" --exclude='__pycache__' --exclude='*.a' \
  --exclude="./include" --exclude="./share" \
  -cf - . | tar -C "$ROOT$PREFIX" -xf -
SITE="$ROOT$PREFIX/lib/python$VER/site-packages"
mkdir -p "$SITE"
"$PY" -m pip install --quiet --disable-pip-version-check --no-warn-script-location \
  --target "$SITE" ./actor/python
rm -rf actor/python/build actor/python/*.egg-info
ln -s "${EXE}" "$ROOT/usr/local/bin/python3"
# Every library the binaries and extension modules load, at the path the loader looks for it
# (those inside the image, e.g. numpy's bundled ones, are there already).
for bin in target/release/hec "$EXE" $(find "$ROOT$PREFIX" -name '*.so*' -type f); do
  for lib in $(ldd "$bin" 2>/dev/null | grep -o '/[^ ]*' || true); do
    case "$lib" in "$ROOT"*|"$PREFIX"/*) continue ;; esac
    if [ ! -e "$ROOT$lib" ]; then
      mkdir -p "$ROOT$(dirname "$lib")"
      cp -L "$lib" "$ROOT$lib"
    fi
  done
done
printf 'root:x:0:0:root:/root:/sbin/nologin\nhec:x:10001:10001:hec:/data:/sbin/nologin\n' > "$ROOT/etc/passwd"
printf 'root:x:0:\nhec:x:10001:\n' > "$ROOT/etc/group"
chmod -R a+rX "$ROOT$PREFIX"
# The prefix's parents (e.g. /root/.pyenv) must let the non-root user through.
d=$PREFIX
while [ "$d" != / ]; do chmod a+rx "$ROOT$d"; d=$(dirname "$d"); done
cp deploy/Dockerfile.gym-runtime "$CTX/Dockerfile"
docker build -q -t "$TAG" "$CTX"
echo "built $TAG" >&2
