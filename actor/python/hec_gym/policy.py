"""Acting with the learner's nets, as hec's Rust actors do (core/src/agent/policy.rs and
continuous.rs): epsilon-greedy pi_Omega over ``option_value``, the running option's head of
``policy`` (a softmax with temperature over discrete actions, or tanh plus Gaussian noise in the
action box), sigmoid terminations of ``termination``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .nets import Mlp, MlpSpec, StackedMlp

OPTION_ALGOS = ("optionem", "oc", "moc")
CONTINUOUS_ALGOS = ("optionem", "oc", "gem", "td3")
DISCRETE_ALGOS = ("optionem", "oc", "moc", "ac")


@dataclass(frozen=True)
class EnvShape:
    """The environment as the nets see it: observation length and the action space."""

    obs_dim: int
    #: Number of discrete actions; 0 for a continuous box.
    actions: int = 0
    low: tuple = ()
    high: tuple = ()

    @property
    def continuous(self) -> bool:
        return len(self.low) > 0

    @property
    def action_dim(self) -> int:
        return len(self.low) if self.continuous else 1


@dataclass(frozen=True)
class ActingConfig:
    """What acting needs from hec's configuration (``hec config`` prints all of it)."""

    algo: str
    options: int
    hidden: tuple
    layer_norm: bool
    option_epsilon: float
    temperature: float
    exploration_noise: float

    @staticmethod
    def from_config(cfg: dict) -> "ActingConfig":
        """From the resolved configuration (the TOML ``hec config`` prints, as a dict)."""
        try:
            a = cfg["algo"]
            return ActingConfig(
                algo=str(a["name"]),
                options=int(a["options"]),
                hidden=tuple(int(h) for h in a["hidden"]),
                layer_norm=bool(a["layer_norm"]),
                option_epsilon=float(a["option_epsilon"]),
                temperature=float(a["temperature"]),
                exploration_noise=float(a["exploration_noise"]),
            )
        except KeyError as e:
            raise ValueError(
                f"the configuration lacks {e}: pass the whole configuration, as `hec config "
                "--algo A --config yours.toml` prints it"
            ) from None

    @property
    def k(self) -> int:
        """K as the agent sees it (1 without options)."""
        return self.options if self.algo in OPTION_ALGOS else 1


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-np.float32(x))))


class Policy:
    """The acting policy; :meth:`load` takes a parameter snapshot (name -> flat float32)."""

    def __init__(self, cfg: ActingConfig, shape: EnvShape):
        if shape.continuous and cfg.algo not in CONTINUOUS_ALGOS:
            raise ValueError(f"{cfg.algo} is for discrete actions; this environment has a box")
        if not shape.continuous and cfg.algo not in DISCRETE_ALGOS:
            raise ValueError(f"{cfg.algo} is for continuous actions; this environment has discrete ones")
        if not shape.continuous and shape.actions < 2:
            raise ValueError(f"a discrete space needs at least 2 actions, got {shape.actions}")
        self.cfg = cfg
        self.shape = shape
        self.k = cfg.k
        o, h, ln = shape.obs_dim, cfg.hidden, cfg.layer_norm
        head = shape.action_dim if shape.continuous else shape.actions
        self.specs = {"policy": MlpSpec.multi_head(o, h, self.k, head, ln)}
        if cfg.algo in OPTION_ALGOS:
            value = MlpSpec.multi_head(o, h, self.k, 1, ln)
            self.specs["option_value"] = value
            self.specs["termination"] = value
        if shape.continuous:
            low = np.asarray(shape.low, dtype=np.float32)
            high = np.asarray(shape.high, dtype=np.float32)
            if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
                raise ValueError("the action box needs finite low < high in every dimension")
            self.mid = (low + high) / np.float32(2)
            self.half = (high - low) / np.float32(2)
        self.nets: dict = {}
        self.version = 0

    def load(self, version: int, params: dict) -> None:
        """Takes every net this algorithm acts with; on error nothing changes."""
        nets = {}
        for name, spec in self.specs.items():
            if name not in params:
                raise ValueError(f"the parameter set has no net `{name}` (has {sorted(params)})")
            try:
                nets[name] = Mlp(spec, params[name])
            except ValueError as e:
                raise ValueError(f"net `{name}`: {e}") from None
        self.nets = nets
        self.version = int(version)
        # Option values and terminations share an architecture and, in the vectorised actor,
        # their inputs: one pass computes both.
        self._values_terminations = (
            StackedMlp([nets["option_value"], nets["termination"]]) if "option_value" in nets and "termination" in nets else None
        )

    def _net(self, name: str) -> Mlp:
        try:
            return self.nets[name]
        except KeyError:
            raise RuntimeError("no parameters loaded yet") from None

    # Deterministic parts (what the parity test compares with Rust).
    def option_values(self, obs) -> np.ndarray:
        return self._net("option_value").forward(obs)

    def greedy_option(self, obs) -> int:
        if "option_value" not in self.specs:
            return 0
        return int(np.argmax(self.option_values(obs)))

    def action_probs(self, obs, option: int) -> np.ndarray:
        """Discrete: pi(.|s, option), a softmax with temperature (max subtracted)."""
        logits = self._net("policy").forward(obs)
        n = self.shape.actions
        z = logits[option * n : (option + 1) * n] / np.float32(self.cfg.temperature)
        e = np.exp(z - z.max())
        return (e / e.sum()).astype(np.float32)

    def greedy_action(self, obs, option: int) -> np.ndarray:
        """Continuous: the noiseless tanh action in environment units; discrete: the most likely."""
        if not self.shape.continuous:
            return np.array([float(np.argmax(self.action_probs(obs, option)))], dtype=np.float32)
        pre = self._net("policy").forward(obs)
        d = self.shape.action_dim
        u = np.tanh(pre[option * d : (option + 1) * d])
        return self.mid + self.half * np.clip(u, -1.0, 1.0)

    def termination_prob(self, obs, option: int) -> float:
        if "termination" not in self.specs:
            return 0.0
        return _sigmoid(self._net("termination").forward(obs)[option])

    # Sampling, with the caller's numpy Generator.
    def choose_option(self, obs, rng: np.random.Generator) -> int:
        if "option_value" not in self.specs:
            return 0
        if rng.random() < self.cfg.option_epsilon:
            return int(rng.integers(self.k))
        return self.greedy_option(obs)

    def act(self, obs, option: int, rng: np.random.Generator) -> np.ndarray:
        if not self.shape.continuous:
            probs = self.action_probs(obs, option)
            u = rng.random()
            chosen = int(np.searchsorted(np.cumsum(probs), u, side="right"))
            return np.array([float(min(chosen, len(probs) - 1))], dtype=np.float32)
        pre = self._net("policy").forward(obs)
        d = self.shape.action_dim
        u = np.tanh(pre[option * d : (option + 1) * d])
        u = u + np.float32(self.cfg.exploration_noise) * rng.standard_normal(d).astype(np.float32)
        return (self.mid + self.half * np.clip(u, -1.0, 1.0)).astype(np.float32)

    def terminates(self, obs, option: int, rng: np.random.Generator) -> bool:
        if "termination" not in self.specs:
            return False
        return bool(rng.random() < self.termination_prob(obs, option))

    def random_option(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.k))

    # Batched, for the vectorised actor: N observations (an (N, obs_dim) array) at once, one
    # forward pass per net. The random draws are the caller's, so that row i is exactly what the
    # single-observation methods above give for obs[i] with the same draws (the parity test).
    def options_from(self, obs: np.ndarray, explore_u: np.ndarray, random_options: np.ndarray) -> np.ndarray:
        """pi_Omega: a random option (``random_options``) where ``explore_u`` < epsilon, else the
        greedy one."""
        values = self._net("option_value").forward(obs) if "option_value" in self.specs else None
        return self.options_from_values(values, explore_u, random_options)

    def choose_options(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        n = len(obs)
        return self.options_from(obs, rng.random(n), rng.integers(self.k, size=n))

    def action_probs_batch(self, obs: np.ndarray, options: np.ndarray) -> np.ndarray:
        """Discrete: row i is pi(.|obs[i], options[i])."""
        logits = self._net("policy").forward(obs)
        n = self.shape.actions
        cols = np.asarray(options)[:, None] * n + np.arange(n)[None, :]
        z = np.take_along_axis(logits, cols, axis=1) / np.float32(self.cfg.temperature)
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)

    def actions_from(self, obs: np.ndarray, options: np.ndarray, draws: np.ndarray) -> np.ndarray:
        """(N, action_dim) actions. Discrete: ``draws`` are N uniforms, each sampling its row's
        action by the inverse of the cumulative distribution; continuous: (N, action_dim)
        standard normals scaled by the exploration noise."""
        options = np.asarray(options)
        if not self.shape.continuous:
            probs = self.action_probs_batch(obs, options)
            cum = np.cumsum(probs, axis=1)
            chosen = (cum <= np.asarray(draws)[:, None]).sum(axis=1)
            chosen = np.minimum(chosen, probs.shape[1] - 1)
            return chosen.astype(np.float32)[:, None]
        pre = self._net("policy").forward(obs)
        d = self.shape.action_dim
        cols = options[:, None] * d + np.arange(d)[None, :]
        u = np.tanh(np.take_along_axis(pre, cols, axis=1))
        u = u + np.float32(self.cfg.exploration_noise) * np.asarray(draws, dtype=np.float32)
        return (self.mid + self.half * np.clip(u, -1.0, 1.0)).astype(np.float32)

    def act_batch(self, obs: np.ndarray, options: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        n = len(obs)
        if self.shape.continuous:
            return self.actions_from(obs, options, rng.standard_normal((n, self.shape.action_dim)))
        return self.actions_from(obs, options, rng.random(n))

    def termination_probs(self, obs: np.ndarray, options: np.ndarray) -> np.ndarray:
        """beta(obs[i], options[i]) for every row (0 without terminations)."""
        if "termination" not in self.specs:
            return np.zeros(len(obs), dtype=np.float32)
        z = self._net("termination").forward(obs)
        z = np.take_along_axis(z, np.asarray(options)[:, None], axis=1)[:, 0]
        return (1.0 / (1.0 + np.exp(-z.astype(np.float32)))).astype(np.float32)

    def terminations_from(self, obs: np.ndarray, options: np.ndarray, draws: np.ndarray) -> np.ndarray:
        return np.asarray(draws) < self.termination_probs(obs, options)

    def values_and_terminations(self, obs: np.ndarray, options: np.ndarray):
        """Every option's value (N, K) and beta(obs[i], options[i]) (N,), in one pass where the
        algorithm has both nets; (None, zeros) without options."""
        if self._values_terminations is None:
            values = self._net("option_value").forward(obs) if "option_value" in self.specs else None
            return values, self.termination_probs(obs, options)
        values, z = self._values_terminations.forward(obs)
        z = np.take_along_axis(z, np.asarray(options)[:, None], axis=1)[:, 0]
        return values, (1.0 / (1.0 + np.exp(-z.astype(np.float32)))).astype(np.float32)

    def options_from_values(self, values, explore_u: np.ndarray, random_options: np.ndarray) -> np.ndarray:
        """:meth:`options_from` with the option values already computed (None: one option)."""
        if values is None:
            return np.zeros(len(explore_u), dtype=np.int64)
        return np.where(np.asarray(explore_u) < self.cfg.option_epsilon, np.asarray(random_options), np.argmax(values, axis=1)).astype(np.int64)
