#!/usr/bin/env bash
# Four Rooms, OptionEM, default settings: the embedded mode (`hec train`) against the
# distributed mode (memory server, learner and one actor as separate processes over gRPC
# and shared memory) for the same seeds and episode count. Writes
# docs/results/distributed-vs-embedded.{json,md}.
# Usage: scripts/distributed-vs-embedded.sh [episodes] [seeds...]   (default: 300 0 1 2)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${1:-300}
shift || true
SEEDS=${*:-0 1 2}
HEC=./target/release/hec
OUT=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$OUT"' EXIT
cargo build --release -q
for s in $SEEDS; do
  printf 'seed = %s\n' "$s" > "$OUT/seed-$s.toml"
  echo "seed $s: embedded" >&2
  $HEC train --env four-rooms --algo optionem --config "$OUT/seed-$s.toml" --episodes "$EPISODES" \
    --out "$OUT/embedded-$s" --no-progress 2>/dev/null
  echo "seed $s: distributed" >&2
  PORT=$((47000 + s * 10))
  NS="equiv-$$-$s"
  $HEC memory-server --config "$OUT/seed-$s.toml" --listen 127.0.0.1:$PORT --shm --shm-namespace "$NS" >/dev/null 2>&1 &
  MEM=$!
  sleep 1
  $HEC learner --config "$OUT/seed-$s.toml" --memory http://127.0.0.1:$PORT --listen 127.0.0.1:$((PORT + 1)) \
    --shm --shm-namespace "$NS" >/dev/null 2>&1 &
  LEARNER=$!
  $HEC actor --config "$OUT/seed-$s.toml" --transport shm --shm-namespace "$NS" --params shm \
    --episodes "$EPISODES" --episodes-csv "$OUT/distributed-$s.csv" 2>/dev/null
  kill $LEARNER $MEM; wait $LEARNER $MEM 2>/dev/null || true
done
python3 - "$OUT" "$EPISODES" $SEEDS <<'PY'
import csv, json, statistics, sys
out, episodes, seeds = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
def steps(path):
    with open(path) as f:
        return [int(r["steps"]) for r in csv.DictReader(f)]
last = max(1, episodes // 3)
rows = []
for s in seeds:
    e = steps(f"{out}/embedded-{s}/metrics.csv"); d = steps(f"{out}/distributed-{s}.csv")
    rows.append({"seed": int(s), "episodes": [len(e), len(d)],
                 "embedded_last_mean_steps": statistics.mean(e[-last:]),
                 "distributed_last_mean_steps": statistics.mean(d[-last:]),
                 "embedded_mean_steps": statistics.mean(e), "distributed_mean_steps": statistics.mean(d)})
def ms(k):
    v = [r[k] for r in rows]
    return statistics.mean(v), (statistics.stdev(v) if len(v) > 1 else 0.0)
summary = {k: ms(k) for k in ["embedded_last_mean_steps", "distributed_last_mean_steps",
                              "embedded_mean_steps", "distributed_mean_steps"]}
cmd = "scripts/distributed-vs-embedded.sh " + str(episodes) + " " + " ".join(seeds)
json.dump({"command": cmd, "env": "four-rooms", "algo": "optionem", "episodes": episodes,
           "last_episodes": last, "runs": rows, "summary": summary},
          open("docs/results/distributed-vs-embedded.json", "w"), indent=2)
with open("docs/results/distributed-vs-embedded.md", "w") as f:
    f.write("# Distributed against embedded training (Four Rooms, OptionEM)\n\n")
    f.write(f"```sh\n{cmd}\n```\n\n")
    f.write("Same settings (the OptionEM defaults), same seeds: `hec train` against `hec memory-server`,\n"
            "`hec learner` and one `hec actor` (chunks and parameters over iceoryx2 shared memory),\n"
            f"{episodes} episodes each. Steps per episode (lower is better), mean over the last {last} episodes\n"
            "and over all episodes:\n\n")
    f.write("| seed | embedded, last | distributed, last | embedded, all | distributed, all |\n|---|---|---|---|---|\n")
    for r in rows:
        f.write(f"| {r['seed']} | {r['embedded_last_mean_steps']:.1f} | {r['distributed_last_mean_steps']:.1f} | "
                f"{r['embedded_mean_steps']:.1f} | {r['distributed_mean_steps']:.1f} |\n")
    (a, sa), (b, sb) = summary["embedded_last_mean_steps"], summary["distributed_last_mean_steps"]
    (c, sc), (d, sd) = summary["embedded_mean_steps"], summary["distributed_mean_steps"]
    f.write(f"| mean (sd) | {a:.1f} ({sa:.1f}) | {b:.1f} ({sb:.1f}) | {c:.1f} ({sc:.1f}) | {d:.1f} ({sd:.1f}) |\n")
print(json.dumps(summary))
PY
