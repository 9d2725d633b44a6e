"""The SCMDP formulas of DESIGN.md §2: path-integral reward, step discount, eq. 16 return."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from common.config import DiscountMode, EnvConfig, RewardMode
from common.sim.env import Dynamics
from common.sim.kernels import path_integral, step_reward
from common.sim.path_score import path_return, path_returns
from common.sim.reward import RewardModel
from common.sim.scenario import Scenario
from common.types import Outcome
from tests.conftest import random_scenario


def subdivide(points: np.ndarray, rng: np.random.Generator, max_pieces: int = 6) -> np.ndarray:
    """Cut every segment into 1..max_pieces collinear sub-steps at random fractions."""
    out = [points[0]]
    for a, b in itertools.pairwise(points):
        cuts = np.sort(rng.uniform(0.0, 1.0, size=rng.integers(0, max_pieces)))
        out.extend(a + t * (b - a) for t in cuts)
        out.append(b)
    return np.array(out)


def random_path(sc: Scenario, rng: np.random.Generator, ending: str) -> np.ndarray:
    """A random polyline from a start, whose last segment aims at the goal, an obstacle or a wall."""
    pts = [sc.start_points[rng.integers(len(sc.starts))]]
    for _ in range(rng.integers(1, 8)):
        d = rng.normal(size=sc.dim)
        pts.append(pts[-1] + rng.uniform(0.01, 2.0) * d / np.linalg.norm(d))
    if ending == "goal":
        target = sc.goal_center
    elif ending == "obstacle":
        target = sc.obstacle_centers[rng.integers(len(sc.obstacles))]
    elif ending == "out":
        target = pts[-1] + 40.0 * rng.normal(size=sc.dim)
    else:
        return np.array(pts)
    pts.append(target)
    return np.array(pts)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("ending", ["goal", "obstacle", "out", "free"])
def test_subdividing_a_path_leaves_its_return_unchanged(dim: int, ending: str) -> None:
    rng = np.random.default_rng(1000 * dim + len(ending))
    cfg = EnvConfig()
    seen = set()
    for trial in range(40):
        sc = random_scenario(rng, dim)
        path = random_path(sc, rng, ending)
        fine = subdivide(path, rng)
        a, b = path_return(path, sc, cfg), path_return(fine, sc, cfg)
        assert a.outcome == b.outcome, trial
        assert b.ret == pytest.approx(a.ret, rel=1e-9, abs=1e-12), trial
        assert b.length == pytest.approx(a.length, rel=1e-12)
        np.testing.assert_allclose(b.path[-1], a.path[-1], rtol=1e-12, atol=1e-12)
        seen.add(a.outcome)
    # the random paths really did end in the intended ways (most of the time)
    wanted = {"goal": Outcome.GOAL, "obstacle": Outcome.COLLISION, "out": Outcome.OUT_OF_BOUNDS}
    if ending in wanted:
        assert wanted[ending] in seen


@pytest.mark.parametrize("dim", [2, 3])
def test_pointwise_reward_breaks_step_consistency(dim: int) -> None:
    rng = np.random.default_rng(7 + dim)
    cfg = EnvConfig(reward_mode=RewardMode.POINTWISE, discount_mode=DiscountMode.FIXED)
    rel_diffs = []
    for _ in range(30):
        sc = random_scenario(rng, dim)
        path = random_path(sc, rng, "goal")
        fine = subdivide(path, rng, max_pieces=4)
        if len(fine) == len(path):
            continue
        a, b = path_return(path, sc, cfg), path_return(fine, sc, cfg)
        rel_diffs.append(abs(a.ret - b.ret) / max(abs(a.ret), 1e-9))
    # more sub-steps collect more (negative) density terms: returns differ substantially
    assert np.median(rel_diffs) > 1e-2


@pytest.mark.parametrize("dim", [2, 3])
def test_a_step_cost_charges_every_step_so_finer_cuts_earn_less(dim: int) -> None:
    """env.step_cost (outside the SCMDP): the reward sum drops by the cost per step, and the same
    path cut into more steps earns less, where without it it earns the same."""
    rng = np.random.default_rng(31 + dim)
    cost = 0.5
    plain, costly = EnvConfig(), EnvConfig(step_cost=cost)
    for trial in range(20):
        sc = random_scenario(rng, dim)
        path = random_path(sc, rng, "goal")
        fine = subdivide(path, rng)
        a, b = path_return(path, sc, costly), path_return(fine, sc, costly)
        a0, b0 = path_return(path, sc, plain), path_return(fine, sc, plain)
        assert a.reward_sum == pytest.approx(a0.reward_sum - cost * a.steps, abs=1e-9), trial
        assert b.reward_sum == pytest.approx(b0.reward_sum - cost * b.steps, abs=1e-9), trial
        if b.steps > a.steps:
            assert b.ret < a.ret - 1e-6, trial
            assert b0.ret == pytest.approx(a0.ret, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_batched_scores_equal_one_by_one_scores(dim: int) -> None:
    """``path_returns`` (the planner's) gives ``path_return``'s score of every path: every
    ending, a path that stands still, with and without a step cost."""
    rng = np.random.default_rng(5 + dim)
    for cfg in (EnvConfig(), EnvConfig(step_cost=0.2)):
        sc = random_scenario(rng, dim)
        paths = [subdivide(random_path(sc, rng, e), rng) for e in ("goal", "obstacle", "out",
                 "free") for _ in range(10)]  # fmt: skip
        paths.append(np.repeat(sc.start_points[:1], 3, axis=0))
        # a path that ends nowhere first, too (its step count once overflowed int64)
        free = [p for p in paths if path_return(p, sc, cfg).outcome == Outcome.MOVED]
        assert free
        paths = [free[0], *paths]
        for a, b in zip(map(lambda p: path_return(p, sc, cfg), paths),
                        path_returns(paths, sc, cfg), strict=True):  # fmt: skip
            assert (a.outcome, a.steps) == (b.outcome, b.steps)
            assert b.ret == pytest.approx(a.ret, rel=1e-9, abs=1e-12)
            assert b.reward_sum == pytest.approx(a.reward_sum, rel=1e-9, abs=1e-12)
            assert b.length == pytest.approx(a.length, rel=1e-12)
            np.testing.assert_allclose(b.path, a.path, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="free space"):
        path_returns([paths[0], np.array([sc.goal_center, sc.goal_center])], sc, EnvConfig())


def trapezoid_integral(model: RewardModel, s, d, length, n=100_001) -> float:
    """The reference: ρ(s) = −C_ρ‖s − g‖/D_ref (eq. 13 as read here) times γ0^(u/κ), densely."""
    u = np.linspace(0.0, length, n)
    points = s + u[:, None] * d
    rho = (
        -model.config.c_rho
        / model.d_ref
        * np.linalg.norm(points - model.scenario.goal_center, axis=1)
    )
    f = rho * model.config.gamma0 ** (u / model.config.kappa)
    return float(np.trapezoid(f, u))


@pytest.mark.parametrize("dim", [2, 3])
def test_quadrature_matches_dense_trapezoid(dim: int) -> None:
    rng = np.random.default_rng(3 + dim)
    sc = random_scenario(rng, dim)
    model = RewardModel(sc, EnvConfig())
    g, r = sc.goal_center, sc.goal.radius
    cases = []
    for _ in range(30):  # random steps anywhere
        d = rng.normal(size=dim)
        cases.append((rng.uniform(0, 10, dim), d / np.linalg.norm(d), rng.uniform(0.01, 2.0)))
    for _ in range(10):  # steps that graze the goal ball (the hardest case for quadrature)
        d = rng.normal(size=dim)
        d /= np.linalg.norm(d)
        normal = rng.normal(size=dim)
        normal -= (normal @ d) * d
        normal /= np.linalg.norm(normal)
        closest = g + r * (1.0 + 1e-6) * normal
        cases.append((closest - 1.0 * d, d, 2.0))
    for s, d, length in cases:
        got = path_integral(s, d, length, g, model.rho_scale, model.decay)
        ref = trapezoid_integral(model, s, d, length)
        assert got == pytest.approx(ref, rel=1e-9)


def test_region_impulse_is_discounted_at_the_entry_point() -> None:
    sc = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=[{"center": [5, 8], "radius": 1}],
        goal={"center": [5, 5], "radius": 1},
        starts=[[1, 5]],
    )
    cfg = EnvConfig(c_rho=0.0, c_goal=10.0, c_obs=7.0, gamma0=0.9, kappa=0.5)
    res = Dynamics(sc, cfg).move(np.array([[2.0, 5.0]]), np.array([[1.0, 0.0]]), np.array([2.0]))
    assert res.outcome[0] == Outcome.GOAL
    assert res.length[0] == pytest.approx(2.0)  # enters the goal at x = 4
    assert res.reward[0] == pytest.approx(10.0 * 0.9 ** (2.0 / 0.5))
    assert res.discount[0] == pytest.approx(0.9 ** (2.0 / 0.5))
    res = Dynamics(sc, cfg).move(np.array([[5.0, 6.2]]), np.array([[0.0, 1.0]]), np.array([2.0]))
    assert res.outcome[0] == Outcome.COLLISION
    assert res.length[0] == pytest.approx(0.8)
    assert res.reward[0] == pytest.approx(-7.0 * 0.9 ** (0.8 / 0.5))


def test_density_and_discount_formulas() -> None:
    sc = Scenario(
        dim=2, bounds=[(0, 3), (0, 4)], goal={"center": [0.5, 0.5], "radius": 0.2}, starts=[[2, 2]]
    )
    cfg = EnvConfig(c_rho=2.0, gamma0=0.95, kappa=0.25)
    model = RewardModel(sc, cfg)
    assert model.d_ref == pytest.approx(5.0)  # arena diagonal
    # eq. 13 (pointwise mode rewards ρ at the step's end: here s' = (3.5, 4.5), ‖s' − g‖ = 5)
    rho = step_reward(
        np.array([2.0, 4.5]),
        np.array([1.0, 0.0]),
        1.5,
        int(Outcome.MOVED),
        sc.goal_center,
        model.rho_scale,
        model.decay,
        0.0,
        0.0,
        True,
    )
    assert rho == pytest.approx(-2.0 * 5.0 / 5.0)
    # eq. 15: γ_k = γ0^(L/κ) of the travelled length, or the fixed γ
    one = (np.array([[2.0, 2.0]]), np.array([[1.0, 0.0]]), np.array([0.5]))
    assert Dynamics(sc, cfg).move(*one).discount[0] == pytest.approx(0.95**2)
    fixed = EnvConfig(discount_mode=DiscountMode.FIXED, gamma_fixed=0.9)
    assert Dynamics(sc, fixed).move(*one).discount[0] == 0.9
    # a straight step of length L with ρ linear along it: closed form of ∫ (a + u) e^{-λu} du
    s, d, L = np.array([1.0, 0.5]), np.array([1.0, 0.0]), 1.5
    lam = model.decay
    a0 = 0.5  # distance from goal at u = 0, growing as a0 + u along +x
    exact = -(2.0 / 5.0) * (
        (a0 / lam) * (1 - math.exp(-lam * L)) + (1 - math.exp(-lam * L) * (1 + lam * L)) / lam**2
    )
    assert path_integral(s, d, L, sc.goal_center, model.rho_scale, lam) == pytest.approx(
        exact, rel=1e-12
    )


def test_pointwise_reward_uses_end_point_density() -> None:
    sc = Scenario(
        dim=2, bounds=[(0, 3), (0, 4)], goal={"center": [0.5, 0.5], "radius": 0.2}, starts=[[2, 2]]
    )
    cfg = EnvConfig(reward_mode=RewardMode.POINTWISE)
    res = Dynamics(sc, cfg).move(np.array([[2.0, 2.0]]), np.array([[0.0, 1.0]]), np.array([1.0]))
    assert res.reward[0] == pytest.approx(-np.linalg.norm([1.5, 2.5]) / 5.0)


def test_path_return_rejects_bad_input() -> None:
    sc = Scenario(
        dim=2, bounds=[(0, 3), (0, 4)], goal={"center": [0.5, 0.5], "radius": 0.2}, starts=[[2, 2]]
    )
    with pytest.raises(ValueError, match="shape"):
        path_return(np.zeros((3, 3)), sc, EnvConfig())
    with pytest.raises(ValueError, match=r"points\[0\]"):
        path_return(np.array([[0.5, 0.5], [2, 2]]), sc, EnvConfig())
