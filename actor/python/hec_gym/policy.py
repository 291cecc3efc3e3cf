"""Acting with the learner's nets, as hec's Rust actors do (core/src/agent/policy.rs and
core/src/agent/continuous/policy.rs): epsilon-greedy pi_Omega over ``option_value``, the
running option's head of ``policy`` (a softmax with temperature over discrete actions, or tanh
plus Gaussian noise in the action box), sigmoid terminations of ``termination``. The net names
come from ``net_names``, generated from the Rust learners' constants.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .net_names import ACTING, OPTION_VALUE, POLICY, TERMINATION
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


@functools.lru_cache(maxsize=8)
def _rows(n: int) -> np.ndarray:
    """0..n, the row index of a batch's gathers (read-only, shared)."""
    r = np.arange(n)
    r.flags.writeable = False
    return r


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
        self.specs = {POLICY: MlpSpec.multi_head(o, h, self.k, head, ln)}
        if cfg.algo in OPTION_ALGOS:
            value = MlpSpec.multi_head(o, h, self.k, 1, ln)
            self.specs[OPTION_VALUE] = value
            self.specs[TERMINATION] = value
        if shape.continuous:
            low = np.asarray(shape.low, dtype=np.float32)
            high = np.asarray(shape.high, dtype=np.float32)
            if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
                raise ValueError("the action box needs finite low < high in every dimension")
            self.mid = (low + high) / np.float32(2)
            self.half = (high - low) / np.float32(2)
        self._head = head
        self.nets: dict = {}
        self.version = 0
        self._fused = None
        self._fused_index: dict = {}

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
        # Every acting net shares its input and hidden widths: the vectorised actor evaluates
        # them all in one stacked pass (the policy first).
        names = [n for n in ACTING if n in nets]
        self._fused = StackedMlp([nets[n] for n in names])
        self._fused_index = {n: i for i, n in enumerate(names)}

    def _net(self, name: str) -> Mlp:
        try:
            return self.nets[name]
        except KeyError:
            raise RuntimeError("no parameters loaded yet") from None

    # Deterministic parts (what the parity test compares with Rust).
    def option_values(self, obs) -> np.ndarray:
        return self._net(OPTION_VALUE).forward(obs)

    def greedy_option(self, obs) -> int:
        if OPTION_VALUE not in self.specs:
            return 0
        return int(np.argmax(self.option_values(obs)))

    def action_probs(self, obs, option: int) -> np.ndarray:
        """Discrete: pi(.|s, option), a softmax with temperature (max subtracted)."""
        logits = self._net(POLICY).forward(obs)
        n = self.shape.actions
        z = logits[option * n : (option + 1) * n] / np.float32(self.cfg.temperature)
        e = np.exp(z - z.max())
        return (e / e.sum()).astype(np.float32)

    def greedy_action(self, obs, option: int) -> np.ndarray:
        """Continuous: the noiseless tanh action in environment units; discrete: the most likely."""
        if not self.shape.continuous:
            return np.array([float(np.argmax(self.action_probs(obs, option)))], dtype=np.float32)
        pre = self._net(POLICY).forward(obs)
        d = self.shape.action_dim
        u = np.tanh(pre[option * d : (option + 1) * d])
        return self.mid + self.half * np.clip(u, -1.0, 1.0)

    def termination_prob(self, obs, option: int) -> float:
        if TERMINATION not in self.specs:
            return 0.0
        return _sigmoid(self._net(TERMINATION).forward(obs)[option])

    # Sampling, with the caller's numpy Generator.
    def choose_option(self, obs, rng: np.random.Generator) -> int:
        if OPTION_VALUE not in self.specs:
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
        pre = self._net(POLICY).forward(obs)
        d = self.shape.action_dim
        u = np.tanh(pre[option * d : (option + 1) * d])
        u = u + np.float32(self.cfg.exploration_noise) * rng.standard_normal(d).astype(np.float32)
        return (self.mid + self.half * np.clip(u, -1.0, 1.0)).astype(np.float32)

    def terminates(self, obs, option: int, rng: np.random.Generator) -> bool:
        if TERMINATION not in self.specs:
            return False
        return bool(rng.random() < self.termination_prob(obs, option))

    def random_option(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.k))

    # Batched, for the vectorised actor: N observations (an (N, obs_dim) array) at once. The
    # random draws are the caller's, so that row i is exactly what the single-observation methods
    # above give for obs[i] with the same draws (the parity test).
    def outputs(self, obs: np.ndarray) -> "Outputs":
        """Every acting net on ``obs`` in one stacked pass."""
        if self._fused is None:
            raise RuntimeError("no parameters loaded yet")
        z = self._fused.forward(obs)
        n, k, head = len(obs), self.k, self._head
        pol = z[0, :, : k * head].reshape(n, k, head)
        values = z[self._fused_index[OPTION_VALUE], :, :k] if OPTION_VALUE in self._fused_index else None
        terms = z[self._fused_index[TERMINATION], :, :k] if TERMINATION in self._fused_index else None
        return Outputs(pol, values, terms)

    def _policy_outputs(self, obs: np.ndarray) -> "Outputs":
        return Outputs(self._net(POLICY).forward(obs).reshape(len(obs), self.k, self._head), None, None)

    def options_from(self, obs: np.ndarray, explore_u: np.ndarray, random_options: np.ndarray) -> np.ndarray:
        """pi_Omega: a random option (``random_options``) where ``explore_u`` < epsilon, else the
        greedy one."""
        values = self._net(OPTION_VALUE).forward(obs) if OPTION_VALUE in self.specs else None
        return self.options_from_values(values, explore_u, random_options)

    def choose_options(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        n = len(obs)
        return self.options_from(obs, rng.random(n), rng.integers(self.k, size=n))

    def options_from_values(self, values, explore_u: np.ndarray, random_options: np.ndarray) -> np.ndarray:
        """:meth:`options_from` with the option values already computed (None: one option)."""
        if values is None:
            return np.zeros(len(explore_u), dtype=np.int64)
        return np.where(np.asarray(explore_u) < self.cfg.option_epsilon, np.asarray(random_options), np.asarray(values).argmax(axis=1)).astype(np.int64, copy=False)

    def _probs_of(self, out: "Outputs", options: np.ndarray) -> np.ndarray:
        # The operations of action_probs, row by row, in place.
        z = out.policy[_rows(len(options)), options]
        z /= np.float32(self.cfg.temperature)
        z -= z.max(axis=1, keepdims=True)
        np.exp(z, out=z)
        z /= z.sum(axis=1, keepdims=True)
        return z

    def action_probs_batch(self, obs: np.ndarray, options: np.ndarray) -> np.ndarray:
        """Discrete: row i is pi(.|obs[i], options[i])."""
        return self._probs_of(self._policy_outputs(obs), np.asarray(options))

    def actions_of(self, out: "Outputs", options: np.ndarray, draws: np.ndarray) -> np.ndarray:
        """(N, action_dim) actions from the nets' outputs. Discrete: ``draws`` are N uniforms,
        each sampling its row's action by the inverse of the cumulative distribution;
        continuous: (N, action_dim) standard normals scaled by the exploration noise."""
        options = np.asarray(options)
        if not self.shape.continuous:
            cum = np.add.accumulate(self._probs_of(out, options), axis=1)
            # searchsorted(cum, u, side="right") capped at the last action: the entries before
            # the last one that are <= u.
            chosen = np.add.reduce(cum[:, :-1] <= np.asarray(draws)[:, None], axis=1)
            return chosen.astype(np.float32)[:, None]
        u = np.tanh(out.policy[_rows(len(options)), options])
        u = u + np.float32(self.cfg.exploration_noise) * np.asarray(draws, dtype=np.float32)
        return (self.mid + self.half * np.clip(u, -1.0, 1.0)).astype(np.float32)

    def actions_from(self, obs: np.ndarray, options: np.ndarray, draws: np.ndarray) -> np.ndarray:
        """:meth:`actions_of` evaluating the policy net on ``obs``."""
        return self.actions_of(self._policy_outputs(obs), options, draws)

    def draws(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The draws :meth:`actions_of` takes for n rows."""
        return rng.standard_normal((n, self.shape.action_dim)) if self.shape.continuous else rng.random(n)

    def act_batch(self, obs: np.ndarray, options: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.actions_from(obs, options, self.draws(len(obs), rng))

    def termination_probs_of(self, out: "Outputs", options: np.ndarray) -> np.ndarray:
        """beta(obs[i], options[i]) for every row from the nets' outputs (0 without terminations)."""
        if out.terminations is None:
            return np.zeros(len(options), dtype=np.float32)
        z = out.terminations[_rows(len(options)), np.asarray(options)]
        return (1.0 / (1.0 + np.exp(-z.astype(np.float32)))).astype(np.float32)

    def termination_probs(self, obs: np.ndarray, options: np.ndarray) -> np.ndarray:
        """:meth:`termination_probs_of` evaluating the termination net on ``obs``."""
        terms = self._net(TERMINATION).forward(obs) if TERMINATION in self.specs else None
        return self.termination_probs_of(Outputs(None, None, terms), options)

    def terminations_from(self, obs: np.ndarray, options: np.ndarray, draws: np.ndarray) -> np.ndarray:
        return np.asarray(draws) < self.termination_probs(obs, options)


@dataclass
class Outputs:
    """Every acting net's outputs for a batch of N observations: the policy's heads (N, K,
    actions or action_dim), the option values (N, K) and the termination logits (N, K) (None
    where the algorithm has no such net)."""

    policy: np.ndarray | None
    values: np.ndarray | None
    terminations: np.ndarray | None

    def update(self, rows: np.ndarray, other: "Outputs") -> "Outputs":
        """These outputs with ``rows`` replaced by ``other``'s (outputs for those rows only)."""
        def put(mine, theirs):
            if mine is None:
                return None
            mine = mine.copy()
            mine[rows] = theirs
            return mine

        return Outputs(put(self.policy, other.policy), put(self.values, other.values), put(self.terminations, other.terminations))
