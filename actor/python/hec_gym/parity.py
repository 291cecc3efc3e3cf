"""What the Python policy computes for a fixture of parameters and observations, for the
Rust/Python parity test (tests/python_actor.rs writes the fixture from Rust's learners and
compares): ``python -m hec_gym.parity FIXTURE.json`` prints the results as JSON.

Per case and observation: every option's value and the greedy option (pi_Omega with epsilon 0),
per option the action probabilities (discrete) or the noiseless action in environment units
(continuous), and the termination probability.
"""

from __future__ import annotations

import json
import sys

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

from .net_names import OPTION_VALUE, TERMINATION
from .policy import ActingConfig, EnvShape, Policy


def evaluate(case: dict) -> dict:
    cfg = ActingConfig.from_config(tomllib.loads(case["config_toml"]))
    s = case["shape"]
    shape = EnvShape(obs_dim=s["obs_dim"], actions=s.get("actions", 0), low=tuple(s.get("low", [])), high=tuple(s.get("high", [])))
    policy = Policy(cfg, shape)
    policy.load(case["version"], {k: np.asarray(v, dtype=np.float32) for k, v in case["params"].items()})
    out = {"name": case["name"], "option_values": [], "greedy_option": [], "per_option": [], "termination": []}
    for obs in case["obs"]:
        obs = np.asarray(obs, dtype=np.float32)
        has_values = OPTION_VALUE in policy.specs
        out["option_values"].append(policy.option_values(obs).tolist() if has_values else None)
        out["greedy_option"].append(policy.greedy_option(obs))
        per = []
        for o in range(policy.k):
            if shape.continuous:
                per.append(policy.greedy_action(obs, o).tolist())
            else:
                per.append(policy.action_probs(obs, o).tolist())
        out["per_option"].append(per)
        out["termination"].append(
            [policy.termination_prob(obs, o) for o in range(policy.k)] if TERMINATION in policy.specs else None
        )
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m hec_gym.parity FIXTURE.json", file=sys.stderr)
        return 2
    with open(argv[0], encoding="utf-8") as f:
        fixture = json.load(f)
    json.dump({"cases": [evaluate(c) for c in fixture["cases"]]}, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
