#!/usr/bin/env bash
# A short `hec bench load` (32 Push streams, 10 s with no data directory, then 10 s with one in
# sync durability, in one run) that fails when the durable path falls far behind the memory-only
# one: `durable_over_memory` under 0.2 (a ratio from one run, never an absolute time: generous
# for a noisy machine, strict enough to catch the 25x regression a snapshot after every MiB of
# log once was), or anything acknowledged lost. Usage: scripts/load-smoke.sh [path/to/hec]
# (default target/release/hec; build it with `cargo build --release`).
set -euo pipefail
cd "$(dirname "$0")/.."
hec=${1:-target/release/hec}
if [ ! -x "$hec" ]; then
  echo "load-smoke: no hec binary at $hec (cargo build --release first)" >&2
  exit 1
fi
out=target/load-smoke.json
mkdir -p target
echo "load-smoke: $hec bench load --streams 32 --seconds 10 (memory only, then sync durability)"
RUST_LOG=warn "$hec" bench load --streams 32 --seconds 10 --out "$out" >/dev/null
python3 - "$out" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
mem = r["memory_only"]
print(f"load-smoke: durable {r['transitions_per_s']:.0f} transitions/s (p99 {r['p99_ms']} ms, "
      f"{r['snapshots']} snapshots, {r['disk_written_mb']:.0f} MB written), memory only "
      f"{mem['transitions_per_s']:.0f}/s: durable_over_memory {r['durable_over_memory']}")
bad = []
if r["durable_over_memory"] < 0.2:
    bad.append(f"durable_over_memory {r['durable_over_memory']} < 0.2")
for name, run in (("durable", r), ("memory only", mem)):
    if run["lost"] != 0 or run["stream_errors"]:
        bad.append(f"{name}: {run['lost']} lost, errors {run['stream_errors']}")
if bad:
    sys.exit("load-smoke: FAILED: " + "; ".join(bad))
PY
