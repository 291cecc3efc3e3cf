#!/usr/bin/env python3
"""The search behind the continuous termination defaults (docs/algorithm.md, "Continuous
terminations"): OptionEM, option-critic and MOC with K = 4 on point-umaze, the point-maze budget
of docs/results/point-maze.toml, 60 episodes, tuning seeds 100-102 (never the evaluation seeds
0-4 of docs/results/point-maze.md), one run per (setting, algorithm, seed), two at a time.

For each run: the switch rate (terminations per step) and mean option duration over the last
20 episodes, their mean return and share solved; then the mean over seeds per setting.

    cargo build --release
    python3 scripts/continuous-terminations.py [--out runs/continuous-terminations]

Every setting is written out in full (the continuous defaults may change underneath), so the
table reproduces whatever the defaults are.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
HEC = os.path.join(ROOT, "target", "release", "hec")
BASE = os.path.join(ROOT, "docs", "results", "point-maze.toml")

HEAD_MAX = ['termination_q = "head"', 'termination_v = "max"']
EQ13 = ['termination_q = "expected"', 'termination_v = "policy"']


def xi(v: float) -> list[str]:
    return [f"deliberation_cost = {v}"]


#: (name, algorithms, algo keys)
SETTINGS = [
    ("head-max xi=0.01", ["optionem", "oc", "moc"], HEAD_MAX + xi(0.01)),
    ("head-policy xi=0.01", ["optionem", "oc"], ['termination_q = "head"', 'termination_v = "policy"'] + xi(0.01)),
    ("expected-max xi=0.01", ["optionem", "oc", "moc"], ['termination_q = "expected"', 'termination_v = "max"'] + xi(0.01)),
    ("expected-policy xi=0.01", ["optionem", "oc", "moc"], EQ13 + xi(0.01)),
    ("expected-policy xi=0.1", ["optionem", "oc", "moc"], EQ13 + xi(0.1)),
    ("expected-policy xi=1", ["optionem"], EQ13 + xi(1.0)),
    ("expected-policy xi=0.01 alpha_on=all", ["optionem"], EQ13 + xi(0.01) + ['alpha_on = "all"']),
    ("expected-policy xi=0.1 alpha_on=all", ["optionem"], EQ13 + xi(0.1) + ['alpha_on = "all"']),
    ("expected-policy xi=0.01 recent", ["optionem"], EQ13 + xi(0.01) + ['termination_data = "recent"']),
]
SEEDS = [100, 101, 102]
EPISODES = 60
FINAL = 20


def run(out: str, setting: str, algo: str, keys: list[str], seed: int) -> dict:
    d = os.path.join(out, setting.replace(" ", "_").replace("=", ""), f"{algo}-s{seed}")
    os.makedirs(d, exist_ok=True)
    base = open(BASE).read()
    cfg = base.replace("[algo]\n", "[algo]\noptions = 4\n" + "".join(k + "\n" for k in keys), 1)
    with open(os.path.join(d, "config.toml"), "w") as f:
        f.write(cfg)
    cmd = [HEC, "train", "--env", "point-umaze", "--algo", algo, "--config", os.path.join(d, "config.toml"),
           "--seed", str(seed), "--episodes", str(EPISODES), "--out", d, "--no-progress"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    rows = list(csv.DictReader(open(os.path.join(d, "metrics.csv"))))[-FINAL:]
    steps = sum(int(x["steps"]) for x in rows)
    segments = sum(int(v) for x in rows for k, v in x.items() if k.endswith("_segments"))
    return {
        "switch": sum(int(x["switches"]) for x in rows) / steps,
        "duration": steps / max(segments, 1),
        "return": sum(float(x["return"]) for x in rows) / len(rows),
        "solved": sum(int(x["solved"]) for x in rows) / len(rows),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "continuous-terminations"))
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    jobs = [(s, a, k, seed) for (s, algos, k) in SETTINGS for a in algos for seed in SEEDS]
    with ThreadPoolExecutor(args.jobs) as ex:
        results = list(ex.map(lambda j: run(args.out, *j), jobs))
    print("| setting | algorithm | switch rate | mean option duration | final return | solved | switch rate per seed |")
    print("|---|---|---|---|---|---|---|")
    for s, algos, _ in SETTINGS:
        for a in algos:
            rs = [r for (js, ja, _, _), r in zip(jobs, results) if js == s and ja == a]
            m = lambda key: sum(r[key] for r in rs) / len(rs)  # noqa: E731
            per = ", ".join(f"{r['switch']:.2f}" for r in rs)
            print(f"| {s} | {a} | {m('switch'):.3f} | {m('duration'):.1f} | {m('return'):.1f} | {m('solved'):.2f} | {per} |")


if __name__ == "__main__":
    main()
