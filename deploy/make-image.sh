#!/usr/bin/env bash
# Builds the image `hec:local` with no registry: the release binary built here, the shared
# libraries it links (from `ldd`), /etc/passwd with the non-root user hec (uid 10001), /tmp and
# /data, packaged FROM scratch by deploy/Dockerfile.runtime.
# Usage: deploy/make-image.sh [tag]   (default hec:local)
set -euo pipefail
cd "$(dirname "$0")/.."
TAG=${1:-hec:local}
cargo build --release --locked --bin hec
CTX=$(mktemp -d)
trap 'rm -rf "$CTX"' EXIT
ROOT="$CTX/rootfs"
mkdir -p "$ROOT/usr/local/bin" "$ROOT/etc" "$ROOT/tmp" "$ROOT/dev/shm" "$CTX/data"
chmod 1777 "$ROOT/tmp"
cp target/release/hec "$ROOT/usr/local/bin/hec"
# Every library the binary loads, at the path the loader looks for it.
for lib in $(ldd target/release/hec | grep -o '/[^ ]*'); do
  mkdir -p "$ROOT$(dirname "$lib")"
  cp -L "$lib" "$ROOT$lib"
done
printf 'root:x:0:0:root:/root:/sbin/nologin\nhec:x:10001:10001:hec:/data:/sbin/nologin\n' > "$ROOT/etc/passwd"
printf 'root:x:0:\nhec:x:10001:\n' > "$ROOT/etc/group"
cp deploy/Dockerfile.runtime "$CTX/Dockerfile"
docker build -q -t "$TAG" "$CTX"
echo "built $TAG" >&2
