"""Atari games of the Arcade Learning Environment (PyPI ``ale-py``, which ships the ROMs) as hec
takes them: ``ALE/<Game>-v5`` with Gymnasium's v5 defaults (sticky actions with probability
0.25, a frame skip of 4, the minimal action set of each game: up to 18 discrete actions).

On top of the game, :func:`make` applies the usual Atari preprocessing, each part a flag:

- ``obs = "ram"`` (default): the console's 128 bytes of RAM scaled to [0, 1], so the nets stay
  MLPs on a CPU; ``obs = "frames"``: the grey screen (210 x 160) averaged over 5 x 4 blocks to
  42 x 40 and flattened, scaled to [0, 1].
- ``episodic_life = True`` (default): losing a life ends the episode for learning (a terminal
  transition), and the next reset goes on with the same game (one no-op step) until the game is
  over, as the Atari literature trains (Mnih et al. 2015).
- ``clip_rewards = True`` (default): the reward passed on is its sign.
- ``max_game_steps`` (default 27,000 agent steps, ALE's 108,000 frames): the game is cut there
  (a truncation).

Whatever the flags, the game's own score (unclipped, over every life) is reported in the step's
info as ``game_score`` on the step that ends the game, so learning curves can be read in the
game's units.
"""

from __future__ import annotations

import numpy as np

import gymnasium as gym
from gymnasium import spaces

FRAME_SKIP = 4
#: ALE's cap of a game in frames (30 minutes at 60 Hz), in agent steps.
MAX_GAME_STEPS = 108_000 // FRAME_SKIP
#: Block size of the frame observation's downsampling: 210 x 160 -> 42 x 40.
BLOCK = (5, 4)
OBS_KINDS = ("ram", "frames")


def is_atari(env_id: str) -> bool:
    return env_id.startswith("ALE/")


def _register() -> None:
    try:
        import ale_py
    except ImportError:
        raise ValueError("Atari needs ale-py: scripts/python-env.sh --atari (pip install ale-py)") from None
    gym.register_envs(ale_py)


def downsample(frame: np.ndarray) -> np.ndarray:
    """A grey frame (H x W, uint8) averaged over ``BLOCK`` blocks, flattened, in [0, 1]."""
    h, w = frame.shape
    bh, bw = BLOCK
    f = frame[: h - h % bh, : w - w % bw].astype(np.float32)
    f = f.reshape(h // bh, bh, w // bw, bw).mean(axis=(1, 3))
    return (f / np.float32(255.0)).reshape(-1)


class AtariPreprocessing(gym.Wrapper):
    """Observation scaling, episodic life, reward clipping and the game's score (see the module
    docstring). The wrapped environment is a raw ``ALE/<Game>-v5``."""

    def __init__(self, env: gym.Env, obs: str, episodic_life: bool, clip_rewards: bool):
        super().__init__(env)
        if obs not in OBS_KINDS:
            raise ValueError(f"obs must be one of {', '.join(OBS_KINDS)}, got {obs!r}")
        self.obs_kind = obs
        self.episodic_life = bool(episodic_life)
        self.clip_rewards = bool(clip_rewards)
        if obs == "ram":
            n = int(np.prod(env.observation_space.shape))
        else:
            h, w = env.observation_space.shape[:2]
            n = (h // BLOCK[0]) * (w // BLOCK[1])
        self.observation_space = spaces.Box(0.0, 1.0, (n,), np.float32)
        self.lives = 0
        self.game_over = True
        self.score = 0.0

    def _obs(self, raw) -> np.ndarray:
        if self.obs_kind == "ram":
            return np.asarray(raw, dtype=np.float32).reshape(-1) / np.float32(255.0)
        return downsample(np.asarray(raw))

    def reset(self, *, seed=None, options=None):
        if self.game_over or not self.episodic_life or seed is not None:
            raw, info = self.env.reset(seed=seed, options=options)
            self.score = 0.0
            self.game_over = False
        else:
            # A life was lost: the game goes on from where it is (one no-op step).
            raw, reward, terminated, truncated, info = self.env.step(0)
            self.score += float(reward)
            if terminated or truncated:
                raw, info = self.env.reset(options=options)
                self.score = 0.0
        self.lives = int(self.env.unwrapped.ale.lives())
        return self._obs(raw), info

    def step(self, action):
        raw, reward, terminated, truncated, info = self.env.step(action)
        self.score += float(reward)
        info = dict(info)
        if terminated or truncated:
            self.game_over = True
            info["game_score"] = self.score
        lives = int(self.env.unwrapped.ale.lives())
        if self.episodic_life and 0 < lives < self.lives:
            terminated = True
        self.lives = lives
        r = float(np.sign(reward)) if self.clip_rewards else float(reward)
        return self._obs(raw), r, terminated, truncated, info


def make(
    env_id: str,
    obs: str = "ram",
    episodic_life: bool = True,
    clip_rewards: bool = True,
    max_game_steps: int = MAX_GAME_STEPS,
    **kwargs,
) -> gym.Env:
    """``ALE/<Game>-v5`` preprocessed for hec; other keyword arguments go to ``gymnasium.make``
    (``repeat_action_probability``, ``full_action_space``, ...)."""
    if not is_atari(env_id):
        raise ValueError(f"{env_id} is not an ALE id (ALE/<Game>-v5)")
    max_game_steps = int(max_game_steps)
    if not 1 <= max_game_steps <= MAX_GAME_STEPS:
        raise ValueError(f"max_game_steps must lie in 1..{MAX_GAME_STEPS}, got {max_game_steps}")
    for key in ("obs_type", "frameskip", "max_num_frames_per_episode"):
        if key in kwargs:
            raise ValueError(f"{key} is set by hec_gym.atari (pass obs=, max_game_steps=)")
    _register()
    if env_id not in gym.registry:
        raise ValueError(f"unknown Atari game {env_id} (ALE/<Game>-v5 with one of ale-py's games)")
    env = gym.make(
        env_id,
        obs_type="ram" if obs == "ram" else "grayscale",
        frameskip=FRAME_SKIP,
        max_num_frames_per_episode=max_game_steps * FRAME_SKIP,
        **kwargs,
    )
    env = AtariPreprocessing(env, obs, episodic_life, clip_rewards)
    # No episode of a life outlasts its game; the cap also tells hec the trajectory length.
    return gym.wrappers.TimeLimit(env, max_episode_steps=max_game_steps)
