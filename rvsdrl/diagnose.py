"""``rvsdrl diagnose RUN``: why the failing UAVs of a trained run fail where the graph does not.

For each UAV whose greedy test episode (``RUN/eval.json``) did not reach the goal: where and
how it failed, the graph's own path from its start (one straight step into the RRG, the graph
lookahead's best, then the graph's best edges from that vertex: the path ``V_G`` values), and, at the
failure point, the actor's step against the graph's best step (length and angle). Each failure
gets one cause; ``diagnosis.md`` counts them, ``diagnosis.json`` lists every UAV and
``diagnosis.png`` draws the failing paths, the graph's paths and both steps over the map.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from common.algorithm.common_stage import CommonStage
from common.algorithm.graph_guide import GraphGuide
from common.algorithm.graph_lookahead import GraphLookahead
from common.config import CommonKind, RunConfig
from common.run_folder import load_run_config, load_swarm_agent
from common.sim.default_scenarios import load_scenario
from common.sim.env import Dynamics, normalize_states
from common.sim.eval_file import read_eval_file
from common.sim.scenario import Scenario
from common.types import Outcome

GRAPH_PATHS_FILE = "graph_paths.json"  # the graph's own path from every start (reaches, length)
DIAGNOSIS_FILES = ("diagnosis.json", "diagnosis.md", "diagnosis.png", GRAPH_PATHS_FILE)
HOVER_FACTOR = 3.0  # a UAV "hovers" when its mean step is below this many Δs_min
AGREE_DEG = 30.0  # the actor's direction agrees with the graph's within this angle


@dataclass
class Failure:
    """One failing UAV."""

    uav: int
    outcome: str
    steps: int
    mean_step: float
    at: list[float]  # the failure point: the state the failing step was taken from
    actor_step: float
    actor_dir: list[float]
    graph_step: float | None  # None where no step into the graph stays free
    graph_dir: list[float] | None
    angle_deg: float | None  # between the actor's and the graph's directions
    graph_reaches_goal: bool
    graph_length: float | None
    cause: str


class GraphPaths:
    """The graph's own best path from any point: the lookahead's best step into the RRG, then
    each vertex's best out-edge (``graph_values.greedy_edges``) until an edge ends the path."""

    def __init__(self, stage: CommonStage, look: GraphLookahead) -> None:
        self.stage, self.look, self.dyn = stage, look, stage.dynamics
        self.t = stage.replay.store.view()
        self.best, self.dst = stage.guide.greedy_edges()

    def __call__(self, start: np.ndarray, max_steps: int) -> tuple[np.ndarray, bool]:
        from common.sim.env import world_states

        s = np.asarray(start, np.float64)
        _, act = self.look(s[None])
        if not np.isfinite(act).all():
            return s[None], False
        res = self.dyn.step(s[None], act)
        pts = [s, res.next_state[0]]
        if res.terminal[0]:
            return np.array(pts), int(res.outcome[0]) == Outcome.GOAL
        v = self.stage.rrg.nearest(res.next_state[0])
        for _ in range(max_steps):
            e = self.best[v]
            if e < 0:
                return np.array(pts), False
            end = world_states(self.stage.scenario, self.t.next_obs[e][None])[0]
            pts.append(end)
            if self.t.terminal[e]:
                sc = self.stage.scenario
                return np.array(pts), bool(sc.in_goal(end[None], sc.stored_tol)[0])
            v = int(self.dst[e])
        return np.array(pts), False


def _cause(f: Failure, step_min: float) -> str:
    if not f.graph_reaches_goal:
        return "the graph has no path from this start"
    if f.outcome == "max_steps" and f.mean_step < HOVER_FACTOR * step_min:
        return "hovering at Δs_min"
    if f.outcome == "max_steps":
        return "out of steps (too many short steps)"
    if f.angle_deg is not None and f.angle_deg > AGREE_DEG:
        return f"{f.outcome.replace('_', ' ')}: another direction than the graph's"
    return f"{f.outcome.replace('_', ' ')}: the graph's direction, another step length"


def _graph_of(run: Path, sc: Scenario, config: RunConfig) -> tuple[CommonStage, GraphLookahead]:
    """The run's common stage restored from its checkpoint, and the graph lookahead over it."""
    if config.common.kind is not CommonKind.RRG:
        raise ValueError(f"{run}: its common stage is {config.common.kind.value}, without an RRG")
    stage = CommonStage(sc, config)
    if not stage.restore(run / "common"):
        raise FileNotFoundError(f"{run}: no common-stage checkpoint")
    if not isinstance(stage.guide, GraphGuide):
        raise ValueError(
            f"{run}: its common stage kept no graph values (guidance.graph_targets"
            " and guidance.swarm off): nothing to compare the swarm with"
        )
    look = GraphLookahead(
        sc,
        config.env,
        stage.replay.store.view(),
        stage.guide.rows(),
        config.guidance.lookahead_neighbours,
    )
    return stage, look


def graph_paths(
    run: Path, scenario: Scenario | None = None, graph: tuple | None = None
) -> dict[str, list]:
    """The graph's own best path from every start of ``run``: whether it reaches the goal and
    its length (None where it does not), what the swarm could have learnt from its RRG.
    ``graph``: the run's ``_graph_of``, if already restored."""
    sc = scenario or load_scenario(run / "scenario.json")
    stage, look = graph or _graph_of(run, sc, load_run_config(run))
    paths_of = GraphPaths(stage, look)
    reaches, lengths = [], []
    for start in sc.start_points:
        gp, ok = paths_of(start, 10 * stage.rrg.n)
        reaches.append(bool(ok))
        lengths.append(float(np.linalg.norm(np.diff(gp, axis=0), axis=1).sum()) if ok else None)
    return {"reaches": reaches, "length": lengths}


def diagnose(
    run: Path, scenario: Scenario | None = None, graph: tuple | None = None
) -> tuple[list[Failure], list[np.ndarray], list[np.ndarray]]:
    """The failures of ``run``, their flown paths and the graph's paths from their starts
    (``scenario``: the run's own, if already loaded; ``graph``: its ``_graph_of``, likewise)."""
    config, agent = load_swarm_agent(run)
    sc = scenario or load_scenario(run / "scenario.json")
    ev = read_eval_file(run / "eval.json")
    stage, look = graph or _graph_of(run, sc, config)
    dyn = Dynamics(sc, config.env)
    paths_of = GraphPaths(stage, look)
    failing = [u for u in ev.uavs if u.outcome != "goal"]
    at = np.array(
        [
            u.path[-2] if len(u.path) > 1 and u.outcome != "max_steps" else u.path[-1]
            for u in failing
        ]
    ).reshape(-1, sc.dim)
    obs = np.zeros((agent.k, 1, sc.dim), np.float32)
    obs[[u.id for u in failing], 0] = normalize_states(sc, at)
    actor = agent.act(obs)[[u.id for u in failing], 0]
    a_dirs, a_len = dyn.decode(actor)
    _, g_act = look(at)
    failures, flown, graph = [], [], []
    for j, u in enumerate(failing):
        path = np.array(u.path)
        gp, reaches = paths_of(np.array(u.start), 10 * stage.rrg.n)
        ok = np.isfinite(g_act[j]).all()
        g_dir, g_len = dyn.decode(g_act[j : j + 1]) if ok else (None, None)
        angle = float(np.degrees(np.arccos(np.clip(a_dirs[j] @ g_dir[0], -1, 1)))) if ok else None
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        f = Failure(
            uav=u.id,
            outcome=u.outcome,
            steps=u.steps,
            mean_step=float(seg.mean()) if len(seg) else 0.0,
            at=at[j].tolist(),
            actor_step=float(a_len[j]),
            actor_dir=a_dirs[j].tolist(),
            graph_step=float(g_len[0]) if ok else None,
            graph_dir=g_dir[0].tolist() if ok else None,
            angle_deg=angle,
            graph_reaches_goal=reaches,
            graph_length=float(np.linalg.norm(np.diff(gp, axis=0), axis=1).sum())
            if reaches
            else None,
            cause="",
        )
        f.cause = _cause(f, config.env.step_min)
        failures.append(f)
        flown.append(path)
        graph.append(gp)
    return failures, flown, graph


def draw(sc: Scenario, failures: list[Failure], flown, graph, out: Path) -> Path:
    """Failing paths (red), the graph's paths from the same starts (dashed green) and, at each
    failure point, the actor's step (red arrow) against the graph's (green arrow)."""
    from common.sim.drawing import draw_paths, draw_scenario, new_axes, save_figure

    fig, ax = new_axes(sc)
    draw_scenario(ax, sc)
    draw_paths(ax, flown, ["tab:red"] * len(flown))
    for gp in graph:
        ax.plot(*gp[:, :3].T, "--", color="tab:green", lw=1.0)
    if sc.dim == 2:
        for f in failures:
            p = np.array(f.at)
            ax.plot(*p, "x", color="black", ms=6)
            steps = [
                (f.actor_dir, f.actor_step, "tab:red"),
                (f.graph_dir, f.graph_step, "tab:green"),
            ]
            for d, length, color in steps:
                if d is not None:
                    v = np.array(d) * length
                    ax.annotate("", p + v, p, arrowprops={"arrowstyle": "->", "color": color})
    from matplotlib.lines import Line2D

    keys = [
        Line2D([], [], color="tab:red", label="flown greedy path"),
        Line2D([], [], color="tab:green", ls="--", label="the graph's own path from its start"),
    ]
    if sc.dim == 2:
        keys += [Line2D([], [], color="black", marker="x", ls="", label="where the UAV failed"),
                 Line2D([], [], color="tab:red", marker=r"$\rightarrow$", ls="", ms=12,
                        label="the actor's step there"),
                 Line2D([], [], color="tab:green", marker=r"$\rightarrow$", ls="", ms=12,
                        label="the graph's step there")]  # fmt: skip
    ax.legend(handles=keys, loc="lower right", fontsize="small")
    ax.set_title(f"{len(failures)} failing UAVs")
    return save_figure(fig, out)


def cause_table(failures: list[Failure]) -> str:
    """Markdown: each cause and how many failing UAVs it explains."""
    counts = Counter(f.cause for f in failures)
    lines = ["| cause | UAVs |", "|---|---|"]
    lines += [f"| {c} | {n} |" for c, n in counts.most_common()]
    return "\n".join(lines) + "\n"


def write_diagnosis(run: Path, out: Path) -> list[Path]:
    """``diagnosis.{json,md,png}`` and ``graph_paths.json`` of ``run`` in ``out``."""
    sc = load_scenario(run / "scenario.json")
    restored = _graph_of(run, sc, load_run_config(run))  # the common checkpoint, read once
    failures, flown, graph = diagnose(run, sc, restored)
    out.mkdir(parents=True, exist_ok=True)
    (out / "diagnosis.json").write_text(json.dumps([asdict(f) for f in failures], indent=1))
    (out / "diagnosis.md").write_text(f"# Failures of {run.name}\n\n" + cause_table(failures))
    (out / GRAPH_PATHS_FILE).write_text(json.dumps(graph_paths(run, sc, restored)))
    paths = [out / name for name in DIAGNOSIS_FILES if name != "diagnosis.png"]
    if sc.dim <= 3:
        paths.append(draw(sc, failures, flown, graph, out / "diagnosis.png"))
    return paths
