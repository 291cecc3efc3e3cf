"""``python -m hec_gym.bench``: Python actor throughput (environment steps per second of one
actor process), written to docs/bench/python-actor.json.

Per environment, in one run: the bare Gymnasium loop (random actions: what any Python RL code
pays for the simulator), the same loop acting with hec's nets in numpy (options, terminations,
actions; chunks built, sent nowhere), and the whole hec actor pushing over gRPC to a real
``hec memory-server`` and taking parameters from a real ``hec learner``. The memory's rate limiter
is kept open (``learning_starts`` above the steps measured) so that the actor, not the learner,
sets the pace.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from . import envs
from .actor import ActorSettings, run
from .cli import local_servers, tomllib
from .policy import ActingConfig, Policy

CASES = [
    # (label, env id, env kwargs, TOML over the defaults, steps, copies for the vectorised actor)
    # The vectorised runs take VECTOR_STEPS times the steps, so that they last about as long.
    ("CartPole-v1, [100] nets, K = 4", "CartPole-v1", {}, "", 30000, 16),
    ("hec/AntUMaze-v0, [64, 64] nets, K = 4", "hec/AntUMaze-v0", {"max_episode_steps": 500}, "[algo]\nhidden = [64, 64]\n", 6000, 0),
    ("hec/AntUMaze-v0, [400, 300] nets, K = 4", "hec/AntUMaze-v0", {"max_episode_steps": 500}, "", 4000, 0),
]


VECTOR_STEPS = 5
#: The vectorised actor and the single one run alternately this many times; the machine's speed
#: drifts between runs, so each round's ratio compares neighbours and the median is reported.
VECTOR_ROUNDS = 3


class _Null:
    def push(self, chunk):
        pass

    def push_many(self, chunks):
        pass


class _Fixed:
    def __init__(self, snap):
        self.snap = snap

    def poll(self, seen):
        return (1, *self.snap) if seen < 1 else None


def _resolved(hec: str, algo: str, user: str, spec: str, tmp: str, steps: int) -> str:
    partial = os.path.join(tmp, "partial.toml")
    with open(partial, "w") as f:
        f.write(user + f"\n[train]\nlearning_starts = {10 * steps}\nmemory_capacity = {10 * steps}\n\n" + spec)
    out = subprocess.run([hec, "config", "--algo", algo, "--config", partial], capture_output=True, text=True, check=True).stdout
    path = os.path.join(tmp, "resolved.toml")
    with open(path, "w") as f:
        f.write(out)
    return path


def env_only(env_id, kwargs, steps, seed=0) -> float:
    env = envs.make(env_id, **kwargs)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    t = time.perf_counter()
    for _ in range(steps):
        raw, _, term, trunc, _ = env.step(env.action_space.sample())
        envs.flatten(env, raw)
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t
    env.close()
    return steps / dt


def nets_only(env_id, kwargs, cfg, steps, seed=0) -> tuple:
    """Steps per second acting with random nets, chunks built and dropped; and the mean
    episode length (to size the gRPC run alike)."""
    env = envs.make(env_id, **kwargs)
    policy = Policy(ActingConfig.from_config(cfg), envs.shape_of(env))
    rng = np.random.default_rng(seed)
    params = {n: (0.1 * rng.standard_normal(s.num_params())).astype(np.float32) for n, s in policy.specs.items()}
    total, episodes, t = 0, 0, time.perf_counter()
    while total < steps:
        settings = ActorSettings(actor_id=1, episodes=1, learning_starts=0, chunk_len=16, seed=seed + episodes)
        total += run(env, policy, settings, _Null(), _Fixed((1, params))).steps
        episodes += 1
    dt = time.perf_counter() - t
    env.close()
    return total / dt, total / episodes


def vector_nets_only(env_id, kwargs, cfg, steps, num_envs, seed=0) -> float:
    """:func:`nets_only` for the vectorised actor with ``num_envs`` copies."""
    from .vector import VectorSettings, make_vector, run_vector

    env = envs.make(env_id, **kwargs)
    shape = envs.shape_of(env)
    env.close()
    policy = Policy(ActingConfig.from_config(cfg), shape)
    rng = np.random.default_rng(seed)
    params = {n: (0.1 * rng.standard_normal(s.num_params())).astype(np.float32) for n, s in policy.specs.items()}
    vec = make_vector(env_id, num_envs, kwargs)
    settings = VectorSettings(actor_id=1, episodes=None, steps=steps, learning_starts=0, chunk_len=16, seed=seed)
    summary = run_vector(vec, policy, settings, _Null(), _Fixed((1, params)))
    vec.close()
    return summary.steps / summary.seconds


def full_actor(hec, env_id, kwargs, config, episodes, tmp, python, num_envs=1, steps=None) -> dict:
    budget = ["--episodes", str(episodes)] if steps is None else ["--steps", str(steps), "--num-envs", str(num_envs)]
    with local_servers(hec, ["--config", config], tmp) as (mem, par):
        out = subprocess.run(
            [python, "-m", "hec_gym.cli", "actor", "--env", env_id, "--env-kwargs", json.dumps(kwargs), "--config", config,
             "--memory", mem, "--params", par, *budget, "--learning-starts", "0", "--wait-params-s", "30"],
            capture_output=True, text=True,
        )
    if out.returncode != 0:
        raise RuntimeError(f"actor failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _chunks(actor: int, n: int, steps: int = 16, obs_dim: int = 4, seed: int = 0) -> list:
    """``n`` one-chunk trajectories of ``steps`` steps of actor ``actor``, CartPole-shaped."""
    from .actor import OPTION_START, TERMINAL
    from .client import f32
    from .proto import hec_pb2 as pb

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        obs = rng.normal(size=(steps + 1, obs_dim)).astype(np.float32)
        flags = bytearray(steps)
        flags[0], flags[-1] = OPTION_START, TERMINAL
        out.append(pb.Chunk(
            trajectory=(actor << 40) | i, first_step=0, obs_dim=obs_dim, action_dim=1,
            obs=f32(obs[:-1]), actions=f32(rng.integers(0, 2, steps)), rewards=f32(np.ones(steps)),
            next_obs=f32(obs[1:]), options=[0] * steps, next_options=[0] * steps, next_masks=[15] * steps,
            flags=bytes(flags), versions=[0] * steps,
        ))
    return out


def push_rate(sender, chunks) -> float:
    """Chunks per second through ``sender``, every one acknowledged."""
    t = time.perf_counter()
    for c in chunks:
        sender.push(c)
    if not sender.close(timeout=120.0):
        raise RuntimeError("chunks left unacknowledged")
    seconds = time.perf_counter() - t
    if sender.acked != len(chunks):
        raise RuntimeError(f"{sender.acked} of {len(chunks)} chunks acknowledged")
    return len(chunks) / seconds


#: The senders compared by --transports: (label, make(memory address, namespace)).
def _senders():
    from .client import ChunkSender
    from .shm import ShmChunkSender

    return [
        ("shm, window 2 (the actor's)", lambda mem, ns: ShmChunkSender(ns, window=2)),
        ("shm, window 16", lambda mem, ns: ShmChunkSender(ns, window=16)),
        ("grpc, window 2 (the actor's)", lambda mem, ns: ChunkSender(mem, window=2)),
        ("grpc, window 64, PushBatch of 16", lambda mem, ns: ChunkSender(mem, window=64, buffer=256, batch=16)),
    ]


def transports(hec: str, out: str, chunks: int, rounds: int) -> int:
    """The Python actor's two ways of pushing, side by side against one memory server (``--shm``,
    rate limiter open): the same 16-step CartPole-shaped chunks through each sender in turn,
    ``rounds`` times; each sender's median chunks/s and its ratio to the actor's gRPC path."""
    ns = f"bench-{os.getpid()}"
    senders = _senders()
    rates = {label: [] for label, _ in senders}
    with tempfile.TemporaryDirectory() as tmp:
        env = envs.make("CartPole-v1")
        spec = envs.spec_toml("CartPole-v1", envs.shape_of(env), envs.max_steps_of(env))
        env.close()
        config = _resolved(hec, "optionem", "", spec, tmp, chunks * 16 * len(senders) * rounds)
        with local_servers(hec, ["--config", config, "--shm", "--shm-namespace", ns], tmp) as (mem, _):
            actor = 1
            for _ in range(rounds):
                for label, make in senders:
                    # Fresh trajectory ids every run: resent ids would be acknowledged unstored.
                    batch = _chunks(actor, chunks, seed=actor)
                    actor += 1
                    rates[label].append(push_rate(make(mem, ns), batch))
    base = float(np.median(rates["grpc, window 2 (the actor's)"]))
    rows = []
    for label, r in rates.items():
        m = float(np.median(r))
        rows.append({"sender": label, "chunks_per_s": m, "transitions_per_s": 16 * m, "rounds": r,
                     "ratio_to_actor_grpc": m / base})
        print(json.dumps(rows[-1]), flush=True)
    doc = {
        "what": "chunks per second one Python process pushes to hec memory-server (rate limiter open), 16-step CartPole-shaped chunks, each acknowledged: iceoryx2 shared memory (hec_gym.shm, request-response of encoded chunks) against gRPC (hec_gym.client.ChunkSender), in the actor's configuration (window 2) and in each transport's fastest; senders alternate within each round, medians over rounds; ratio_to_actor_grpc = this sender's rate / the actor's gRPC rate",
        "command": f"python -m hec_gym.bench --hec target/release/hec --transports --chunks {chunks} --rounds {rounds}",
        "python": platform.python_version(),
        "cases": rows,
    }
    with open(out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hec_gym.bench", description=__doc__)
    p.add_argument("--hec", required=True, help="the hec binary")
    p.add_argument("--out", help="default docs/bench/python-actor.json (--transports: docs/bench/python-shm.json)")
    p.add_argument("--algo", default="optionem")
    p.add_argument("--scale", type=float, default=1.0, help="multiply every case's steps")
    p.add_argument("--transports", action="store_true", help="compare the shared-memory and gRPC senders instead")
    p.add_argument("--chunks", type=int, default=3000, help="--transports: chunks per sender and round")
    p.add_argument("--rounds", type=int, default=3, help="--transports: rounds")
    args = p.parse_args(argv)
    if args.transports:
        return transports(args.hec, args.out or "docs/bench/python-shm.json", args.chunks, args.rounds)
    args.out = args.out or "docs/bench/python-actor.json"
    results = []
    for label, env_id, kwargs, user, steps, num_envs in CASES:
        steps = max(100, int(steps * args.scale))
        with tempfile.TemporaryDirectory() as tmp:
            env = envs.make(env_id, **kwargs)
            spec = envs.spec_toml(env_id, envs.shape_of(env), envs.max_steps_of(env))
            env.close()
            config = _resolved(args.hec, args.algo, user, spec, tmp, steps)
            with open(config, "rb") as f:
                cfg = tomllib.load(f)
            bare = env_only(env_id, kwargs, steps)
            nets, mean_len = nets_only(env_id, kwargs, cfg, steps)
            episodes = max(1, round(steps / mean_len))
            actor = full_actor(args.hec, env_id, kwargs, config, episodes, tmp, sys.executable)
            rounds = []
            if num_envs:
                vsteps = VECTOR_STEPS * steps
                for r in range(VECTOR_ROUNDS):
                    # Round 0's single-environment runs are the ones above.
                    single_nets = nets if r == 0 else nets_only(env_id, kwargs, cfg, steps)[0]
                    vnets = vector_nets_only(env_id, kwargs, cfg, vsteps, num_envs)
                    single = actor if r == 0 else full_actor(args.hec, env_id, kwargs, config, episodes, tmp, sys.executable)
                    vector = full_actor(args.hec, env_id, kwargs, config, 0, tmp, sys.executable, num_envs=num_envs, steps=vsteps)
                    rounds.append({
                        "with_hec_nets_steps_per_s": single_nets,
                        "vector_with_hec_nets_steps_per_s": vnets,
                        "hec_actor_grpc_steps_per_s": single["steps_per_s"],
                        "vector_hec_actor_grpc_steps_per_s": vector["steps_per_s"],
                        "vector_actor_steps": vector["steps"],
                        "vector_episodes": vector["episodes"],
                        "vector_acked_chunks": vector["acked_chunks"],
                        "ratio_vector_nets_to_single_nets": vnets / single_nets,
                        "ratio_vector_actor_to_single_actor": vector["steps_per_s"] / single["steps_per_s"],
                    })
        row = {
            "ratio_nets_to_gymnasium_loop": nets / bare,
            "case": label,
            "env": env_id,
            "hidden": cfg["algo"]["hidden"],
            "options": cfg["algo"]["options"],
            "gymnasium_loop_steps_per_s": bare,
            "with_hec_nets_steps_per_s": nets,
            "hec_actor_grpc_steps_per_s": actor["steps_per_s"],
            "actor_steps": actor["steps"],
            "acked_chunks": actor["acked_chunks"],
            "params_version_acting": actor["final_version"],
            "ratio_actor_to_gymnasium_loop": actor["steps_per_s"] / bare,
        }
        if rounds:
            row.update(
                vector_envs=num_envs,
                vector_rounds=rounds,
                vector_with_hec_nets_steps_per_s=float(np.median([r["vector_with_hec_nets_steps_per_s"] for r in rounds])),
                vector_hec_actor_grpc_steps_per_s=float(np.median([r["vector_hec_actor_grpc_steps_per_s"] for r in rounds])),
                ratio_vector_nets_to_single_nets=float(np.median([r["ratio_vector_nets_to_single_nets"] for r in rounds])),
                ratio_vector_actor_to_single_actor=float(np.median([r["ratio_vector_actor_to_single_actor"] for r in rounds])),
            )
        print(json.dumps(row), flush=True)
        results.append(row)
    doc = {
        "what": "environment steps per second of one Python actor process (hec_gym): the bare Gymnasium loop with random actions, the loop acting with hec's nets in numpy, and the whole actor pushing 16-step chunks over gRPC to hec memory-server (rate limiter open) with parameters from hec learner; ratio = whole actor / bare loop; vector_*: the same two for one process stepping vector_envs copies at once (--num-envs) for 5x the steps, and their ratios to the single-environment actor: vector_rounds alternate single and vectorised runs, each round's ratio compares neighbouring runs, the top-level vector_* fields are the rounds' medians",
        "command": "python -m hec_gym.bench --hec target/release/hec",
        "algo": args.algo,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cases": results,
    }
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
