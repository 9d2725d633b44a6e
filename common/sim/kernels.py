"""Compiled (numba) kernels: everything that runs once per step of a UAV or a graph edge.

One module on purpose: numba's on-disk cache is invalidated by the source file of the cached
function only, so kernels that call each other live in the same file.

* Swept-segment tests. A step from ``s`` along the unit vector ``d`` for a length ``L`` is the
  whole segment ``{s + u·d : 0 ≤ u ≤ L}``. It is cut at the first point where it enters an
  obstacle or the goal, or leaves the box (DESIGN.md §2). Balls are closed, but a segment that
  only touches a ball (tangent, or a chord shorter than ``TANGENT_TOL``·radius) does not enter.
* The path-integral reward of eq. 12 by Gauss–Legendre quadrature, and the step discount.
* The batched loops ``step_batch`` and ``decode_actions``.

With ``NUMBA_DISABLE_JIT=1`` all of it runs as plain Python (the per-UAV baseline of
``bench/env_step.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.types import Outcome

TANGENT_TOL = 1e-9  # a chord's half-length must exceed this fraction of the radius to count
# An event up to EVENT_TOL (world units) past a step's end still counts, and events closer
# than that count as simultaneous: a recorded path, whose last point was computed as a cut
# point on a surface, re-scores to the same outcome despite round-off.
EVENT_TOL = 1e-9
MOVED, GOAL, COLLISION, OUT_OF_BOUNDS = (
    int(Outcome.MOVED),
    int(Outcome.GOAL),
    int(Outcome.COLLISION),
    int(Outcome.OUT_OF_BOUNDS),
)


@njit(cache=True)
def ball_entry(s: np.ndarray, d: np.ndarray, length: float, c: np.ndarray, r: float) -> float:
    """Distance along the segment to its entry into the closed ball (c, r); inf if none.

    A segment that starts inside the ball enters it at 0. The half chord is computed from the
    perpendicular distance h as sqrt((r − h)(r + h)), which stays accurate near tangency.
    """
    b = 0.0
    for i in range(s.shape[0]):
        b += d[i] * (s[i] - c[i])
    h2 = 0.0
    for i in range(s.shape[0]):
        p = s[i] - c[i] - b * d[i]
        h2 += p * p
    h = math.sqrt(h2)
    if h >= r:
        return math.inf
    half = math.sqrt((r - h) * (r + h))
    if half <= TANGENT_TOL * r:
        return math.inf
    u_in = -b - half
    if -b + half <= 0.0 or u_in > length + EVENT_TOL:
        return math.inf
    return max(u_in, 0.0)


@njit(cache=True)
def box_exit(s: np.ndarray, d: np.ndarray, low: np.ndarray, high: np.ndarray) -> float:
    """Distance along the ray to where it leaves the closed box [low, high]; inf if never."""
    u = math.inf
    for i in range(s.shape[0]):
        if d[i] > 0.0:
            u = min(u, (high[i] - s[i]) / d[i])
        elif d[i] < 0.0:
            u = min(u, (low[i] - s[i]) / d[i])
    return max(u, 0.0)


@njit(cache=True)
def sweep(
    s: np.ndarray,
    d: np.ndarray,
    length: float,
    obs_c: np.ndarray,
    obs_r: np.ndarray,
    goal_c: np.ndarray,
    goal_r: float,
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[float, int]:
    """Cut one step at its first event: (travelled length, Outcome code).

    Touching a ball or reaching a wall while moving outwards counts as an event. Ties (within
    EVENT_TOL) resolve towards the worse event: collision, then out of bounds, then goal.
    """
    u_col = math.inf
    for m in range(obs_r.shape[0]):
        u_col = min(u_col, ball_entry(s, d, length, obs_c[m], obs_r[m]))
    u_goal = ball_entry(s, d, length, goal_c, goal_r)
    u_box = box_exit(s, d, low, high)
    u_oob = u_box if u_box <= length + EVENT_TOL else math.inf
    first = min(u_col, u_goal, u_oob)
    if first == math.inf:
        return length, MOVED
    cut = min(length, first)
    if u_col <= first + EVENT_TOL:
        return cut, COLLISION
    if u_oob <= first + EVENT_TOL:
        return cut, OUT_OF_BOUNDS
    if u_goal <= first + EVENT_TOL:
        return cut, GOAL
    return cut, MOVED


@njit(cache=True)
def point_segment_distance(p: np.ndarray, s: np.ndarray, d: np.ndarray, length: float) -> float:
    """Distance from point p to the segment s + u·d, 0 ≤ u ≤ length."""
    u = 0.0
    for i in range(s.shape[0]):
        u += (p[i] - s[i]) * d[i]
    u = min(max(u, 0.0), length)
    acc = 0.0
    for i in range(s.shape[0]):
        q = p[i] - s[i] - u * d[i]
        acc += q * q
    return math.sqrt(acc)


GL_NODES = 8  # Gauss–Legendre nodes per panel of the reward quadrature
MAX_PANELS = 256
GL_X, GL_W = np.polynomial.legendre.leggauss(GL_NODES)


@njit(cache=True)
def path_integral(
    s: np.ndarray, d: np.ndarray, length: float, goal_c: np.ndarray, rho_scale: float, decay: float
) -> float:
    """∫_0^L ρ(s + u·d)·γ0^(u/κ) du, the density part of eq. 12, with γ0^(u/κ) = exp(−λu).

    The integrand is smooth except at the goal centre, which a travelled step never reaches
    (it is cut at the goal boundary). Its complex singularities therefore lie at least ``dmin``
    (the segment's distance to the goal centre) from the segment, and Gauss–Legendre on panels
    no longer than ``dmin`` (and ``2/λ``, for the exponential) converges geometrically: 8 nodes
    per panel give ~1e-13 relative in the worst (tangent to the goal) case.
    """
    if length <= 0.0:
        return 0.0
    dmin = max(point_segment_distance(goal_c, s, d, length), 1e-12)
    panels = min(max(math.ceil(length / min(dmin, 2.0 / decay)), 1), MAX_PANELS)
    q0 = 0.0
    b = 0.0
    for i in range(s.shape[0]):
        rel = s[i] - goal_c[i]
        q0 += rel * rel
        b += rel * d[i]
    h = length / panels
    acc = 0.0
    for k in range(panels):
        for j in range(GL_NODES):
            u = h * (k + 0.5 * (GL_X[j] + 1.0))
            dist = math.sqrt(max(q0 + 2.0 * b * u + u * u, 0.0))
            acc += GL_W[j] * dist * math.exp(-decay * u)
    return -rho_scale * 0.5 * h * acc


@njit(cache=True)
def step_reward(
    s: np.ndarray,
    d: np.ndarray,
    length: float,
    outcome: int,
    goal_c: np.ndarray,
    rho_scale: float,
    decay: float,
    c_goal: float,
    c_obs: float,
    pointwise: bool,
) -> float:
    """Reward of one cut step: eq. 12 (path mode) or ρ(s') + region reward (pointwise mode)."""
    impulse = 0.0
    if outcome == GOAL:
        impulse = c_goal
    elif outcome in (COLLISION, OUT_OF_BOUNDS):
        impulse = -c_obs
    if pointwise:
        acc = 0.0
        for i in range(s.shape[0]):
            q = s[i] + length * d[i] - goal_c[i]
            acc += q * q
        return -rho_scale * math.sqrt(acc) + impulse
    return path_integral(s, d, length, goal_c, rho_scale, decay) + impulse * math.exp(
        -decay * length
    )


@njit(cache=True)
def step_batch(
    states,
    dirs,
    lengths,
    obs_c,
    obs_r,
    goal_c,
    goal_r,
    low,
    high,
    rho_scale,
    decay,
    c_goal,
    c_obs,
    pointwise,
    fixed_discount,
    gamma_fixed,
):
    """Sweep, cut, reward and discount N steps: the one loop every transition goes through."""
    n, dim = states.shape
    nxt = np.empty((n, dim))
    reward = np.empty(n)
    discount = np.empty(n)
    terminal = np.empty(n, dtype=np.bool_)
    outcome = np.empty(n, dtype=np.int8)
    cut = np.empty(n)
    for k in range(n):
        s, d = states[k], dirs[k]
        u, out = sweep(s, d, lengths[k], obs_c, obs_r, goal_c, goal_r, low, high)
        for i in range(dim):
            x = s[i] + u * d[i]
            if out == OUT_OF_BOUNDS:  # the cut point is on the wall: keep round-off inside
                x = min(max(x, low[i]), high[i])
            nxt[k, i] = x
        cut[k] = u
        outcome[k] = out
        terminal[k] = out != MOVED
        reward[k] = step_reward(s, d, u, out, goal_c, rho_scale, decay, c_goal, c_obs, pointwise)
        discount[k] = gamma_fixed if fixed_discount else math.exp(-decay * u)
    return nxt, reward, discount, terminal, outcome, cut


@njit(cache=True)
def decode_actions(actions, step_min, step_max, fixed, fixed_step):
    """Loop form of ``Dynamics.decode`` (clip to [-1, 1], affine length, normalised direction)."""
    n, dim = actions.shape[0], actions.shape[1] - 1
    dirs = np.empty((n, dim))
    lengths = np.empty(n)
    for k in range(n):
        a0 = min(max(actions[k, 0], -1.0), 1.0)
        lengths[k] = fixed_step if fixed else step_min + 0.5 * (a0 + 1.0) * (step_max - step_min)
        norm2 = 0.0
        for i in range(dim):
            x = min(max(actions[k, i + 1], -1.0), 1.0)
            dirs[k, i] = x
            norm2 += x * x
        norm = math.sqrt(norm2)
        for i in range(dim):
            if norm < 1e-12:
                dirs[k, i] = 1.0 if i == 0 else 0.0
            else:
                dirs[k, i] /= norm
    return dirs, lengths
