#!/usr/bin/env python3
"""The learner update of `hec bench learner`, written in PyTorch (CPU), for a side-by-side rate.

Two updates, each the same arithmetic as hec's (core/src/agent/continuous.rs):

- optionem: continuous OptionEM with K options. Twin M_theta^i(s, a) -> K heads and twin
  M_alpha^i(s) -> K regressed to the planned returns R^i (each twin on its own batch; M_alpha on
  option starts), the deterministic policy gradient through M_theta^1 every 2 steps, the
  termination gradient on A_Omega + xi every 4 steps, soft target updates every 20 steps.
  LayerNorm in every hidden layer, as GEM's nets.
- td3: TD3 (Fujimoto et al. 2018): target actions with clipped smoothing noise, twin critics
  toward r + gamma * min Q', the actor every 2 steps, tau = 0.005 target updates at the actor
  steps. No LayerNorm.

Adam (lr 1e-3) for every net. The batches are made once, up front, as hec's bench does.
Prints one JSON object: updates_per_s, updates, seconds, threads, torch version.
"""
import argparse
import json
import time

import torch
import torch.nn as nn


def mlp(inp, hidden, out, layer_norm):
    layers, width = [], inp
    for h in hidden:
        layers.append(nn.Linear(width, h))
        if layer_norm:
            layers.append(nn.LayerNorm(h))
        layers.append(nn.ReLU())
        width = h
    layers.append(nn.Linear(width, out))
    return nn.Sequential(*layers)


class Twin:
    """A net, its target copy and its Adam."""

    def __init__(self, net, lr=1e-3):
        self.net = net
        self.target = mlp_copy(net)
        self.opt = torch.optim.Adam(net.parameters(), lr=lr)

    def soft_update(self, tau):
        with torch.no_grad():
            for p, t in zip(self.net.parameters(), self.target.parameters()):
                t.mul_(1 - tau).add_(p, alpha=tau)


def mlp_copy(net):
    import copy

    t = copy.deepcopy(net)
    for p in t.parameters():
        p.requires_grad_(False)
    return t


def batch(n, obs, act, k, gen):
    return {
        "obs": torch.rand(n, obs, generator=gen) * 2 - 1,
        "next_obs": torch.rand(n, obs, generator=gen) * 2 - 1,
        "act": torch.rand(n, act, generator=gen) * 2 - 1,
        "rew": -torch.rand(n, generator=gen),
        "opt": torch.randint(0, k, (n,), generator=gen),
        "start": (torch.arange(n) % 3 == 0),
        "notdone": torch.ones(n),
        "r1": -5 * torch.rand(n, generator=gen),
        "r2": -5 * torch.rand(n, generator=gen),
    }


def optionem(args):
    k, a, o, h = args.options, args.act, args.obs, args.hidden
    theta = [Twin(mlp(o + a, h, k, True)) for _ in range(2)]
    alpha = [Twin(mlp(o, h, k, True)) for _ in range(2)]
    policy = Twin(mlp(o, h, k * a, True))
    term = Twin(mlp(o, h, k, True))
    gen = torch.Generator().manual_seed(1)
    batches = [batch(args.batch, o, a, k, gen) for _ in range(2)]
    rows = torch.arange(args.batch)
    steps = [0]

    def update():
        steps[0] += 1
        for i, b in enumerate(batches):
            r = b["r1"] if i == 0 else b["r2"]
            q = theta[i].net(torch.cat([b["obs"], b["act"]], 1))[rows, b["opt"]]
            loss = ((q - r) ** 2).mean()
            theta[i].opt.zero_grad(set_to_none=True)
            loss.backward()
            theta[i].opt.step()
            v = alpha[i].net(b["obs"])[rows, b["opt"]]
            m = b["start"]
            loss = ((v[m] - r[m]) ** 2).mean()
            alpha[i].opt.zero_grad(set_to_none=True)
            loss.backward()
            alpha[i].opt.step()
        b = batches[0]
        if steps[0] % 2 == 0:
            pre = policy.net(b["obs"]).view(args.batch, k, a)[rows, b["opt"]]
            q = theta[0].net(torch.cat([b["obs"], torch.tanh(pre)], 1))[rows, b["opt"]]
            loss = -q.mean()
            policy.opt.zero_grad(set_to_none=True)
            theta[0].opt.zero_grad(set_to_none=True)
            loss.backward()
            policy.opt.step()
        if steps[0] % 4 == 0:
            with torch.no_grad():
                v = alpha[0].net(b["next_obs"])
                adv = v[rows, b["opt"]] - v.max(1).values
            beta = torch.sigmoid(term.net(b["next_obs"])[rows, b["opt"]])
            loss = (beta * (adv + 0.01) * b["notdone"]).sum() / b["notdone"].sum()
            term.opt.zero_grad(set_to_none=True)
            loss.backward()
            term.opt.step()
        if steps[0] % 20 == 0:
            for t in theta + alpha + [policy, term]:
                t.soft_update(0.05)

    return update


def td3(args):
    a, o, h = args.act, args.obs, args.hidden
    critics = [Twin(mlp(o + a, h, 1, False)) for _ in range(2)]
    actor = Twin(mlp(o, h, a, False))
    gen = torch.Generator().manual_seed(1)
    b = batch(args.batch, o, a, 1, gen)
    steps = [0]

    def update():
        steps[0] += 1
        with torch.no_grad():
            noise = (torch.randn(args.batch, a) * 0.2).clamp(-0.5, 0.5)
            na = (torch.tanh(actor.target(b["next_obs"])) + noise).clamp(-1, 1)
            x = torch.cat([b["next_obs"], na], 1)
            qt = torch.min(critics[0].target(x), critics[1].target(x)).squeeze(1)
            y = b["rew"] + 0.99 * b["notdone"] * qt
        x = torch.cat([b["obs"], b["act"]], 1)
        for c in critics:
            loss = ((c.net(x).squeeze(1) - y) ** 2).mean()
            c.opt.zero_grad(set_to_none=True)
            loss.backward()
            c.opt.step()
        if steps[0] % 2 == 0:
            pa = torch.tanh(actor.net(b["obs"]))
            loss = -critics[0].net(torch.cat([b["obs"], pa], 1)).mean()
            actor.opt.zero_grad(set_to_none=True)
            critics[0].opt.zero_grad(set_to_none=True)
            loss.backward()
            actor.opt.step()
            for t in critics + [actor]:
                t.soft_update(0.005)

    return update


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--algo", choices=["optionem", "td3"], required=True)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--obs", type=int, default=7)
    p.add_argument("--act", type=int, default=2)
    p.add_argument("--options", type=int, default=4)
    p.add_argument("--hidden", type=lambda s: [int(x) for x in s.split(",")], default=[400, 300])
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    update = (optionem if args.algo == "optionem" else td3)(args)
    for _ in range(10):
        update()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < args.seconds:
        update()
        n += 1
    secs = time.perf_counter() - start
    print(json.dumps({
        "updates_per_s": n / secs,
        "updates": n,
        "seconds": secs,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }))


if __name__ == "__main__":
    main()
