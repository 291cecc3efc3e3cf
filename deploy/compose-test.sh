#!/usr/bin/env bash
# The compose stack end to end, with no registry: builds hec:local (deploy/make-image.sh),
# starts the stack with 2 shm actors and 2 gRPC actors under a project name of its own, waits
# for the learner's parameter version and the memory's size to advance, queries the memory
# over gRPC from the host, crashes an actor and then the memory server (kill -9 of the
# container's process: `docker kill` counts as a manual stop, which restart policies ignore),
# and waits for the stack to recover. Then the dashboards in headless Chromium (the memory
# size on the memory server's page against `hec query stats`, the learner's version on its
# page; screenshots under $HEC_TEST_OUT, default target/compose-test), and the gym profile:
# hec-gym:local (deploy/make-gym-image.sh), two Python actors on CartPole-v1 with their own
# memory server and learner, their trajectories seen in that memory by `hec query list`.
# Tears everything down on exit, also on failure.
# Usage: deploy/compose-test.sh   (docker-compose or `docker compose`; Debian's chromium for the
#        dashboard check: without it the check is skipped, unless HEC_REQUIRE_BROWSER=1)
set -euo pipefail
cd "$(dirname "$0")/.."
if docker compose version >/dev/null 2>&1; then DC=(docker compose); else DC=(docker-compose); fi
PROJECT=hec-test-$$
# Host ports of the test's own, so that a user's stack on the defaults is left alone.
export HEC_MEMORY_PORT=${HEC_MEMORY_PORT:-51051} HEC_LEARNER_PORT=${HEC_LEARNER_PORT:-51052}
export HEC_MEMORY_METRICS_PORT=${HEC_MEMORY_METRICS_PORT:-9201} HEC_LEARNER_METRICS_PORT=${HEC_LEARNER_METRICS_PORT:-9202}
export HEC_GYM_MEMORY_PORT=${HEC_GYM_MEMORY_PORT:-51061} HEC_GYM_METRICS_PORT=${HEC_GYM_METRICS_PORT:-9211}
export HEC_GYM_LEARNER_METRICS_PORT=${HEC_GYM_LEARNER_METRICS_PORT:-9212}
OUT=${HEC_TEST_OUT:-target/compose-test}
mkdir -p "$OUT"
compose() { "${DC[@]}" -p "$PROJECT" -f deploy/docker-compose.yml "$@"; }
cleanup() {
  status=$?
  if [ $status -ne 0 ]; then compose logs --tail 30 || true; fi
  compose --profile gym down -v --remove-orphans >/dev/null 2>&1 || true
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
# Parameter traffic, from the learner's metric: one subscription per actor process (2 over
# shared memory, 2 over gRPC), each at most 1 MB/s (train.publish_interval_ms and
# train.publish_bytes_per_s), over a full 10 s window of the gauge.
wait_until "every actor process subscribes to parameters" 120 above "$HEC_LEARNER_METRICS_PORT" hec_learner_param_subscribers 3
sleep 11
rate=$(metric "$HEC_LEARNER_METRICS_PORT" hec_learner_param_bytes_per_subscriber_per_second)
echo "parameter traffic: $rate bytes/s per actor process"
awk -v r="$rate" 'BEGIN{exit !(r > 0 && r <= 1000000)}' || { echo "parameter traffic of $rate bytes/s per actor is not within (0, 1 MB/s]" >&2; exit 1; }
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

# --- the dashboards, in a real browser ---------------------------------------------------------
BROWSER=$(command -v chromium || command -v chromium-browser || command -v google-chrome || true)
json_field() { python3 -c 'import json, sys; print(json.load(sys.stdin)[sys.argv[1]])' "$1"; }
# The text of the element with id $2 in the DOM of $1 (empty if absent).
dom_text() { python3 -c '
import html.parser, sys
want, out, depth = sys.argv[1], [], 0
class P(html.parser.HTMLParser):
    def handle_starttag(self, tag, attrs):
        global depth
        if depth or dict(attrs).get("id") == want: depth += 1
    def handle_endtag(self, tag):
        global depth
        if depth: depth -= 1
    def handle_data(self, d):
        if depth: out.append(d)
P().feed(open(sys.argv[2]).read()); print("".join(out).strip())' "$2" "$1"; }
browse() { # url, dom file, screenshot file
  "$BROWSER" --headless --no-sandbox --disable-gpu --disable-dev-shm-usage --hide-scrollbars \
    --user-data-dir="$OUT/chromium-profile" --virtual-time-budget=4000 --dump-dom "$1" > "$2" 2>"$OUT/chromium.log"
  "$BROWSER" --headless --no-sandbox --disable-gpu --disable-dev-shm-usage --hide-scrollbars \
    --user-data-dir="$OUT/chromium-profile" --virtual-time-budget=4000 --window-size=1280,900 \
    --screenshot="$3" "$1" >>"$OUT/chromium.log" 2>&1
}
if [ -z "$BROWSER" ]; then
  if [ "${HEC_REQUIRE_BROWSER:-0}" = 1 ]; then echo "no chromium for the dashboard check" >&2; exit 1; fi
  echo "skipped: the dashboard check (no chromium; apt-get install chromium)"
else
  before=$($HEC query --addr "$MEM" stats | json_field size)
  browse "http://127.0.0.1:$HEC_MEMORY_METRICS_PORT/" "$OUT/dashboard-memory.html" "$OUT/dashboard-memory.png"
  after=$($HEC query --addr "$MEM" stats | json_field size)
  shown=$(dom_text "$OUT/dashboard-memory.html" memory-size)
  echo "memory size: $before (hec query stats before), $shown (the dashboard), $after (after)"
  # The memory only grows here (or stays full), so a page refreshed between the two queries
  # shows a size between them.
  [[ "$shown" =~ ^[0-9]+$ ]] && [ "$before" -le "$shown" ] && [ "$shown" -le "$after" ] \
    || { echo "the dashboard's memory size $shown is not within [$before, $after]" >&2; exit 1; }
  browse "http://127.0.0.1:$HEC_LEARNER_METRICS_PORT/" "$OUT/dashboard-learner.html" "$OUT/dashboard-learner.png"
  shown=$(dom_text "$OUT/dashboard-learner.html" learner-version)
  [[ "$shown" =~ ^[0-9]+$ ]] && [ "$shown" -gt 0 ] \
    || { echo "the learner's dashboard shows version '$shown'" >&2; exit 1; }
  lag=$(dom_text "$OUT/dashboard-learner.html" actor-lag)
  [[ "$lag" =~ ^[0-9]+$ ]] || { echo "the learner's dashboard shows actor lag '$lag'" >&2; exit 1; }
  echo "ok: the dashboards (learner version $shown, actor lag $lag); screenshots in $OUT"
fi

# --- the gym profile: Python actors on CartPole-v1 ----------------------------------------------
deploy/make-gym-image.sh hec-gym:local
compose --profile gym up -d --scale actor-gym=2 memory-gym learner-gym actor-gym
GYM=http://127.0.0.1:$HEC_GYM_MEMORY_PORT
wait_until "the gym memory fills" 240 above "$HEC_GYM_METRICS_PORT" hec_memory_size 500
wait_until "the gym learner publishes" 240 above "$HEC_GYM_LEARNER_METRICS_PORT" hec_learner_param_version 0
# The ids the two Python actors were handed, from their logs (each logs its own once the
# memory has answered); then trajectories of both in the memory.
gym_ids() { compose --profile gym logs actor-gym 2>/dev/null | grep -o 'actor id [0-9]*' | awk '{print $3}' | sort -u; }
two_ids() { [ "$(gym_ids | wc -l)" -ge 2 ]; }
wait_until "both gym actors log their ids" 120 two_ids
ids=$(gym_ids)
gym_has_all() {
  local listed
  listed=$($HEC query --addr "$GYM" list --page-size 10000) || return 1
  python3 -c 'import json, sys
want = {int(i) for i in sys.argv[1].split()}
seen = {t["id"] >> 40 for t in json.load(sys.stdin)["trajectories"]}
sys.exit(0 if want <= seen else 1)' "$ids" <<<"$listed"
}
wait_until "trajectories of both gym actors ($(echo $ids)) in the gym memory" 120 gym_has_all
echo "compose test passed"
