#!/usr/bin/env python3
"""The network pass of `hec bench replan`, written in PyTorch (CPU), for a side-by-side time.

A full re-plan of OptionEM's memory evaluates, for every stored next state s' with its option
w and its mask of allowed options, the same target nets hec does (core/src/agent/optionem/bootstrap.rs,
the discrete bootstrap):

- the intra-option policy net s' -> K x A logits, softmax (temperature 1) of option w's row;
- for each of the twin M_theta nets s' -> K x A: the expectation of option w's row under that
  policy (the value of continuing the option);
- for each of the twin M_alpha nets s' -> K: the largest value among the allowed options (the
  value of switching).

Five MLPs (ReLU, no LayerNorm: the discrete defaults), in batches of --batch inputs, under
torch.inference_mode, on --threads threads. The inputs are made once, up front, as hec's
bench makes its memory before timing. Each mode is timed after a warm-up: `eager`, and
`compiled` (torch.compile of the whole pass); the JSON line reports each and the fastest.
"""
import argparse
import json
import time

import torch
import torch.nn as nn


def mlp(inp, hidden, out):
    layers, width = [], inp
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, out))
    return nn.Sequential(*layers)


class Pass(nn.Module):
    def __init__(self, obs, hidden, k, actions):
        super().__init__()
        self.k, self.a = k, actions
        self.policy = mlp(obs, hidden, k * actions)
        self.theta = nn.ModuleList([mlp(obs, hidden, k * actions) for _ in range(2)])
        self.alpha = nn.ModuleList([mlp(obs, hidden, k) for _ in range(2)])

    def forward(self, s, option, allowed):
        n = s.shape[0]
        idx = option.view(n, 1, 1).expand(n, 1, self.a)
        logits = self.policy(s).view(n, self.k, self.a).gather(1, idx).squeeze(1)
        probs = torch.softmax(logits, dim=1)
        out = []
        for theta, alpha in zip(self.theta, self.alpha):
            q = theta(s).view(n, self.k, self.a).gather(1, idx).squeeze(1)
            cont = (q * probs).sum(1)
            v = alpha(s).masked_fill(~allowed, float("-inf"))
            out.append((cont, v.max(1).values))
        return out


def run(f, obs, options, allowed, batch):
    n = obs.shape[0]
    t = time.perf_counter()
    with torch.inference_mode():
        for lo in range(0, n, batch):
            f(obs[lo : lo + batch], options[lo : lo + batch], allowed[lo : lo + batch])
    return time.perf_counter() - t


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--transitions", type=int, default=1_000_000)
    p.add_argument("--obs", type=int, default=30)
    p.add_argument("--hidden", type=lambda s: [int(x) for x in s.split(",")], default=[256, 256])
    p.add_argument("--options", type=int, default=4)
    p.add_argument("--actions", type=int, default=8)
    p.add_argument("--batch", type=int, default=8192)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--modes", default="eager,compiled")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(5)
    n = a.transitions
    obs = torch.rand(n, a.obs) * 2 - 1
    options = torch.randint(0, a.options, (n,))
    allowed = torch.ones(n, a.options, dtype=torch.bool)
    net = Pass(a.obs, a.hidden, a.options, a.actions).eval()
    for prm in net.parameters():
        prm.requires_grad_(False)
    warm = min(n, 4 * a.batch)
    seconds = {}
    for mode in a.modes.split(","):
        if mode == "eager":
            f = net
        elif mode == "compiled":
            try:
                f = torch.compile(net, dynamic=False)
                # The last batch may be shorter: compile both shapes before timing.
                run(f, obs[:warm], options[:warm], allowed[:warm], a.batch)
                if n % a.batch:
                    run(f, obs[: n % a.batch], options[: n % a.batch], allowed[: n % a.batch], a.batch)
            except Exception as e:  # no compiler on this machine: report, go on
                seconds[mode] = None
                print(json.dumps({"warning": f"torch.compile failed: {e}"[:300]}), flush=True)
                continue
        else:
            raise SystemExit(f"unknown mode {mode}")
        run(f, obs[:warm], options[:warm], allowed[:warm], a.batch)
        seconds[mode] = run(f, obs, options, allowed, a.batch)
    timed = {m: s for m, s in seconds.items() if s is not None}
    best = min(timed, key=timed.get)
    macs = sum(
        m.in_features * m.out_features for m in net.modules() if isinstance(m, nn.Linear)
    )
    print(
        json.dumps(
            {
                "seconds": timed[best],
                "mode": best,
                "seconds_by_mode": seconds,
                "gflops": 2 * macs * n / timed[best] / 1e9,
                "transitions": n,
                "batch": a.batch,
                "threads": a.threads,
                "torch": torch.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
