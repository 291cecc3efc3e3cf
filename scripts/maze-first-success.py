#!/usr/bin/env python3
"""Per run of a maze experiment: the success rate over its final 20 episodes, and the first
episode (0-based) ending a window of 10 episodes with at least 8 that reached the goal.
Usage: scripts/maze-first-success.py runs/point-umaze   (the --out of hec experiment)."""
import csv, pathlib, sys

root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "runs/point-umaze")
print("| variant | " + " | ".join(f"run {r}" for r in range(5)) + " |")
print("|---|" + "---|" * 5)
for variant in sorted(p for p in root.iterdir() if p.is_dir()):
    cells = []
    for run in sorted(variant.glob("run*")):
        rows = list(csv.DictReader(open(run / "metrics.csv")))
        solved = [int(r["solved"]) for r in rows]
        first = next((i for i in range(len(solved)) if sum(solved[max(0, i - 9):i + 1]) >= 8), None)
        final = sum(solved[-20:]) / min(20, len(solved))
        cells.append(f"{final:.2f}, {first if first is not None else 'never'}")
    print(f"| {variant.name} | " + " | ".join(cells) + " |")
