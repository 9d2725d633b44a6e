"""Matplotlib drawings of scenarios and paths (PNG files; no screen needed)."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from common.sim.scenario import Scenario

OBSTACLE_COLOR = "#555555"
GOAL_COLOR = "#2ca02c"


def _sphere(ax, center, radius, color, alpha) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    ax.plot_surface(
        center[0] + radius * np.cos(u) * np.sin(v),
        center[1] + radius * np.sin(u) * np.sin(v),
        center[2] + radius * np.cos(v),
        color=color,
        alpha=alpha,
        linewidth=0,
    )


def draw_scenario(ax: Axes, sc: Scenario, starts: bool = True) -> None:
    """Obstacles, goal and (optionally) start points of a 1-, 2- or 3-D scenario on ``ax``."""
    if sc.dim == 2:
        for ob in sc.obstacles:
            ax.add_patch(plt.Circle(ob.center, ob.radius, color=OBSTACLE_COLOR, alpha=0.85))
        ax.add_patch(plt.Circle(sc.goal.center, sc.goal.radius, color=GOAL_COLOR, alpha=0.8))
        if starts:
            p = sc.start_points
            ax.scatter(p[:, 0], p[:, 1], s=9, c="tab:blue", zorder=3, label="starts")
        ax.set_xlim(sc.bounds[0])
        ax.set_ylim(sc.bounds[1])
        ax.set_aspect("equal")
    elif sc.dim == 3:
        for ob in sc.obstacles:
            _sphere(ax, ob.center, ob.radius, OBSTACLE_COLOR, 0.35)
        _sphere(ax, sc.goal.center, sc.goal.radius, GOAL_COLOR, 0.6)
        if starts:
            p = sc.start_points
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=6, c="tab:blue", label="starts")
        ax.set_xlim(sc.bounds[0])
        ax.set_ylim(sc.bounds[1])
        ax.set_zlim(sc.bounds[2])
    elif sc.dim == 1:
        for ob in sc.obstacles:
            c, r = ob.center[0], ob.radius
            ax.axvspan(c - r, c + r, color=OBSTACLE_COLOR, alpha=0.85)
        g, r = sc.goal.center[0], sc.goal.radius
        ax.axvspan(g - r, g + r, color=GOAL_COLOR, alpha=0.8)
        if starts:
            ax.scatter(sc.start_points[:, 0], np.zeros(len(sc.starts)), s=9, c="tab:blue")
        ax.set_xlim(sc.bounds[0])
    else:
        raise ValueError(f"cannot draw a {sc.dim}-D scenario (1, 2 and 3 are drawn)")


def new_axes(sc: Scenario, size: float = 6.0):
    """A figure and axes suited to the scenario's dimension."""
    fig = plt.figure(figsize=(size, size if sc.dim > 1 else size / 3))
    ax = fig.add_subplot(projection="3d") if sc.dim == 3 else fig.add_subplot()
    ax.set_xlabel("x")
    if sc.dim > 1:
        ax.set_ylabel("y")
    if sc.dim == 3:
        ax.set_zlabel("z")
    return fig, ax


def draw_paths(ax: Axes, paths: list[np.ndarray], colors: list[str] | None = None) -> None:
    """Polylines (each (K+1, d)) on ``ax``."""
    for i, p in enumerate(paths):
        col = colors[i] if colors else "tab:orange"
        if p.shape[1] == 3:
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color=col, lw=0.9)
        elif p.shape[1] == 2:
            ax.plot(p[:, 0], p[:, 1], color=col, lw=0.9)
        else:
            ax.plot(p[:, 0], np.full(len(p), 0.1 * (i % 10)), color=col, lw=0.9)


def save_figure(fig, out: str | Path) -> Path:
    """Save as PNG (creating the folder) and close the figure. The picture is stored with a
    palette of 256 colours: a drawing of a 20,000-vertex RRG takes ~4× fewer bytes, and the
    pictures of docs/results/ live in the repository."""
    from PIL import Image

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=120, bbox_inches="tight")
    plt.close(fig)
    with Image.open(buf) as im:
        im.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    return out
