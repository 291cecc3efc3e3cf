"""Progress of ``hec-gym train``, read from the episodes file its actors append to (one JSON
line per finished episode, ``--episodes-jsonl``): episodes done, environment steps per second
and the mean return of the last episodes, printed every few seconds, on stderr so that the
actors' JSON summaries on stdout stay machine-readable."""

from __future__ import annotations

import collections
import json
import os
import sys
import time


class TrainProgress:
    """Follows ``path`` from its size at construction (an earlier run's lines in the same
    ``--out`` are not counted) and prints a line to ``out`` at most every ``interval`` seconds
    (:meth:`tick`) and once at the end (:meth:`finish`)."""

    def __init__(self, path: str, total_episodes: int, out=None, interval: float = 5.0, window: int = 10,
                 clock=time.monotonic, prefix: str = "hec-gym train"):
        self.path = path
        self.total_episodes = total_episodes
        self.out = out if out is not None else sys.stderr
        self.interval = interval
        self.clock = clock
        self.prefix = prefix
        try:
            self.offset = os.path.getsize(path)
        except OSError:
            self.offset = 0
        self.episodes = 0
        self.steps = 0
        self.version = None
        self.returns: collections.deque = collections.deque(maxlen=max(1, window))
        self.started = clock()
        self.printed = self.started

    def poll(self) -> None:
        """Reads the episode lines appended since the last call (a line still being written
        waits for the next)."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return
        end = data.rfind(b"\n")
        if end < 0:
            return
        self.offset += end + 1
        for line in data[: end + 1].splitlines():
            try:
                r = json.loads(line)
            except ValueError:
                continue
            if not isinstance(r, dict):
                continue
            self.episodes += 1
            self.steps += int(r.get("steps", 0))
            if "return" in r:
                self.returns.append(float(r["return"]))
            if "version" in r:
                self.version = max(int(r["version"]), self.version or 0)

    def line(self) -> str:
        seconds = max(self.clock() - self.started, 1e-9)
        parts = [
            f"episodes {self.episodes}/{self.total_episodes}",
            f"{self.steps} steps",
            f"{self.steps / seconds:.0f} steps/s",
        ]
        if self.returns:
            parts.append(f"mean return (last {len(self.returns)}) {sum(self.returns) / len(self.returns):.1f}")
        if self.version is not None:
            parts.append(f"version {self.version}")
        parts.append(f"{seconds:.0f} s")
        return f"{self.prefix}: " + ", ".join(parts)

    def _print(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def tick(self) -> None:
        """Reads new episodes; prints a line if ``interval`` seconds passed since the last."""
        self.poll()
        now = self.clock()
        if now - self.printed >= self.interval:
            self.printed = now
            self._print(self.line())

    def finish(self, status: str = "done") -> None:
        """Reads the last episodes and prints the final line, ``status`` after it."""
        self.poll()
        self.printed = self.clock()
        self._print(f"{self.line()} ({status})")
