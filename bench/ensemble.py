"""One full DDPG update (critic, actor, targets) of K agents: one ensemble vs K separate agents.

The ensemble runs in fp32 and with bf16 products (``agent.precision``; bf16 only where this CPU
multiplies it natively), both against the same separate fp32 agents.

Same batch size, network and losses for all; two kinds of separate agents, updated one after the
other: K ``EnsembleDDPG`` objects with K = 1 (this project's code, one agent each: the strict
baseline) and K conventional agents (``nn.Sequential`` of ``nn.Linear``, ``torch.optim.Adam``
with its defaults, a Polyak loop over parameters), as one would write a single DDPG agent.
Two ceilings follow each result: the ten h×h products an update cannot avoid, timed alone, and
the time the ensemble's update spends in all its batched products (the profiler's self time of
``bmm``/``baddbmm``): an ensemble that did nothing else would reach the ratios printed there.

    python bench/ensemble.py [--agents 100] [--batch 256] [--hidden 64 256]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import os
import sys

import numpy as np
import torch
from timing import timed  # bench/timing.py (scripts run from bench/)
from torch import nn

from common.config import AgentConfig
from common.learning.agent import EnsembleDDPG
from common.learning.precision import bf16_native, synthetic_batch
from common.types import Batch


def batch(rng, k: int, b: int, d: int = 2) -> Batch:
    return synthetic_batch(rng, k, b, d, d + 1)


class PlainDDPG:
    """A conventional single DDPG agent with the same update as ``EnsembleDDPG``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], cfg: AgentConfig) -> None:
        def mlp(n_in: int, n_out: int, tanh: bool) -> nn.Sequential:
            layers, last = [], n_in
            for h in hidden:
                layers += [nn.Linear(last, h), nn.ReLU()]
                last = h
            layers.append(nn.Linear(last, n_out))
            return nn.Sequential(*layers, *([nn.Tanh()] if tanh else []))

        self.actor, self.critic = mlp(obs_dim, act_dim, True), mlp(obs_dim + act_dim, 1, False)
        self.actor_t, self.critic_t = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        self.a_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.c_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
        self.tau = cfg.tau

    def update(self, b: Batch) -> None:
        d = b.data
        obs, act = torch.as_tensor(d.obs[0]), torch.as_tensor(d.action[0])
        rew, nxt = torch.as_tensor(d.reward[0]), torch.as_tensor(d.next_obs[0])
        disc, term = torch.as_tensor(d.discount[0]), torch.as_tensor(d.terminal[0])
        w = torch.as_tensor(b.weight[0])
        with torch.no_grad():
            q_next = self.critic_t(torch.cat([nxt, self.actor_t(nxt)], -1)).squeeze(-1)
            y = rew + (~term).float() * disc * q_next
        q = self.critic(torch.cat([obs, act], -1)).squeeze(-1)
        loss = (w * (q - y) ** 2).mean()
        self.c_opt.zero_grad()
        loss.backward()
        self.c_opt.step()
        a_loss = -self.critic(torch.cat([obs, self.actor(obs)], -1)).mean()
        self.a_opt.zero_grad()
        a_loss.backward()
        self.a_opt.step()
        with torch.no_grad():
            for t, o in [(self.actor_t, self.actor), (self.critic_t, self.critic)]:
                for pt, po in zip(t.parameters(), o.parameters(), strict=True):
                    pt.mul_(1 - self.tau).add_(po, alpha=self.tau)


@contextlib.contextmanager
def stderr_to_devnull():
    """Keep the profiler's start/stop lines (written by its C++ side to fd 2) out of the figures."""
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def product_time(ens: EnsembleDDPG, b: Batch, repeats: int = 3) -> float:
    """Seconds of one ensemble update spent in its batched products (profiler self time)."""
    with stderr_to_devnull(), torch.profiler.profile() as prof:
        for _ in range(repeats):
            ens.update(b)
    products = [e for e in prof.key_averages() if e.key in ("aten::bmm", "aten::baddbmm")]
    return sum(e.self_cpu_time_total for e in products) / 1e6 / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 256])
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    k = args.agents
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, K = {k}, batch {args.batch}"
    )
    for h in args.hidden:
        # the raw position, as the conventional agents below see it
        cfg = AgentConfig(hidden=[h, h], fourier_octaves=0, precision="fp32")
        ens = EnsembleDDPG(k, 2, 3, cfg)
        ens16 = EnsembleDDPG(k, 2, 3, cfg.model_copy(update={"precision": "bf16"}))
        singles = [EnsembleDDPG(1, 2, 3, cfg, seed=j) for j in range(k)]
        b = batch(rng, k, args.batch)
        parts = [b.of_agents(np.array([j])) for j in range(k)]
        for e in (ens, ens16):  # the heap grows to what an update needs before any timing
            for _ in range(3):
                e.update(b)
        t_ens = timed(lambda ens=ens, b=b: ens.update(b), 5)
        t_16 = timed(lambda ens=ens16, b=b: ens.update(b), 5) if bf16_native(ens.device) else None
        t_sep = timed(
            lambda s=singles, p=parts: [a.update(x) for a, x in zip(s, p, strict=True)], 2
        )
        plain = [PlainDDPG(2, 3, [h, h], cfg) for _ in range(k)]
        t_plain = timed(
            lambda s=plain, p=parts: [a.update(x) for a, x in zip(s, p, strict=True)], 2
        )
        print(f"hidden 2×{h}: ensemble {t_ens * 1e3:8.1f} ms ({k / t_ens:,.0f} agent-updates/s)")
        print(
            f"   {k} separate EnsembleDDPG(1): {t_sep * 1e3:8.1f} ms, ratio {t_sep / t_ens:5.1f} ×"
        )
        print(
            f"   {k} conventional DDPG agents: {t_plain * 1e3:8.1f} ms, ratio {t_plain / t_ens:5.1f} ×"
        )
        ff = EnsembleDDPG(k, 2, 3, cfg.model_copy(update={"fourier_octaves": 5}))
        t_ff = timed(lambda ens=ff, b=b: ens.update(b), 5)
        print(
            f"   with the positional encoding (fourier_octaves = 5, the default):"
            f" {t_ff * 1e3:8.1f} ms, {t_ff / t_ens:4.2f} × the raw-position ensemble"
        )
        few = max(1, k // 10)  # e.g. the UAVs not yet stopped (decentralized.stop_patience)
        on = np.arange(k) < few
        t_part = timed(lambda ens=ens, b=b, on=on: ens.update(b, active=on), 5)
        alone = EnsembleDDPG(few, 2, 3, cfg)
        b_few = b.of_agents(np.arange(few))
        t_alone = timed(lambda e=alone, b=b_few: e.update(b), 5)
        print(
            f"   {few} of {k} agents active: {t_part * 1e3:8.1f} ms, {t_ens / t_part:4.1f} × less"
            f" than all {k}; an ensemble of {few} alone {t_alone * 1e3:6.1f} ms"
        )
        if t_16 is None:
            print("   bf16: not native on this CPU (skipped)")
        else:
            print(
                f"   bf16 ensemble {t_16 * 1e3:8.1f} ms: {t_ens / t_16:4.2f} × the fp32 ensemble,"
                f" {t_sep / t_16:5.1f} × / {t_plain / t_16:5.1f} × the separate agents"
            )
        auto = EnsembleDDPG(k, 2, 3, cfg.model_copy(update={"precision": "auto"}))
        probe = auto.precision_probe
        timed_by = (
            f" (its probe: fp32 {probe['fp32_ms']:.1f} ms, bf16 {probe['bf16_ms']:.1f} ms)"
            if probe
            else " (no probe: narrow layers or bf16 not native)"
        )
        print(f"   precision 'auto' takes {auto.precision.value}{timed_by}")
        # A floor no implementation beats: an update has 10 products of (B × h)·(h × h) size
        # (5 forward passes, the critic's backward, the actor's backward through critic and actor).
        x, w = torch.randn(k, args.batch, h), torch.randn(k, h, h)
        t_mm = timed(lambda x=x, w=w: torch.bmm(x, w), 20)
        print(
            f"   floor: its 10 h×h products alone take {10 * t_mm * 1e3:6.1f} ms (bmm), so "
            f"no ensemble beats {t_sep / (10 * t_mm):4.1f} × / {t_plain / (10 * t_mm):4.1f} × here"
        )
        for name, e in (("fp32", ens), ("bf16", ens16 if t_16 is not None else None)):
            if e is None:
                continue
            t_prod = product_time(e, b)
            print(
                f"   {name}: its batched products take {t_prod * 1e3:6.1f} ms of the update"
                f" (profiler): with nothing else it would reach {t_sep / t_prod:4.1f} × /"
                f" {t_plain / t_prod:4.1f} ×"
            )


if __name__ == "__main__":
    main()
