"""Unit tests of hec_gym that need no server: nets and their input checks, the acting rules,
the chunk layout, the Ant-Wall maze, the spec section, the generated code."""

import numpy as np
import pytest

import gymnasium as gym

from hec_gym import envs
from hec_gym._generate import differences
from hec_gym.actor import OPTION_START, SWITCHED, TERMINAL, ChunkBuilder, run
from hec_gym.nets import Mlp, MlpSpec
from hec_gym.policy import ActingConfig, EnvShape, Policy


def cfg(**kw):
    base = dict(algo="optionem", options=4, hidden=(8,), layer_norm=False, option_epsilon=0.0, temperature=1.0, exploration_noise=0.0)
    base.update(kw)
    return ActingConfig(**base)


def random_params(policy, rng):
    return {n: rng.normal(size=s.num_params()).astype(np.float32) for n, s in policy.specs.items()}


def test_linear_net_is_x_times_w_transposed_plus_b():
    spec = MlpSpec(3, (), 2, False)
    # W is 2 x 3 column-major: W[o, i] at i * 2 + o.
    w = np.array([[1, 2, 3], [4, 5, 6]], dtype=np.float32)
    params = np.concatenate([w.T.reshape(-1), [0.5, -0.5]]).astype(np.float32)
    y = Mlp(spec, params).forward([1, 1, 1])
    np.testing.assert_allclose(y, [6.5, 14.5])


def test_bad_parameters_are_refused_with_the_reason():
    spec = MlpSpec(3, (4,), 2, True)
    with pytest.raises(ValueError, match="has 34 parameters, got 33"):
        Mlp(spec, np.zeros(33))
    bad = np.zeros(spec.num_params(), dtype=np.float32)
    bad[5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        Mlp(spec, bad)
    with pytest.raises(ValueError, match="features"):
        Mlp(spec, np.zeros(spec.num_params())).forward([1.0, 2.0])


def test_a_missing_net_leaves_the_policy_unchanged():
    p = Policy(cfg(), EnvShape(obs_dim=2, actions=3))
    rng = np.random.default_rng(0)
    good = random_params(p, rng)
    p.load(5, good)
    with pytest.raises(ValueError, match="termination"):
        p.load(6, {k: v for k, v in good.items() if k != "termination"})
    assert p.version == 5 and set(p.nets) == {"policy", "option_value", "termination"}


def test_algorithms_and_spaces_must_fit():
    with pytest.raises(ValueError, match="continuous"):
        Policy(cfg(algo="td3"), EnvShape(obs_dim=2, actions=3))
    with pytest.raises(ValueError, match="discrete"):
        Policy(cfg(algo="ac"), EnvShape(obs_dim=2, low=(-1.0,), high=(1.0,)))
    with pytest.raises(ValueError, match="whole configuration"):
        ActingConfig.from_config({"algo": {"name": "optionem"}})


def test_sampled_actions_follow_the_probabilities_and_stay_in_the_box():
    rng = np.random.default_rng(1)
    p = Policy(cfg(temperature=0.5), EnvShape(obs_dim=3, actions=3))
    p.load(1, random_params(p, rng))
    obs = np.array([0.3, -1.0, 2.0], dtype=np.float32)
    probs = p.action_probs(obs, 2)
    counts = np.bincount([int(p.act(obs, 2, rng)[0]) for _ in range(20000)], minlength=3) / 20000
    np.testing.assert_allclose(counts, probs, atol=0.02)
    c = Policy(cfg(exploration_noise=0.5), EnvShape(obs_dim=3, low=(-1.0, 0.0), high=(1.0, 4.0)))
    c.load(1, random_params(c, rng))
    acts = np.array([c.act(obs, o % 4, rng) for o in range(2000)])
    assert (acts[:, 0] >= -1).all() and (acts[:, 0] <= 1).all()
    assert (acts[:, 1] >= 0).all() and (acts[:, 1] <= 4).all()


def test_chunk_columns_and_flags():
    shape = EnvShape(obs_dim=2, actions=2)
    c = ChunkBuilder(7 << 40, 16, shape)
    c.push(np.array([1, 2], np.float32), 1, np.array([1.0], np.float32), 0.5, np.array([3, 4], np.float32), 2, 15, OPTION_START | SWITCHED, 9)
    m = c.message()
    assert (m.trajectory, m.first_step, m.obs_dim, m.action_dim) == (7 << 40, 16, 2, 1)
    assert np.frombuffer(m.obs, "<f4").tolist() == [1, 2]
    assert list(m.options) == [1] and list(m.next_options) == [2] and m.flags == bytes([12]) and list(m.versions) == [9]


class _Sink:
    def __init__(self):
        self.chunks = []

    def push(self, chunk):
        self.chunks.append(chunk)


class _NoParams:
    def poll(self, seen):
        return None


class _Fixed:
    def __init__(self, version, nets):
        self.snap = (1, version, nets)

    def poll(self, seen):
        return self.snap if seen < 1 else None


def _steps(chunks):
    """Per-step records of one trajectory's chunks."""
    out = []
    for c in chunks:
        n = len(c.rewards) // 4
        obs = np.frombuffer(c.obs, "<f4").reshape(n, c.obs_dim)
        nxt = np.frombuffer(c.next_obs, "<f4").reshape(n, c.obs_dim)
        for i in range(n):
            out.append((obs[i], nxt[i], c.options[i], c.next_options[i], c.flags[i], c.versions[i]))
    return out


def test_options_switch_and_start_consistently_with_the_rust_loop():
    env = gym.make("CartPole-v1")
    p = Policy(cfg(option_epsilon=0.3), envs.shape_of(env))
    rng = np.random.default_rng(4)
    nets = random_params(p, rng)
    nets["termination"][-4:] = [3.0, -3.0, 0.0, 1.0]  # the output biases: some options end often
    from hec_gym.actor import ActorSettings

    sink = _Sink()
    run(env, p, ActorSettings(actor_id=1, episodes=30, learning_starts=0, chunk_len=7, seed=2), sink, _Fixed(9, nets))
    by_traj = {}
    for c in sink.chunks:
        by_traj.setdefault(c.trajectory, []).append(c)
    switches = 0
    for chunks in by_traj.values():
        steps = _steps(chunks)
        for t, (obs, nxt, o, no, flags, version) in enumerate(steps):
            assert version == 9
            assert bool(flags & OPTION_START) == (t == 0 or bool(steps[t - 1][4] & SWITCHED))
            if t > 0:
                assert o == steps[t - 1][3], "the next option is the one that runs"
                np.testing.assert_array_equal(obs, steps[t - 1][1])
            if not flags & SWITCHED:
                assert no == o
            else:
                switches += 1
                assert not flags & TERMINAL, "no switch on a terminal step"
    assert switches > 50


def test_the_loop_pushes_every_step_in_order_and_flags_the_end():
    env = gym.make("CartPole-v1")
    p = Policy(cfg(), envs.shape_of(env))
    from hec_gym.actor import ActorSettings

    sink = _Sink()
    s = run(env, p, ActorSettings(actor_id=3, episodes=4, learning_starts=10**9, chunk_len=5, seed=0), sink, _NoParams())
    by_traj = {}
    for c in sink.chunks:
        by_traj.setdefault(c.trajectory, []).append(c)
    assert sorted(by_traj) == [(3 << 40) | e for e in range(4)]
    total = 0
    for chunks in by_traj.values():
        step = 0
        for c in chunks:
            assert c.first_step == step
            step += len(c.rewards) // 4
        assert chunks[-1].flags[-1] & (TERMINAL | 2), "the last step ends the episode"
        assert chunks[0].flags[0] & OPTION_START
        total += step
    assert total == s.steps


def test_wall_maze_places_walls_between_start_and_goal_with_one_gap():
    for seed in range(20):
        grid = envs.wall_maze(3, seed)
        assert grid == envs.wall_maze(3, seed), "the seed fixes the maze"
        cols = [c for c in range(3, envs.WALL_COLS - 1) if sum(grid[r][c] == 1 for r in range(1, envs.WALL_ROWS + 1)) > 0]
        assert len(cols) == 3
        for c in cols:
            assert sum(grid[r][c] == 0 for r in range(1, envs.WALL_ROWS + 1)) == 1
        flat = [x for row in grid for x in row]
        assert flat.count("r") == 1 and flat.count("g") == 1
    with pytest.raises(ValueError, match="walls"):
        envs.wall_maze(4, 0)


def test_spec_section_of_a_discrete_and_a_box_env():
    text = envs.spec_toml("CartPole-v1", envs.shape_of(gym.make("CartPole-v1")), 500)
    assert 'name = "gym:CartPole-v1"' in text and "actions = 2" in text and "max_steps = 500" in text
    box = envs.spec_toml("Pendulum-v1", envs.shape_of(gym.make("Pendulum-v1")), 200)
    assert "low = [-2.0]" in box and "high = [2.0]" in box


def test_generated_code_matches_the_proto():
    assert differences() == []
