"""The vectorised actor: one process steps N copies of an environment through Gymnasium's vector
API and evaluates the nets for all N at once, so that a process is not capped by Python's
per-step overhead. Where the environment has a native vector implementation (CartPole's steps
all copies in one numpy call) that is used; otherwise ``SyncVectorEnv`` over
:func:`hec_gym.envs.make`. Both autoreset modes are handled: a copy reset in the step that ends
its episode (``SAME_STEP``), or in the step after, whose action is ignored and which is no
transition (``NEXT_STEP``, and not counted as a step).

Each copy's episodes are trajectories of their own, recorded exactly as :func:`hec_gym.actor.run`
records them (options, option starts, switches, the acting parameter version, chunks of at most
``chunk_len`` steps). Acting for copy i is what the single-environment policy does for its
observation (:meth:`hec_gym.policy.Policy.actions_from` and the parity test).

The run stops once ``episodes`` episodes have ended or ``steps`` steps are taken. Episodes still
running then are cut: their last step is sent flagged truncated (the memory bootstraps from its
next observation, as at a time limit) and they are counted in ``cut_episodes``, not reported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import envs
from .actor import OPTION_START, SWITCHED, TERMINAL, TRUNCATED, ChunkBuilder, Follower, all_options
from .policy import Policy


@dataclass
class VectorSettings:
    actor_id: int
    #: Stop once this many episodes have ended (None: no limit).
    episodes: int | None
    #: Stop once this many steps are taken, summed over the copies (None: no limit).
    steps: int | None
    learning_starts: int
    chunk_len: int
    seed: int


@dataclass
class VectorSummary:
    steps: int = 0
    episodes: int = 0
    cut_episodes: int = 0
    seconds: float = 0.0
    #: Seconds in the environments' steps and resets.
    env_seconds: float = 0.0
    #: Seconds evaluating the nets (options, actions, terminations).
    policy_seconds: float = 0.0
    #: Seconds handing chunks to the sender (its backpressure included).
    push_seconds: float = 0.0
    final_version: int = 0
    params_received: int = 0
    acked_chunks: int = 0
    rejected_chunks: int = 0
    out_of_order_chunks: int = 0
    duplicate_chunks: int = 0
    game_scores: list = field(default_factory=list)


def make_vector(env_id: str, n: int, env_kwargs: dict | None = None) -> gym.vector.VectorEnv:
    """N copies of ``env_id``: its native vector implementation when it has one and no keyword
    arguments are given, else ``SyncVectorEnv`` over :func:`hec_gym.envs.make`, reset in the
    same step that ends an episode."""
    if n < 1:
        raise ValueError(f"a vector actor needs at least one environment, got {n}")
    kw = dict(env_kwargs or {})
    spec = gym.registry.get(env_id)
    if not kw and spec is not None and spec.vector_entry_point is not None:
        return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    return gym.vector.SyncVectorEnv(
        [lambda: envs.make(env_id, **kw) for _ in range(n)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )


def _flat(space: spaces.Space, batch, n: int) -> np.ndarray:
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        return np.asarray(batch, dtype=np.float32).reshape(n, -1)
    rows = [spaces.flatten(space, o) for o in gym.vector.utils.iterate(gym.vector.utils.batch_space(space, n), batch)]
    return np.asarray(rows, dtype=np.float32)


def _env_actions(space: spaces.Space, actions: np.ndarray):
    if isinstance(space, spaces.Discrete):
        return int(space.start) + actions[:, 0].astype(np.int64)
    return np.asarray(actions, dtype=space.dtype)


def _final_value(info: dict, key: str, i: int):
    """``info[key][i]`` of a vector env's batched info, or None where copy i did not set it."""
    present = info.get(f"_{key}")
    return info[key][i] if present is not None and present[i] else None


def run_vector(vec: gym.vector.VectorEnv, policy: Policy, settings: VectorSettings, sender, params, on_episode=None) -> VectorSummary:
    """Steps every copy of ``vec`` until the budget is spent (see the module docstring);
    ``sender``, ``params`` and ``on_episode`` as in :func:`hec_gym.actor.run`."""
    if settings.episodes is None and settings.steps is None:
        raise ValueError("a vector actor needs a budget: episodes, steps or both")
    shape, k, n = policy.shape, policy.k, vec.num_envs
    space, aspace = vec.single_observation_space, vec.single_action_space
    mask = all_options(k)
    rng = np.random.default_rng(settings.seed)
    chunk_len = max(1, settings.chunk_len)
    s = VectorSummary()
    started = time.monotonic()
    follower = Follower(policy, params)

    def refresh():
        s.params_received += follower.refresh()

    def warm() -> bool:
        return s.steps < settings.learning_starts or not policy.nets

    def pick(obs: np.ndarray, values=None) -> np.ndarray:
        """pi_Omega for each row (random while warming up); ``values``: the option values of
        ``obs`` where already computed."""
        if warm():
            return rng.integers(k, size=len(obs))
        if values is None:
            return policy.choose_options(obs, rng)
        m = len(obs)
        return policy.options_from_values(values, rng.random(m), rng.integers(k, size=m))

    def push(chunk: ChunkBuilder):
        t = time.perf_counter()
        sender.push(chunk.message())
        s.push_seconds += time.perf_counter() - t

    same_step = vec.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP) == gym.vector.AutoresetMode.SAME_STEP
    refresh()
    t = time.perf_counter()
    # One seed: SyncVectorEnv seeds copy i with seed + i.
    raw, _ = vec.reset(seed=int(settings.seed * 1_000_003))
    s.env_seconds += time.perf_counter() - t
    obs = _flat(space, raw, n)
    next_episode = 0
    chunks: list = [None] * n

    def begin(i: int) -> dict:
        nonlocal next_episode
        e = next_episode
        next_episode += 1
        chunks[i] = ChunkBuilder((settings.actor_id << 40) | e, 0, shape)
        return {"episode": e, "env": int(i), "steps": 0, "return": 0.0, "option_steps": [0] * k, "switches": 0}

    reports = [begin(i) for i in range(n)]
    t = time.perf_counter()
    options = pick(obs)
    s.policy_seconds += time.perf_counter() - t
    option_start = np.ones(n, dtype=bool)
    #: NEXT_STEP mode: copies whose next step is their reset.
    resetting = np.zeros(n, dtype=bool)

    def budget_spent() -> bool:
        return (settings.episodes is not None and s.episodes >= settings.episodes) or (
            settings.steps is not None and s.steps >= settings.steps
        )

    while not budget_spent():
        refresh()
        t = time.perf_counter()
        if warm():
            if shape.continuous:
                actions = rng.uniform(np.asarray(shape.low), np.asarray(shape.high), size=(n, shape.action_dim)).astype(np.float32)
            else:
                actions = rng.integers(shape.actions, size=n).astype(np.float32)[:, None]
        else:
            actions = policy.act_batch(obs, options, rng)
        s.policy_seconds += time.perf_counter() - t
        t = time.perf_counter()
        raw, rewards, terminated, truncated, info = vec.step(_env_actions(aspace, actions))
        s.env_seconds += time.perf_counter() - t
        out = _flat(space, raw, n)
        live = ~resetting
        terminated = np.asarray(terminated, dtype=bool) & live
        truncated = np.asarray(truncated, dtype=bool) & live
        done = terminated | truncated
        next_obs = out
        final_info = info
        if same_step and done.any():
            # The copies that ended report their last observation apart; the batch holds the
            # first observation of their next episode.
            next_obs = out.copy()
            final = info["final_obs"]
            for i in np.flatnonzero(done):
                next_obs[i] = _flat(space, final[i], 1)[0]
            final_info = info.get("final_info", {})
        s.steps += int(live.sum())
        t = time.perf_counter()
        # beta at s_{t+1}, also on a truncated step, whose bootstrap needs it; the option values
        # there come from the same pass, for the copies that switch.
        switched = np.zeros(n, dtype=bool)
        next_options = options.copy()
        if policy.nets:
            values, beta = policy.values_and_terminations(next_obs, options)
            switched = live & ~terminated & (rng.random(n) < beta)
            if switched.any() and values is not None:
                next_options[switched] = pick(next_obs[switched], values[switched])
            elif switched.any():
                next_options[switched] = pick(next_obs[switched])
        s.policy_seconds += time.perf_counter() - t
        version = policy.version
        # The budget ends with this step: what is still running is cut here.
        last = (settings.steps is not None and s.steps >= settings.steps) or (
            settings.episodes is not None and s.episodes + int(done.sum()) >= settings.episodes
        )
        for i in np.flatnonzero(live):
            r = reports[i]
            flags = TERMINAL if terminated[i] else (TRUNCATED if truncated[i] or last else 0)
            if option_start[i]:
                flags |= OPTION_START
            if switched[i]:
                flags |= SWITCHED
                r["switches"] += 1
            o = int(options[i])
            chunks[i].push(obs[i], o, actions[i], float(rewards[i]), next_obs[i], int(next_options[i]), mask, flags, version)
            r["steps"] += 1
            r["return"] += float(rewards[i])
            r["option_steps"][o] += 1
            if last and not done[i]:
                push(chunks[i])
                s.cut_episodes += 1
                continue
            if done[i] or len(chunks[i]) >= chunk_len:
                push(chunks[i])
                chunks[i] = ChunkBuilder(chunks[i].trajectory, chunks[i].first_step + len(chunks[i]), shape)
            if done[i]:
                r["terminal"] = bool(terminated[i])
                r["version"] = version
                r["total_steps"] = s.steps
                score = _final_value(final_info, "game_score", i)
                if score is not None:
                    r["score"] = float(score)
                    s.game_scores.append(float(score))
                s.episodes += 1
                if on_episode is not None:
                    on_episode(r)
                reports[i] = begin(i)
        # Copies whose new episode starts from this step's observations.
        starting = done if same_step else resetting
        if starting.any():
            t = time.perf_counter()
            next_options[starting] = pick(out[starting])
            s.policy_seconds += time.perf_counter() - t
        resetting = np.zeros(n, dtype=bool) if same_step else done
        option_start = switched | starting
        options = next_options
        obs = out
    s.seconds = time.monotonic() - started
    s.final_version = policy.version
    return s
