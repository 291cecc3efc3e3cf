#!/usr/bin/env python3
"""The learner update of `hec bench learner`, written in PyTorch (CPU), for a side-by-side rate.

Two updates, each the same arithmetic as hec's (core/src/agent/continuous/):

- optionem: continuous OptionEM with K options. Twin M_theta^i(s, a) -> K heads and twin
  M_alpha^i(s) -> K regressed to the planned returns R^i (each twin on its own batch; M_alpha on
  option starts), the deterministic policy gradient through M_theta^1 every 2 steps, the
  termination gradient on A_Omega + xi every 4 steps, soft target updates every 20 steps.
  LayerNorm in every hidden layer, as GEM's nets.
- td3: TD3 (Fujimoto et al. 2018): target actions with clipped smoothing noise, twin critics
  toward r + gamma * min Q', the actor every 2 steps, tau = 0.005 target updates at the actor
  steps. No LayerNorm.

Adam (lr 1e-3) for every net. The batches are made once, up front, as hec's bench does.
Each mode is timed in turn: `eager`; `fused` (Adam with fused=True); `compiled` (fused Adam and
torch.compile of every loss). Target updates are one foreach lerp per net in every mode.
Prints one JSON object: updates_per_s of the fastest mode, that mode, the rate of each, threads,
torch version.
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
    """A net, its target copy and its Adam (fused into one kernel per step when `fused`)."""

    def __init__(self, net, fused, lr=1e-3):
        self.net = net
        self.target = mlp_copy(net)
        self.opt = torch.optim.Adam(net.parameters(), lr=lr, fused=fused)
        self.params = list(net.parameters())
        self.targets = list(self.target.parameters())

    def soft_update(self, tau):
        # t <- t + tau (p - t): one foreach kernel over every tensor of the net.
        with torch.no_grad():
            torch._foreach_lerp_(self.targets, self.params, tau)


def mlp_copy(net):
    import copy

    t = copy.deepcopy(net)
    for p in t.parameters():
        p.requires_grad_(False)
    return t


def step(twins, loss):
    """Zeroes the grads of every net the loss reaches, backpropagates, steps the first."""
    for t in twins:
        t.opt.zero_grad(set_to_none=True)
    loss.backward()
    twins[0].opt.step()


def batch(n, obs, act, k, gen):
    return {
        "obs": torch.rand(n, obs, generator=gen) * 2 - 1,
        "next_obs": torch.rand(n, obs, generator=gen) * 2 - 1,
        "act": torch.rand(n, act, generator=gen) * 2 - 1,
        "rew": -torch.rand(n, generator=gen),
        "opt": torch.randint(0, k, (n,), generator=gen),
        "start": (torch.arange(n) % 3 == 0).float(),
        "notdone": torch.ones(n),
        "r1": -5 * torch.rand(n, generator=gen),
        "r2": -5 * torch.rand(n, generator=gen),
    }


def optionem(args, fused, compile_):
    k, a, o, h, n = args.options, args.act, args.obs, args.hidden, args.batch
    theta = [Twin(mlp(o + a, h, k, True), fused) for _ in range(2)]
    alpha = [Twin(mlp(o, h, k, True), fused) for _ in range(2)]
    policy = Twin(mlp(o, h, k * a, True), fused)
    term = Twin(mlp(o, h, k, True), fused)
    gen = torch.Generator().manual_seed(1)
    batches = [batch(n, o, a, k, gen) for _ in range(2)]
    rows = torch.arange(n)
    steps = [0]

    @compile_
    def q_loss(net, x, opt, r):
        return ((net(x)[rows, opt] - r) ** 2).mean()

    @compile_
    def v_loss(net, obs, opt, r, start):
        # M_alpha on option starts only: a masked mean (no data-dependent shapes).
        return (((net(obs)[rows, opt] - r) ** 2) * start).sum() / start.sum()

    @compile_
    def policy_loss(pnet, qnet, obs, opt):
        pre = pnet(obs).view(n, k, a)[rows, opt]
        return -qnet(torch.cat([obs, torch.tanh(pre)], 1))[rows, opt].mean()

    @compile_
    def term_loss(tnet, vnet, next_obs, opt, notdone):
        v = vnet(next_obs).detach()
        adv = v[rows, opt] - v.max(1).values
        beta = torch.sigmoid(tnet(next_obs)[rows, opt])
        return (beta * (adv + 0.01) * notdone).sum() / notdone.sum()

    def update():
        steps[0] += 1
        for i, b in enumerate(batches):
            r = b["r1"] if i == 0 else b["r2"]
            x = torch.cat([b["obs"], b["act"]], 1)
            step([theta[i]], q_loss(theta[i].net, x, b["opt"], r))
            step([alpha[i]], v_loss(alpha[i].net, b["obs"], b["opt"], r, b["start"]))
        b = batches[0]
        if steps[0] % 2 == 0:
            step([policy, theta[0]], policy_loss(policy.net, theta[0].net, b["obs"], b["opt"]))
        if steps[0] % 4 == 0:
            loss = term_loss(term.net, alpha[0].net, b["next_obs"], b["opt"], b["notdone"])
            step([term, alpha[0]], loss)
        if steps[0] % 20 == 0:
            for t in theta + alpha + [policy, term]:
                t.soft_update(0.05)

    return update


def td3(args, fused, compile_):
    a, o, h, n = args.act, args.obs, args.hidden, args.batch
    critics = [Twin(mlp(o + a, h, 1, False), fused) for _ in range(2)]
    actor = Twin(mlp(o, h, a, False), fused)
    gen = torch.Generator().manual_seed(1)
    b = batch(n, o, a, 1, gen)
    steps = [0]

    @compile_
    def target(anet, c0, c1, next_obs, rew, notdone, noise):
        with torch.no_grad():
            na = (torch.tanh(anet(next_obs)) + noise).clamp(-1, 1)
            x = torch.cat([next_obs, na], 1)
            qt = torch.min(c0(x), c1(x)).squeeze(1)
            return rew + 0.99 * notdone * qt

    @compile_
    def critic_loss(net, x, y):
        return ((net(x).squeeze(1) - y) ** 2).mean()

    @compile_
    def actor_loss(anet, cnet, obs):
        return -cnet(torch.cat([obs, torch.tanh(anet(obs))], 1)).mean()

    def update():
        steps[0] += 1
        noise = (torch.randn(n, a) * 0.2).clamp(-0.5, 0.5)
        y = target(
            actor.target, critics[0].target, critics[1].target,
            b["next_obs"], b["rew"], b["notdone"], noise,
        )
        x = torch.cat([b["obs"], b["act"]], 1)
        for c in critics:
            step([c], critic_loss(c.net, x, y))
        if steps[0] % 2 == 0:
            step([actor, critics[0]], actor_loss(actor.net, critics[0].net, b["obs"]))
            for t in critics + [actor]:
                t.soft_update(0.005)

    return update


def rate(args, mode):
    """Updates per second of one mode, after a warm-up (which compiles, for `compiled`)."""
    torch.manual_seed(0)
    fused = mode in ("fused", "compiled")
    compile_ = torch.compile if mode == "compiled" else (lambda f: f)
    update = (optionem if args.algo == "optionem" else td3)(args, fused, compile_)
    for _ in range(20):
        update()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < args.seconds:
        update()
        n += 1
    return n / (time.perf_counter() - start), n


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
    p.add_argument("--modes", default="eager,fused,compiled")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    by_mode, warnings = {}, []
    for mode in args.modes.split(","):
        if mode not in ("eager", "fused", "compiled"):
            raise SystemExit(f"unknown mode {mode}")
        try:
            by_mode[mode] = rate(args, mode)[0]
        except Exception as e:  # no C++ compiler for inductor, say: report it, go on
            warnings.append(f"{mode}: {e}"[:300])
    best = max(by_mode, key=by_mode.get)
    print(json.dumps({
        "updates_per_s": by_mode[best],
        "mode": best,
        "updates_per_s_by_mode": by_mode,
        "warnings": warnings,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }))


if __name__ == "__main__":
    main()
