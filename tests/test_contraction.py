"""Theorem 2: the Bellman operator with the step discount contracts at rate γ0^(Δs_min/κ)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from common.config import EnvConfig
from common.sim.env import Dynamics
from common.sim.scenario import Scenario


def grid_mdp(sc: Scenario, cfg: EnvConfig, spacing: float, step_multiples: list[int]):
    """A finite MDP on grid points of the free space, moves along the axes by whole cells.

    Returns (reward, discount, terminal, next_index) arrays of shape (S, A).
    """
    axes = [np.arange(lo, hi + spacing / 2, spacing) for lo, hi in sc.bounds]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, sc.dim)
    states = grid[~sc.in_obstacle(grid) & ~sc.in_goal(grid)]
    index = {tuple(np.round(p / spacing).astype(int)): i for i, p in enumerate(states)}
    moves = [
        (sign * np.eye(sc.dim)[axis], k * spacing)
        for axis in range(sc.dim)
        for sign in (1.0, -1.0)
        for k in step_multiples
    ]
    n_s, n_a = len(states), len(moves)
    reward, discount = np.zeros((n_s, n_a)), np.zeros((n_s, n_a))
    terminal, nxt = np.zeros((n_s, n_a), bool), np.zeros((n_s, n_a), int)
    dyn = Dynamics(sc, cfg)
    for a, (direction, length) in enumerate(moves):
        res = dyn.move(states, np.tile(direction, (n_s, 1)), np.full(n_s, length))
        reward[:, a], discount[:, a], terminal[:, a] = res.reward, res.discount, res.terminal
        for i in np.flatnonzero(~res.terminal):
            nxt[i, a] = index[tuple(np.round(res.next_state[i] / spacing).astype(int))]
    return reward, discount, terminal, nxt


def bellman(q, reward, discount, terminal, nxt):
    return reward + np.where(terminal, 0.0, discount * q.max(axis=1)[nxt])


@pytest.mark.parametrize(
    ("scenario", "spacing", "multiples"),
    [
        (
            Scenario(
                dim=1,
                bounds=[(0, 4)],
                obstacles=[{"center": [1.0], "radius": 0.22}],
                goal={"center": [3.6], "radius": 0.23},
                starts=[[2.0]],
            ),
            0.05,
            [1, 2, 5, 12],
        ),
        (
            Scenario(
                dim=2,
                bounds=[(0, 3), (0, 3)],
                obstacles=[{"center": [1.5, 1.5], "radius": 0.43}],
                goal={"center": [2.5, 2.5], "radius": 0.33},
                starts=[[0.5, 0.5]],
            ),
            0.1,
            [1, 3, 8],
        ),
    ],
)
def test_bellman_operator_contracts_at_the_theorem_rate(scenario, spacing, multiples) -> None:
    cfg = EnvConfig(step_min=spacing * min(multiples), gamma0=0.9, kappa=0.05)
    mdp = grid_mdp(scenario, cfg, spacing, multiples)
    rate = cfg.gamma0 ** (cfg.step_min / cfg.kappa)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(200):
        q1 = rng.normal(scale=10, size=mdp[0].shape)
        q2 = q1 + rng.normal(scale=rng.uniform(0.01, 10), size=q1.shape)
        ratio = np.abs(bellman(q1, *mdp) - bellman(q2, *mdp)).max() / np.abs(q1 - q2).max()
        worst = max(worst, ratio)
    assert worst <= rate + 1e-12
    # The bound is tight: a constant shift of Q is shrunk by exactly the smallest-step discount.
    q = rng.normal(size=mdp[0].shape)
    ratio = np.abs(bellman(q, *mdp) - bellman(q + 1.0, *mdp)).max()
    assert ratio == pytest.approx(rate, rel=1e-12)
    # Value iteration therefore converges geometrically at that rate (or faster).
    q, gaps = np.zeros_like(q), []
    for _ in range(60):
        q_new = bellman(q, *mdp)
        gaps.append(np.abs(q_new - q).max())
        q = q_new
    assert all(b <= rate * a + 1e-9 for a, b in itertools.pairwise(gaps))
