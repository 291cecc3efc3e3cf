#!/usr/bin/env bash
# The compose stack end to end, with no registry: builds hec:local (deploy/make-image.sh),
# starts the stack with 2 shm actors and 2 gRPC actors under a project name of its own, waits
# for the learner's parameter version and the memory's size to advance, queries the memory
# over gRPC from the host, crashes an actor and then the memory server (kill -9 of the
# container's process: `docker kill` counts as a manual stop, which restart policies ignore),
# and waits for the stack to recover. Tears everything down on exit, also on failure.
# Usage: deploy/compose-test.sh   (docker-compose or `docker compose`)
set -euo pipefail
cd "$(dirname "$0")/.."
if docker compose version >/dev/null 2>&1; then DC=(docker compose); else DC=(docker-compose); fi
PROJECT=hec-test-$$
# Host ports of the test's own, so that a user's stack on the defaults is left alone.
export HEC_MEMORY_PORT=${HEC_MEMORY_PORT:-51051} HEC_LEARNER_PORT=${HEC_LEARNER_PORT:-51052}
export HEC_MEMORY_METRICS_PORT=${HEC_MEMORY_METRICS_PORT:-9201} HEC_LEARNER_METRICS_PORT=${HEC_LEARNER_METRICS_PORT:-9202}
compose() { "${DC[@]}" -p "$PROJECT" -f deploy/docker-compose.yml "$@"; }
cleanup() {
  status=$?
  if [ $status -ne 0 ]; then compose logs --tail 30 || true; fi
  compose down -v --remove-orphans >/dev/null 2>&1 || true
  exit $status
}
trap cleanup EXIT
deploy/make-image.sh hec:local
HEC=./target/release/hec
MEM=http://127.0.0.1:$HEC_MEMORY_PORT
compose up -d --scale actor-shm=2 --scale actor-grpc=2
metric() { curl -sf "127.0.0.1:$1/metrics" | awk -v n="$2" '$1 == n {print $2}'; }
wait_until() { # description, seconds, command...
  local what=$1 secs=$2; shift 2
  for _ in $(seq "$secs"); do if "$@" >/dev/null 2>&1; then echo "ok: $what"; return 0; fi; sleep 1; done
  echo "timed out: $what" >&2; return 1
}
above() { local v; v=$(metric "$1" "$2"); [ -n "$v" ] && awk -v v="$v" -v m="$3" 'BEGIN{exit !(v > m)}'; }
wait_until "the memory fills" 180 above "$HEC_MEMORY_METRICS_PORT" hec_memory_size 2000
wait_until "the learner publishes" 180 above "$HEC_LEARNER_METRICS_PORT" hec_learner_param_version 0
wait_until "shm actors store chunks" 120 above "$HEC_MEMORY_METRICS_PORT" hec_memory_shm_stored_total 10
# Whole outputs first: `hec … | grep -q` would race grep's early exit against the writes.
stats=$($HEC query --addr "$MEM" stats) && grep -q '"size"' <<<"$stats"
top=$($HEC query --addr "$MEM" top-k 3) && grep -q '"trajectories"' <<<"$top"
crash() { kill -9 "$(docker inspect -f '{{.State.Pid}}' "$1")"; }
container() { compose ps -q "$1" | head -1; }
crash "$(container actor-shm)"
v0=$(metric "$HEC_LEARNER_METRICS_PORT" hec_learner_param_version)
wait_until "training goes on after an actor crash" 120 above "$HEC_LEARNER_METRICS_PORT" hec_learner_param_version "$v0"
crash "$(container memory)"
sleep 3
wait_until "the memory server is back" 120 "$HEC" health --addr "$MEM"
wait_until "the restarted memory fills" 180 above "$HEC_MEMORY_METRICS_PORT" hec_memory_size 2000
wait_until "shm actors reconnect" 120 above "$HEC_MEMORY_METRICS_PORT" hec_memory_shm_stored_total 10
v1=$(metric "$HEC_LEARNER_METRICS_PORT" hec_learner_param_version)
wait_until "the learner resumes" 180 above "$HEC_LEARNER_METRICS_PORT" hec_learner_param_version "$v1"
echo "compose test passed"
