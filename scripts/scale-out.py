#!/usr/bin/env python3
"""Scale-out: 1, 2, 4 and 8 actor processes against one memory server and one learner.

Runs, for each environment and actor count, `hec memory-server`, `hec learner` and N actor
processes on this host for a fixed time, as a user of the distributed mode would (Rust actors
with chunks and parameters over iceoryx2 shared memory on Four Rooms and the point U-maze;
Python `hec-gym` actors over gRPC on CartPole), and records from the processes' own metrics:

- environment steps per second (the memory's inserted transitions) and learner updates per
  second, both over the second half of the run (after the warm-up);
- the actors' lag (learner steps between the newest parameters and those the newest stored
  transitions were acted with; the mean of one reading a second over the second half);
- parameter bytes sent per actor per second (the learner's counter over the whole run);
- wall time until the pooled last 20 episodes of all actors reach a fixed level (Four Rooms:
  at most 30 steps per episode; U-maze: half of them solved; CartPole: 150 steps), or none;
- CPU seconds of the memory server, the learner and all actors together (/proc), which say
  which process saturates first.

Writes docs/results/scale-out.{json,md}.

Usage: scripts/scale-out.py [--seconds 40] [--actors 1 2 4 8] [--envs four-rooms point-umaze cartpole]
CartPole needs the Python environment (scripts/python-env.sh).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
HEC = os.path.join(ROOT, "target", "release", "hec")
PY = os.environ.get("HEC_PYTHON", os.path.join(ROOT, ".venv", "bin", "python"))
TICK = os.sysconf("SC_CLK_TCK")

# (name, hec env, kind of actor, level test over the pooled last 20 episodes, level text)
ENVS = {
    "four-rooms": ("four-rooms", "rust", lambda eps: mean(e["steps"] for e in eps) <= 30,
                   "at most 30 steps per episode"),
    "point-umaze": ("point-umaze", "rust", lambda eps: mean(e["solved"] for e in eps) >= 0.5,
                    "half of the episodes solved"),
    "cartpole": ("gym:CartPole-v1", "python", lambda eps: mean(e["steps"] for e in eps) >= 150,
                 "at least 150 steps per episode"),
}


def mean(xs):
    xs = list(xs)
    return sum(xs) / len(xs) if xs else float("nan")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scrape(port: int) -> dict[str, float]:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2) as r:
            text = r.read().decode()
    except OSError:
        return {}
    out = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            k, _, v = line.rpartition(" ")
            try:
                out[k] = float(v)
            except ValueError:
                pass
    return out


def cpu_seconds(pid: int) -> float:
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK
    except (OSError, IndexError, ValueError):
        return float("nan")


def episodes(files: list[str]) -> list[dict]:
    out = []
    for f in files:
        if not os.path.exists(f):
            continue
        if f.endswith(".csv"):
            with open(f) as fh:
                for r in csv.DictReader(fh):
                    try:
                        out.append({"steps": int(r["steps"]), "solved": int(r["solved"])})
                    except (KeyError, ValueError):
                        pass  # a line being written
        else:
            for line in open(f):
                try:
                    r = json.loads(line)
                except ValueError:
                    continue
                out.append({"steps": r["steps"], "solved": int(bool(r.get("solved", False)))})
    return out


def run_point(env: str, n: int, seconds: float, seed: int) -> dict:
    hec_env, kind, level, _ = ENVS[env]
    work = tempfile.mkdtemp(prefix=f"hec-scale-{env}-{n}-")
    procs: list[subprocess.Popen] = []
    try:
        cfg = os.path.join(work, "hec.toml")
        if kind == "python":
            spec = subprocess.run([PY, "-m", "hec_gym.cli", "spec", hec_env.removeprefix("gym:")],
                                  check=True, capture_output=True, text=True).stdout
            partial = os.path.join(work, "partial.toml")
            open(partial, "w").write(f"seed = {seed}\n{spec}")
            resolved = subprocess.run([HEC, "config", "--config", partial], check=True,
                                      capture_output=True, text=True).stdout
            open(cfg, "w").write(resolved)
        else:
            open(cfg, "w").write(f'seed = {seed}\n[env]\nname = "{hec_env}"\n')
        mp, lp, mm, lm = (free_port() for _ in range(4))
        ns = f"scale-{os.getpid()}-{env}-{n}"
        quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.time()
        memory = subprocess.Popen([HEC, "memory-server", "--config", cfg, "--listen", f"127.0.0.1:{mp}",
                                   "--metrics", f"127.0.0.1:{mm}", "--shm", "--shm-namespace", ns,
                                   "--shm-clients", "64"], **quiet)
        procs.append(memory)
        learner = subprocess.Popen([HEC, "learner", "--config", cfg, "--memory", f"http://127.0.0.1:{mp}",
                                    "--listen", f"127.0.0.1:{lp}", "--metrics", f"127.0.0.1:{lm}",
                                    "--shm", "--shm-namespace", ns, "--shm-clients", "64"], **quiet)
        procs.append(learner)
        while not scrape(mm) or not scrape(lm):
            if time.time() - t0 > 60:
                raise RuntimeError("the memory server or the learner did not come up")
            time.sleep(0.1)
        files, actors = [], []
        for i in range(n):
            if kind == "python":
                f = os.path.join(work, f"actor-{i}.jsonl")
                cmd = [PY, "-m", "hec_gym.cli", "actor", "--env", hec_env.removeprefix("gym:"),
                       "--config", cfg, "--memory", f"127.0.0.1:{mp}", "--params", f"127.0.0.1:{lp}",
                       "--episodes", "1000000", "--episodes-jsonl", f]
            else:
                f = os.path.join(work, f"actor-{i}.csv")
                cmd = [HEC, "actor", "--config", cfg, "--memory", f"http://127.0.0.1:{mp}",
                       "--transport", "shm", "--shm-namespace", ns, "--params", "shm",
                       "--episodes-csv", f]
            files.append(f)
            actors.append(subprocess.Popen(cmd, **quiet))
        procs.extend(actors)
        start = time.time()
        readings, reached = [], None
        while (now := time.time()) - start < seconds:
            time.sleep(1.0)
            m, l = scrape(mm), scrape(lm)
            readings.append((time.time() - start, m.get("hec_memory_inserts_total"),
                             l.get("hec_learner_steps_total"), l.get("hec_learner_actor_lag"),
                             l.get("hec_learner_param_bytes_sent_total")))
            eps = episodes(files)
            if reached is None and len(eps) >= 20 and level(eps[-20:]):
                reached = time.time() - start
        cpu = {"memory": cpu_seconds(memory.pid), "learner": cpu_seconds(learner.pid),
               "actors": sum(cpu_seconds(a.pid) for a in actors)}
        half = [r for r in readings if r[0] >= seconds / 2 and None not in r[1:3]]
        def rate(i):
            if len(half) < 2:
                return None
            return (half[-1][i] - half[0][i]) / (half[-1][0] - half[0][0])
        lags = [r[3] for r in half if r[3] is not None]
        sent = next((r[4] for r in reversed(readings) if r[4] is not None), None)
        eps = episodes(files)
        return {
            "env": env, "actors": n, "seconds": readings[-1][0] if readings else 0.0,
            "env_steps_per_s": rate(1), "updates_per_s": rate(2),
            "actor_lag": mean(lags) if lags else None,
            "param_bytes_per_actor_per_s": None if sent is None or not readings else sent / n / readings[-1][0],
            "seconds_to_level": reached, "episodes": len(eps),
            "last20_mean_steps": mean(e["steps"] for e in eps[-20:]) if eps else None,
            "cpu_seconds": cpu,
        }
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(work, ignore_errors=True)


def fmt(x, d=0):
    return "–" if x is None else f"{x:,.{d}f}"


def write(out: str, cmd: str, seconds: float, seed: int, envs: list[str], points: list[dict]) -> None:
    """docs/results/scale-out.{json,md} from the measured points."""
    json.dump({"command": cmd, "cores": os.cpu_count(), "seed": seed, "points": points},
              open(out + ".json", "w"), indent=2)
    with open(out + ".md", "w") as o:
        o.write("# Scale-out: 1 to 8 actor processes, one memory server, one learner\n\n")
        o.write(f"```sh\n{cmd}\n```\n\n")
        o.write(f"On this machine ({os.cpu_count()} cores), each point {seconds:.0f} s. Rates over the second half of\n"
                "each run; lag: the learner's `hec_learner_actor_lag` (learner steps); parameters: the\n"
                "learner's bytes sent per actor per second; level: the pooled last 20 episodes of all\n"
                "actors; CPU: seconds of each process over the run.\n\n")
        for env in envs:
            o.write(f"## {env} (level: {ENVS[env][3]})\n\n")
            o.write("| actors | env steps/s | updates/s | actor lag | parameters kB/s per actor | s to level | CPU s memory / learner / actors |\n")
            o.write("|---|---|---|---|---|---|---|\n")
            for p in points:
                if p["env"] != env:
                    continue
                c = p["cpu_seconds"]
                o.write(f"| {p['actors']} | {fmt(p['env_steps_per_s'])} | {fmt(p['updates_per_s'])} | "
                        f"{fmt(p['actor_lag'])} | {fmt(None if p['param_bytes_per_actor_per_s'] is None else p['param_bytes_per_actor_per_s'] / 1e3)} | "
                        f"{fmt(p['seconds_to_level'], 1) if p['seconds_to_level'] is not None else 'not reached'} | "
                        f"{c['memory']:.1f} / {c['learner']:.1f} / {c['actors']:.1f} |\n")
            o.write("\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--actors", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--envs", nargs="+", default=list(ENVS), choices=list(ENVS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "results", "scale-out"))
    a = ap.parse_args()
    if not os.access(HEC, os.X_OK):
        print(f"{HEC} is missing: cargo build --release", file=sys.stderr)
        return 2
    if "cartpole" in a.envs and not os.access(PY, os.X_OK):
        print(f"{PY} is missing: scripts/python-env.sh (or HEC_PYTHON)", file=sys.stderr)
        return 2
    points = []
    for env in a.envs:
        for n in a.actors:
            print(f"{env}: {n} actor(s), {a.seconds:.0f} s", file=sys.stderr)
            p = run_point(env, n, a.seconds, a.seed)
            print(json.dumps(p), file=sys.stderr)
            points.append(p)
    cmd = "scripts/scale-out.py --seconds {:g} --actors {} --envs {}".format(
        a.seconds, " ".join(map(str, a.actors)), " ".join(a.envs))
    write(a.out, cmd, a.seconds, a.seed, a.envs, points)
    return 0


if __name__ == "__main__":
    sys.exit(main())
