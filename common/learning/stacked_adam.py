"""Adam for parameters stacked along a leading K axis, with one step count per agent.

``torch.optim.Adam`` keeps one step count per tensor, so a stacked tensor would give all K
agents the same bias correction: an agent that starts learning later (its own warm-up) would
take its first steps with another agent's correction, not the one it would have alone. Here
agent ``k`` is stepped only where ``active[k]``, with bias corrections from its own count, so
each agent follows a lone ``torch.optim.Adam`` (no weight decay) fed the same gradients at its
own steps; an inactive agent's moments and weights do not move.
"""

from __future__ import annotations

import torch


def per_agent(v: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """A (K,) vector shaped to broadcast over a stacked tensor (K, ...)."""
    return v.to(like.dtype).view(-1, *([1] * (like.dim() - 1)))


class StackedAdam:
    """Adam over stacked parameters (K, ...) with per-agent step counts."""

    def __init__(
        self,
        params,
        k: int,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        self.k, self.lr, self.betas, self.eps = k, lr, betas, eps
        self.steps = torch.zeros(k, dtype=torch.int64)
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, active: torch.Tensor | None = None) -> None:
        """One step of the agents in ``active`` (K bools; None: all)."""
        b1, b2 = self.betas
        held = [
            (p, m, v)
            for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True)
            if p.grad is not None
        ]
        if not held:
            return
        params, m, v = (list(x) for x in zip(*held, strict=True))
        grads = [p.grad for p in params]
        on = torch.ones(self.k, dtype=torch.bool) if active is None else active
        if bool(on.all()) and bool((self.steps == self.steps[0]).all()) and params[0].is_cpu:
            # all agents in step (the usual case): torch's own fused kernel, one pass
            self.steps += 1
            step = [torch.tensor(float(self.steps[0]))] * len(params)
            torch._fused_adam_(
                params,
                grads,
                m,
                v,
                [],
                step,
                amsgrad=False,
                lr=self.lr,
                beta1=b1,
                beta2=b2,
                weight_decay=0.0,
                eps=self.eps,
                maximize=False,
            )
            return
        self.steps += on
        w = on.to(torch.float64)  # inactive agents: moments and weights stay
        t = self.steps.to(torch.float64).clamp_min(1)
        torch._foreach_lerp_(m, grads, [per_agent((1 - b1) * w, p) for p in params])
        torch._foreach_lerp_(
            v, torch._foreach_mul(grads, grads), [per_agent((1 - b2) * w, p) for p in params]
        )
        denom = torch._foreach_sqrt(v)
        torch._foreach_div_(denom, [per_agent((1 - b2**t).sqrt(), p) for p in params])
        torch._foreach_add_(denom, self.eps)
        upd = torch._foreach_div(m, denom)
        torch._foreach_mul_(upd, [per_agent(self.lr / (1 - b1**t) * w, p) for p in params])
        torch._foreach_sub_(params, upd)

    def state_dict(self) -> dict:
        """Moments and step counts; the counts as (K, 1), stacked like every per-agent tensor."""
        return {
            "steps": self.steps.view(-1, 1).clone(),
            "exp_avg": [t.clone() for t in self.exp_avg],
            "exp_avg_sq": [t.clone() for t in self.exp_avg_sq],
        }

    def load_state_dict(self, state: dict) -> None:
        """This optimiser's state, or a ``torch.optim.Adam`` state of the same parameters
        (checkpoints written before per-agent counts: every agent at that step)."""
        if "param_groups" in state:
            per_param = [state["state"][i] for i in range(len(self.params))]
            step = int(per_param[0]["step"]) if per_param else 0
            state = {
                "steps": torch.full((self.k,), step, dtype=torch.int64),
                "exp_avg": [s["exp_avg"] for s in per_param],
                "exp_avg_sq": [s["exp_avg_sq"] for s in per_param],
            }
        self.steps = state["steps"].to(torch.int64).reshape(-1).clone()
        for dst, src in zip(self.exp_avg, state["exp_avg"], strict=True):
            dst.copy_(src)
        for dst, src in zip(self.exp_avg_sq, state["exp_avg_sq"], strict=True):
            dst.copy_(src)
