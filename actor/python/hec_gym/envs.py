"""Gymnasium environments as hec sees them (flat float32 observations, the action space as an
:class:`~hec_gym.policy.EnvShape`), and our MuJoCo Ant tasks.

Registered ids (they need the ``mujoco`` extra: ``mujoco`` and ``gymnasium-robotics``):

- ``hec/AntUMaze-v0``: gymnasium-robotics' AntMaze on the U-maze with a fixed start (top left)
  and goal (bottom left), mujoco-maze's AntUMaze task.
- ``hec/AntSMaze-v0``: a longer maze with two turns (start top left, goal bottom right).
- ``hec/AntWall-v0``: the paper's Ant-Wall: an open arena with ``walls`` walls placed at random
  (by ``wall_seed``) between start and goal, each closing a column of the arena but for one gap.

All three end the episode at the goal (within 0.45 of it) and pay mujoco-maze's dense reward
``-distance to goal / maze scale`` per step; episodes are cut at ``max_episode_steps``
(default 1000, the paper's max length). The observation is the Ant's 27 features followed by the
achieved (x, y) and desired goal, flattened in Gymnasium's order: achieved_goal (2),
desired_goal (2), observation (27).
"""

from __future__ import annotations

import numpy as np

import gymnasium as gym
from gymnasium import spaces

from .policy import EnvShape

U_MAZE = [
    [1, 1, 1, 1, 1],
    [1, "r", 0, 0, 1],
    [1, 1, 1, 0, 1],
    [1, "g", 0, 0, 1],
    [1, 1, 1, 1, 1],
]

S_MAZE = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, "r", 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 0, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, "g", 1],
    [1, 1, 1, 1, 1, 1, 1],
]

#: Ant-Wall arena: rows 1..3 and columns 1..7 are free; start at column 1, goal at column 7.
WALL_ROWS, WALL_COLS = 3, 7


def wall_maze(walls: int, wall_seed: int) -> list:
    """The Ant-Wall map: ``walls`` walls in distinct columns strictly between start and goal
    (never next to either), each closing its column but for one random gap."""
    inner = list(range(3, WALL_COLS - 1))  # columns 3..5
    if not 0 <= walls <= len(inner):
        raise ValueError(f"Ant-Wall takes 0 to {len(inner)} walls, got {walls}")
    rng = np.random.default_rng(wall_seed)
    grid = [[1] * (WALL_COLS + 2)] + [[1] + [0] * WALL_COLS + [1] for _ in range(WALL_ROWS)] + [[1] * (WALL_COLS + 2)]
    mid = 1 + WALL_ROWS // 2
    grid[mid][1] = "r"
    grid[mid][WALL_COLS] = "g"
    for col in sorted(rng.choice(inner, size=walls, replace=False)):
        gap = 1 + int(rng.integers(WALL_ROWS))
        for row in range(1, WALL_ROWS + 1):
            if row != gap:
                grid[row][int(col)] = 1
    return grid


class DistanceReward(gym.Wrapper):
    """mujoco-maze's dense reward: ``-||achieved - desired|| / scale`` per step."""

    def __init__(self, env: gym.Env, scale: float):
        super().__init__(env)
        self.scale = float(scale)

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        d = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        info = dict(info, distance=d)
        return obs, -d / self.scale, terminated, truncated, info


def _ant(maze_map, **kwargs):
    from gymnasium_robotics.envs.maze.ant_maze_v5 import AntMazeEnv

    kwargs.setdefault("include_cfrc_ext_in_observation", False)
    env = AntMazeEnv(maze_map=maze_map, continuing_task=False, reward_type="sparse", **kwargs)
    return DistanceReward(env, env.maze.maze_size_scaling)


def make_ant_umaze(**kwargs):
    return _ant(U_MAZE, **kwargs)


def make_ant_smaze(**kwargs):
    return _ant(S_MAZE, **kwargs)


def make_ant_wall(walls: int = 2, wall_seed: int = 0, **kwargs):
    return _ant(wall_maze(walls, wall_seed), **kwargs)


def register() -> None:
    """Registers the hec/ ids (idempotent)."""
    for name, entry in (
        ("hec/AntUMaze-v0", make_ant_umaze),
        ("hec/AntSMaze-v0", make_ant_smaze),
        ("hec/AntWall-v0", make_ant_wall),
    ):
        if name not in gym.registry:
            # gym.make(..., max_episode_steps=N) replaces the cap of 1000.
            gym.register(id=name, entry_point=entry, max_episode_steps=1000)


register()


def make(env_id: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` that also knows the hec/ ids, gymnasium-robotics' ids when that
    package is installed, and the Atari games (``ALE/<Game>-v5``, preprocessed by
    :func:`hec_gym.atari.make`, which takes the keyword arguments)."""
    from . import atari

    if atari.is_atari(env_id):
        return atari.make(env_id, **kwargs)
    if env_id not in gym.registry:
        try:
            import gymnasium_robotics

            gym.register_envs(gymnasium_robotics)
        except ImportError:
            pass
    return gym.make(env_id, **kwargs)


def shape_of(env: gym.Env) -> EnvShape:
    """The observation length (flattened) and the action space, or a clear error for spaces
    hec's nets do not take."""
    obs_dim = int(spaces.flatdim(env.observation_space))
    a = env.action_space
    if isinstance(a, spaces.Discrete):
        return EnvShape(obs_dim=obs_dim, actions=int(a.n))
    if isinstance(a, spaces.Box) and len(a.shape) == 1:
        low = a.low.astype(np.float32)
        high = a.high.astype(np.float32)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"the action box must be bounded, got {a}")
        return EnvShape(obs_dim=obs_dim, low=tuple(float(x) for x in low), high=tuple(float(x) for x in high))
    raise ValueError(f"hec takes Discrete or one-dimensional Box actions, got {a}")


def max_steps_of(env: gym.Env, default: int | None = None) -> int:
    steps = env.spec.max_episode_steps if env.spec is not None else None
    if steps is None:
        steps = getattr(env, "_max_episode_steps", None)
    if steps is None:
        # Our wrappers carry their TimeLimit inside.
        e = env
        while hasattr(e, "env"):
            if isinstance(e, gym.wrappers.TimeLimit):
                steps = e._max_episode_steps
                break
            e = e.env
    if steps is None:
        steps = default
    if steps is None:
        raise ValueError("the environment has no step cap: pass --max-steps")
    return int(steps)


def flatten(env: gym.Env, obs) -> np.ndarray:
    """A float32 observation vector."""
    return np.asarray(spaces.flatten(env.observation_space, obs), dtype=np.float32)


def to_env_action(env: gym.Env, action: np.ndarray):
    """hec's action vector (a discrete index as a float, or the box values) in the env's terms."""
    a = env.action_space
    if isinstance(a, spaces.Discrete):
        return int(a.start) + int(action[0])
    return np.asarray(action, dtype=a.dtype)


def layout(env: gym.Env) -> dict:
    """The maze of a gymnasium-robotics maze environment: rows of ``#`` (block), ``.``, ``R``
    (start), ``G`` (goal) from the top, and the map centre and cell size that place cell
    (row i, column j) at ``x = (j + 0.5) * scale - x_center``, ``y = y_center - (i + 0.5) * scale``."""
    m = env.unwrapped.maze
    rows = []
    for row in m.maze_map:
        rows.append("".join({1: "#", 0: ".", "r": "R", "g": "G"}.get(c, ".") for c in row))
    return {"rows": rows, "scale": float(m.maze_size_scaling), "x_center": float(m.x_map_center), "y_center": float(m.y_map_center)}


def spec_toml(env_id: str, shape: EnvShape, max_steps: int) -> str:
    """The ``[env]`` section hec memory-server and hec learner take for this environment."""
    lines = ["[env]", f'name = "gym:{env_id}"', "", "[env.gym]", f"obs_dim = {shape.obs_dim}"]
    if shape.continuous:
        lines.append("low = [" + ", ".join(repr(float(x)) for x in shape.low) + "]")
        lines.append("high = [" + ", ".join(repr(float(x)) for x in shape.high) + "]")
    else:
        lines.append(f"actions = {shape.actions}")
    lines.append(f"max_steps = {max_steps}")
    return "\n".join(lines) + "\n"
