#!/usr/bin/env bash
# The crate layering, checked on the dependency graph (cargo tree, from Cargo.lock): each
# component links what it uses and no more. Exits non-zero naming the first breach; a command
# that fails prints its own error.
set -euo pipefail
cd "$(dirname "$0")/.."

sim=$(mktemp -d)
trap 'rm -rf "$sim"' EXIT

# The packages in the normal (non-dev, non-build) dependency graph of `cargo build $*`.
# (cargo tree resolves the whole graph, dev-dependencies included, so on a checkout where only
# a release build ran it downloads them first: allowed, with the lock file held as it is.)
deps() {
  if ! cargo tree "$@" -e normal --prefix none --locked >"$sim/tree.out" 2>"$sim/tree.err"; then
    echo "layering: \`cargo tree $* -e normal --prefix none --locked\` failed:" >&2
    cat "$sim/tree.err" >&2
    return 1
  fi
  awk '{print $1}' "$sim/tree.out" | sort -u
}

fail=0
# must_not "<what>" "<cargo tree arguments>" <package>...
must_not() {
  local what=$1 args=$2
  shift 2
  local graph
  # shellcheck disable=SC2086 # $args is a list of words
  graph=$(deps $args) || exit 1
  for p in "$@"; do
    if grep -qx "$p" <<<"$graph"; then
      echo "layering: $what links $p (cargo tree $args)"
      fail=1
    fi
  done
}

# The algorithm library does no I/O: no async runtime, no RPC, no shared memory, no service.
must_not "hec-core" "-p hec-core" tokio tonic iceoryx2 hec-proto hec-memory hec-learner hec-actor
# The wire schema links iceoryx2 only with its `shm` feature.
must_not "hec-proto (default features)" "-p hec-proto" iceoryx2
# The learner uses the memory's table, service handle and file formats, not its front ends;
# it never needs the actor, and it does not speak shared memory.
must_not "hec-learner" "-p hec-learner" iceoryx2 tonic-health tonic-reflection hec-actor
# The actor without shared memory: no iceoryx2, no memory server front end, no learner.
must_not "hec-actor --no-default-features" "-p hec-actor --no-default-features" \
  iceoryx2 tonic-health tonic-reflection hec-learner
must_not "hec-actor" "-p hec-actor" tonic-health tonic-reflection hec-learner

# The users' Dockerfile (deploy/Dockerfile) builds the dependencies in a layer of their own,
# from the manifests, the lock file and the proto crate's build inputs alone, with empty crates
# in place of the sources: every manifest must load and build like that (a target it names
# that the layer lacks, such as a [[test]] entry, breaks the image build).
for f in Cargo.toml Cargo.lock core/Cargo.toml proto/Cargo.toml proto/build.rs proto/hec.proto \
  memory-server/Cargo.toml learner/Cargo.toml actor/Cargo.toml; do
  mkdir -p "$sim/$(dirname "$f")"
  cp "$f" "$sim/$f"
done
for crate in . core proto memory-server learner actor; do
  mkdir -p "$sim/$crate/src"
  : >"$sim/$crate/src/lib.rs"
done
echo 'fn main() {}' >"$sim/src/main.rs"
# The registry crates' artifacts of this checkout's target directory are reused.
echo "layering: checking that the manifests build alone (cargo check of the Dockerfile's dependency layer; a few minutes on a fresh checkout, seconds once clippy or cargo check has run)"
if ! (cd "$sim" && CARGO_TARGET_DIR="$OLDPWD/target" cargo check --locked --quiet --bin hec) \
  >"$sim/check.log" 2>&1; then
  grep -E '^(error|Caused by|  )' "$sim/check.log" | head -20 || tail -20 "$sim/check.log"
  echo "layering: the Dockerfile's dependency layer (manifests and empty crates) does not build"
  fail=1
fi

if [ "$fail" -ne 0 ]; then
  exit 1
fi
echo "layering: ok (hec-core has no I/O; iceoryx2 only behind the shm features; the actor and the learner link neither each other nor the memory server's front ends; the manifests build alone, as the Dockerfile's dependency layer does)"
