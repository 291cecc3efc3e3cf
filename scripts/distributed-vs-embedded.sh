#!/usr/bin/env bash
# Four Rooms, OptionEM, default settings: the embedded mode (`hec train`) against the
# distributed mode (memory server, learner and one actor as separate processes, chunks and
# parameters over iceoryx2 shared memory) for the same seeds and episode count, the latter
# twice: with the defaults, and in lock step (`train.lock_step = true`: chunks and
# publications as the embedded mode makes them). Records steps per episode, learner updates
# per second (learner steps over the run's wall time, start-up included, for both modes) and
# the parameter bytes sent per actor per second. Writes
# docs/results/distributed-vs-embedded.{json,md}.
# Usage: scripts/distributed-vs-embedded.sh [episodes] [seeds...]   (default: 500 0 1 ... 9)
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${1:-500}
shift || true
SEEDS=${*:-0 1 2 3 4 5 6 7 8 9}
HEC=./target/release/hec
OUT=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$OUT"' EXIT
cargo build --release -q
now() { python3 -c 'import time; print(time.time())'; }
for s in $SEEDS; do
  printf 'seed = %s\n' "$s" > "$OUT/seed-$s.toml"
  printf 'seed = %s\n[train]\nlock_step = true\n' "$s" > "$OUT/lock-$s.toml"
  echo "seed $s: embedded" >&2
  t0=$(now)
  $HEC train --env four-rooms --algo optionem --config "$OUT/seed-$s.toml" --episodes "$EPISODES" \
    --out "$OUT/embedded-$s" --no-progress > "$OUT/embedded-$s.txt" 2>/dev/null
  t1=$(now)
  echo "$t0 $t1" > "$OUT/embedded-$s.wall"
  for mode in default lock; do
    echo "seed $s: distributed ($mode)" >&2
    [ "$mode" = default ] && CFG="$OUT/seed-$s.toml" || CFG="$OUT/lock-$s.toml"
    PORT=$((47000 + s * 10))
    NS="equiv-$$-$s-$mode"
    t0=$(now)
    $HEC memory-server --config "$CFG" --listen 127.0.0.1:$PORT --shm --shm-namespace "$NS" >/dev/null 2>&1 &
    MEM=$!
    $HEC learner --config "$CFG" --memory http://127.0.0.1:$PORT --listen 127.0.0.1:$((PORT + 1)) \
      --shm --shm-namespace "$NS" --metrics 127.0.0.1:$((PORT + 2)) --out "$OUT/learner-$mode-$s" >/dev/null 2>&1 &
    LEARNER=$!
    $HEC actor --config "$CFG" --memory http://127.0.0.1:$PORT --transport shm --shm-namespace "$NS" \
      --params shm --episodes "$EPISODES" --episodes-csv "$OUT/$mode-$s.csv" 2>/dev/null
    t1=$(now)
    echo "$t0 $t1" > "$OUT/$mode-$s.wall"
    curl -s "http://127.0.0.1:$((PORT + 2))/metrics" > "$OUT/$mode-$s.metrics" || true
    kill -INT $LEARNER; wait $LEARNER 2>/dev/null || true
    kill $MEM; wait $MEM 2>/dev/null || true
  done
done
python3 - "$OUT" "$EPISODES" $SEEDS <<'PY'
import csv, json, re, statistics, sys
out, episodes, seeds = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
def steps(path):
    with open(path) as f:
        return [int(r["steps"]) for r in csv.DictReader(f)]
def wall(name):
    a, b = map(float, open(f"{out}/{name}.wall").read().split())
    return b - a
def metric(name, key):
    for line in open(f"{out}/{name}.metrics"):
        if line.startswith(key + " "):
            return float(line.split()[1])
    return None
last = max(1, episodes // 3)
rows = []
for s in seeds:
    r = {"seed": int(s)}
    e = steps(f"{out}/embedded-{s}/metrics.csv")
    learner_steps = int(re.search(r"learner steps (\d+)", open(f"{out}/embedded-{s}.txt").read()).group(1))
    r["embedded"] = {"episodes": len(e), "mean_steps": statistics.mean(e),
                     "last_mean_steps": statistics.mean(e[-last:]),
                     "seconds": wall(f"embedded-{s}"), "learner_steps": learner_steps,
                     "updates_per_s": learner_steps / wall(f"embedded-{s}")}
    for mode in ["default", "lock"]:
        d = steps(f"{out}/{mode}-{s}.csv")
        summary = json.load(open(f"{out}/learner-{mode}-{s}/learner-summary.json"))
        w = wall(f"{mode}-{s}")
        sent = metric(f"{mode}-{s}", "hec_learner_param_bytes_sent_total")
        r[mode] = {"episodes": len(d), "mean_steps": statistics.mean(d),
                   "last_mean_steps": statistics.mean(d[-last:]), "seconds": w,
                   "learner_steps": summary["steps"], "updates_per_s": summary["steps"] / w,
                   "published": summary["published"],
                   "fetch_seconds": summary["fetch_seconds"],
                   "update_seconds": summary["update_seconds"],
                   "replan_seconds": summary["replan_seconds"],
                   "param_bytes_per_actor_per_s": None if sent is None else sent / w}
    rows.append(r)
def ms(mode, k):
    v = [r[mode][k] for r in rows if r[mode][k] is not None]
    return [statistics.mean(v), statistics.stdev(v) if len(v) > 1 else 0.0]
keys = ["mean_steps", "last_mean_steps", "updates_per_s", "seconds"]
summary = {m: {k: ms(m, k) for k in keys} for m in ["embedded", "default", "lock"]}
for m in ["default", "lock"]:
    summary[m]["param_bytes_per_actor_per_s"] = ms(m, "param_bytes_per_actor_per_s")
    summary[m]["updates_over_embedded"] = statistics.mean(
        r[m]["updates_per_s"] / r["embedded"]["updates_per_s"] for r in rows)
    summary[m]["mean_steps_over_embedded"] = summary[m]["mean_steps"][0] / summary["embedded"]["mean_steps"][0]
cmd = "scripts/distributed-vs-embedded.sh " + str(episodes) + " " + " ".join(seeds)
json.dump({"command": cmd, "env": "four-rooms", "algo": "optionem", "episodes": episodes,
           "last_episodes": last, "runs": rows, "summary": summary},
          open("docs/results/distributed-vs-embedded.json", "w"), indent=2)
def f(m, k, d=1):
    a, b = summary[m][k]
    return f"{a:.{d}f} ({b:.{d}f})"
with open("docs/results/distributed-vs-embedded.md", "w") as o:
    o.write("# Distributed against embedded training (Four Rooms, OptionEM)\n\n")
    o.write(f"```sh\n{cmd}\n```\n\n")
    o.write("Same settings (the OptionEM defaults), same seeds: `hec train` against `hec memory-server`,\n"
            "`hec learner` and one `hec actor` (chunks and parameters over iceoryx2 shared memory),\n"
            f"{episodes} episodes each; the distributed mode with the defaults and in lock step\n"
            "(`train.lock_step = true`). Steps per episode (lower is better) over all episodes and\n"
            f"over the last {last}; learner updates per second (learner steps over the run's wall\n"
            "time, start-up included); parameter bytes sent to the actor per second.\n\n")
    o.write("| seed | embedded, all | default, all | lock step, all | embedded, last | default, last | lock step, last | updates/s embedded | default | lock step |\n")
    o.write("|---|---|---|---|---|---|---|---|---|---|\n")
    for r in rows:
        o.write(f"| {r['seed']} | {r['embedded']['mean_steps']:.1f} | {r['default']['mean_steps']:.1f} | {r['lock']['mean_steps']:.1f} | "
                f"{r['embedded']['last_mean_steps']:.1f} | {r['default']['last_mean_steps']:.1f} | {r['lock']['last_mean_steps']:.1f} | "
                f"{r['embedded']['updates_per_s']:.0f} | {r['default']['updates_per_s']:.0f} | {r['lock']['updates_per_s']:.0f} |\n")
    o.write(f"| mean (sd) | {f('embedded','mean_steps')} | {f('default','mean_steps')} | {f('lock','mean_steps')} | "
            f"{f('embedded','last_mean_steps')} | {f('default','last_mean_steps')} | {f('lock','last_mean_steps')} | "
            f"{f('embedded','updates_per_s',0)} | {f('default','updates_per_s',0)} | {f('lock','updates_per_s',0)} |\n\n")
    for m, name in [("default", "Default"), ("lock", "Lock step")]:
        o.write(f"- {name}: updates per second {summary[m]['updates_over_embedded']:.2f}x embedded's (mean of the per-seed ratios), "
                f"mean steps over all episodes {summary[m]['mean_steps_over_embedded']:.2f}x embedded's, "
                f"parameters {summary[m]['param_bytes_per_actor_per_s'][0] / 1e3:.0f} kB/s to the actor.\n")
print(json.dumps(summary, indent=1))
PY
