"""The actor loop, as hec's Rust actors run it (actor/src/lib.rs): the newest parameters are
polled before every step (never waited for), every field of the step record is kept (options,
option starts, switches, the acting parameter version) and trajectories go to the memory in
chunks over gRPC.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from . import envs
from .client import ChunkSender, ParamsSubscriber, f32
from .policy import ActingConfig, EnvShape, Policy
from .proto import hec_pb2 as pb

log = logging.getLogger("hec_gym")

TERMINAL, TRUNCATED, OPTION_START, SWITCHED = 1, 2, 4, 8


class ChunkBuilder:
    """Consecutive steps of one trajectory, columnar, as ``hec.v1.Chunk`` wants them."""

    def __init__(self, trajectory: int, first_step: int, shape: EnvShape):
        self.trajectory = trajectory
        self.first_step = first_step
        self.shape = shape
        self.obs, self.actions, self.rewards, self.next_obs = [], [], [], []
        self.options, self.next_options, self.next_masks, self.flags, self.versions = [], [], [], [], []

    def __len__(self) -> int:
        return len(self.rewards)

    def push(self, obs, option, action, reward, next_obs, next_option, next_mask, flags, version):
        self.obs.append(obs)
        self.options.append(option)
        self.actions.append(action)
        self.rewards.append(reward)
        self.next_obs.append(next_obs)
        self.next_options.append(next_option)
        self.next_masks.append(next_mask)
        self.flags.append(flags)
        self.versions.append(version)

    def message(self):
        return pb.Chunk(
            trajectory=self.trajectory,
            first_step=self.first_step,
            obs_dim=self.shape.obs_dim,
            action_dim=self.shape.action_dim,
            obs=f32(np.concatenate(self.obs)),
            actions=f32(np.concatenate(self.actions)),
            rewards=f32(self.rewards),
            next_obs=f32(np.concatenate(self.next_obs)),
            options=self.options,
            next_options=self.next_options,
            next_masks=self.next_masks,
            flags=bytes(self.flags),
            versions=self.versions,
        )


@dataclass
class ActorSettings:
    actor_id: int
    episodes: int
    learning_starts: int
    chunk_len: int
    seed: int
    #: Record (obs[d] for d in trace_dims, option) for the final trace_last episodes.
    trace_dims: tuple = ()
    trace_last: int = 0


@dataclass
class ActorSummary:
    steps: int = 0
    episodes: int = 0
    seconds: float = 0.0
    acked_chunks: int = 0
    rejected_chunks: int = 0
    out_of_order_chunks: int = 0
    duplicate_chunks: int = 0
    final_version: int = 0
    params_received: int = 0
    #: Seconds handing chunks to the sender (its backpressure included) and waiting for the
    #: last acknowledgements.
    push_seconds: float = 0.0
    trace: list = field(default_factory=list)


class Follower:
    """Keeps ``policy`` on the newest parameters of ``params`` (``poll(seen)`` returns
    ``(seq, version, nets)`` of a snapshot newer than sequence number ``seen``, or None)."""

    def __init__(self, policy: Policy, params):
        self.policy = policy
        self.params = params
        self.seen = 0

    def refresh(self) -> int:
        """Loads a newer snapshot if there is one; 1 if it did, else 0."""
        snap = self.params.poll(self.seen)
        if snap is None:
            return 0
        seq, version, nets = snap
        self.policy.load(version, nets)
        self.seen = seq
        return 1


def all_options(k: int) -> int:
    return (1 << k) - 1 if k < 64 else (1 << 64) - 1


def run(env, policy: Policy, settings: ActorSettings, sender, params, on_episode=None) -> ActorSummary:
    """Runs ``settings.episodes`` episodes of ``env``; ``sender.push`` takes each
    ``hec.v1.Chunk``, ``params.poll(seen)`` returns ``(seq, version, nets)`` of a snapshot
    newer than sequence number ``seen`` (0 at first) or None,
    ``on_episode`` gets a dict per finished episode."""
    shape = policy.shape
    k = policy.k
    mask = all_options(k)
    rng = np.random.default_rng(settings.seed)
    summary = ActorSummary()
    total = 0
    chunk_len = max(1, settings.chunk_len)
    trace_from = settings.episodes - settings.trace_last
    started = time.monotonic()
    low = np.asarray(shape.low, dtype=np.float32) if shape.continuous else None
    high = np.asarray(shape.high, dtype=np.float32) if shape.continuous else None

    follower = Follower(policy, params)

    def refresh():
        summary.params_received += follower.refresh()

    def warm() -> bool:
        return total < settings.learning_starts or not policy.nets

    def pick_option(obs) -> int:
        return policy.random_option(rng) if warm() else policy.choose_option(obs, rng)

    for episode in range(settings.episodes):
        refresh()
        raw, _ = env.reset(seed=int(settings.seed * 1_000_003 + episode) if episode == 0 else None)
        obs = envs.flatten(env, raw)
        traj = (settings.actor_id << 40) | episode
        chunk = ChunkBuilder(traj, 0, shape)
        option = pick_option(obs)
        option_start = True
        report = {"episode": episode, "steps": 0, "return": 0.0, "option_steps": [0] * k, "switches": 0}
        while True:
            refresh()
            if warm():
                if shape.continuous:
                    action = rng.uniform(low, high).astype(np.float32)
                else:
                    action = np.array([float(rng.integers(shape.actions))], dtype=np.float32)
            else:
                action = policy.act(obs, option, rng)
            if episode >= trace_from and settings.trace_dims:
                summary.trace.append([float(obs[d]) for d in settings.trace_dims] + [option])
            raw, reward, terminated, truncated, _ = env.step(envs.to_env_action(env, action))
            next_obs = envs.flatten(env, raw)
            total += 1
            report["steps"] += 1
            report["return"] += float(reward)
            report["option_steps"][option] += 1
            flags = TERMINAL if terminated else (TRUNCATED if truncated else 0)
            if option_start:
                flags |= OPTION_START
            next_option = option
            # beta at s_{t+1}, also on a truncated step, whose bootstrap needs it.
            if not terminated and (policy.terminates(next_obs, option, rng) if policy.nets else False):
                flags |= SWITCHED
                report["switches"] += 1
                next_option = pick_option(next_obs)
            chunk.push(obs, option, action, float(reward), next_obs, next_option, mask, flags, policy.version)
            done = terminated or truncated
            if done or len(chunk) >= chunk_len:
                t = time.perf_counter()
                sender.push(chunk.message())
                summary.push_seconds += time.perf_counter() - t
                chunk = ChunkBuilder(traj, chunk.first_step + len(chunk), shape)
            if done:
                report["terminal"] = bool(terminated)
                break
            option_start = bool(flags & SWITCHED)
            option = next_option
            obs = next_obs
        report["version"] = policy.version
        report["total_steps"] = total
        summary.episodes += 1
        if on_episode is not None:
            on_episode(report)
    summary.steps = total
    summary.seconds = time.monotonic() - started
    summary.final_version = policy.version
    return summary


def run_remote(
    env_id: str,
    cfg: dict,
    memory: str,
    params_addr: str,
    actor_id: int,
    episodes: int,
    seed: int = 0,
    token: str | None = None,
    env_kwargs: dict | None = None,
    episodes_jsonl: str | None = None,
    trace_dims: tuple = (),
    trace_last: int = 0,
    wait_params_s: float = 0.0,
    learning_starts: int | None = None,
    tls=None,
    num_envs: int = 1,
    steps: int | None = None,
    transport: str = "grpc",
    shm_namespace: str = "default",
):
    """One actor process's work: builds the environment and policy from the resolved hec
    configuration ``cfg``, subscribes to parameters, pushes to the memory, and waits for every
    chunk's acknowledgement at the end. With ``num_envs`` > 1 or a ``steps`` budget it steps
    ``num_envs`` copies at once (:func:`hec_gym.vector.run_vector`, a
    :class:`~hec_gym.vector.VectorSummary`); else one (:func:`run`, an :class:`ActorSummary`).
    With ``transport="shm"`` the chunks go over iceoryx2 shared memory in ``shm_namespace``
    (:mod:`hec_gym.shm`), and with ``params_addr="shm"`` the parameters come that way."""
    if transport not in ("grpc", "shm"):
        raise ValueError(f"transport {transport!r}: expected grpc or shm")
    vectorised = num_envs > 1 or steps is not None
    if vectorised and (trace_dims or trace_last):
        raise ValueError("traces are recorded by the single-environment actor only (--num-envs 1, no --steps)")
    env_cfg = cfg.get("env", {})
    if env_cfg.get("name") != f"gym:{env_id}":
        raise ValueError(
            f"the configuration is for env.name = {env_cfg.get('name')!r}, not gym:{env_id}: "
            f"make it from `hec-gym spec {env_id}`"
        )
    gym_spec = env_cfg.get("gym", {})
    env = envs.make(env_id, **(env_kwargs or {}))
    spec_steps = int(gym_spec.get("max_steps", 0))
    try:
        env_steps = envs.max_steps_of(env)
    except ValueError:
        # No cap of its own: the spec's, so that no episode outgrows the memory's chunks.
        env = gym.wrappers.TimeLimit(env, max_episode_steps=spec_steps)
        env_steps = spec_steps
    shape = envs.shape_of(env)
    problems = []
    if shape.obs_dim != int(gym_spec.get("obs_dim", 0)):
        problems.append(f"obs_dim {shape.obs_dim} (spec {gym_spec.get('obs_dim')})")
    if shape.actions != int(gym_spec.get("actions", 0)):
        problems.append(f"{shape.actions} discrete actions (spec {gym_spec.get('actions', 0)})")
    low, high = gym_spec.get("low", []), gym_spec.get("high", [])
    if len(low) != len(shape.low) or not (np.allclose(low, shape.low) and np.allclose(high, shape.high)):
        problems.append(f"action box {list(shape.low)}..{list(shape.high)} (spec {low}..{high})")
    if env_steps != spec_steps:
        problems.append(f"a step cap of {env_steps} (spec {spec_steps})")
    if problems:
        env.close()
        raise ValueError(
            f"{env_id} has " + ", ".join(problems) + f": regenerate the [env.gym] section with `hec-gym spec {env_id}`"
        )
    policy = Policy(ActingConfig.from_config(cfg), shape)
    train = cfg.get("train", {})
    starts = int(train.get("learning_starts", 0)) if learning_starts is None else learning_starts
    chunk_len = max(int(train.get("chunk_len", 1)), 16)
    if vectorised:
        from .vector import VectorSettings, make_vector, run_vector

        env.close()
        env = make_vector(env_id, num_envs, env_kwargs)
        vsettings = VectorSettings(
            actor_id=actor_id, episodes=episodes, steps=steps, learning_starts=starts, chunk_len=chunk_len, seed=seed
        )
    settings = ActorSettings(
        actor_id=actor_id,
        episodes=episodes,
        learning_starts=starts,
        chunk_len=chunk_len,
        seed=seed,
        trace_dims=tuple(trace_dims),
        trace_last=trace_last,
    )
    if transport == "shm":
        from .shm import ShmChunkSender

        sender = ShmChunkSender(shm_namespace, window=2 * num_envs)
    else:
        sender = ChunkSender(memory, token=token, tls=tls, window=2 * num_envs, batch=num_envs if vectorised else 1)
    if params_addr == "shm":
        from .shm import ShmParamsSubscriber

        sub = ShmParamsSubscriber(shm_namespace)
    else:
        sub = ParamsSubscriber(params_addr, token=token, tls=tls)
    if wait_params_s > 0 and not sub.wait(wait_params_s):
        log.warning("no parameters from %s after %.0fs; acting with random actions", params_addr, wait_params_s)
    out = open(episodes_jsonl, "a", encoding="utf-8") if episodes_jsonl else None

    def on_episode(r):
        r["actor"] = actor_id
        if out:
            out.write(json.dumps(r) + "\n")
            out.flush()
        log.info("episode %d: %d steps, return %.3f, version %d", r["episode"], r["steps"], r["return"], r["version"])

    try:
        if vectorised:
            summary = run_vector(env, policy, vsettings, sender, sub, on_episode)
        else:
            summary = run(env, policy, settings, sender, sub, on_episode)
        t = time.perf_counter()
        closed = sender.close(timeout=60.0)
        summary.push_seconds += time.perf_counter() - t
        if not closed:
            raise RuntimeError(f"chunks still unacknowledged by {memory} after 60 s")
    finally:
        sub.stop()
        if out:
            out.close()
        env.close()
    summary.acked_chunks = sender.acked
    summary.rejected_chunks = sender.rejected
    summary.out_of_order_chunks = sender.out_of_order
    summary.duplicate_chunks = sender.duplicates
    return summary
