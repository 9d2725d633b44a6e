"""Pictures and tables of trained runs (Fig. 4 and Table II of the paper, DESIGN.md §6).

``make_report(runs, out)`` writes, for the run folders given:
* ``learning_curves.png``: swarm return and completeness per decentralized episode, one line per
  variant, mean ± std over the runs (seeds) of that variant;
* ``value_map_<run>.png``: ``V(s) = Q(s, μ(s))`` of UAV 0's agent on a 50×50 grid with obstacles,
  goal and every UAV's greedy test path (2-D), or the 3-D test paths (3-D);
* ``rrg_<run>.png``: the common stage's graph drawn over the map (a sample of its edges);
* ``table.md``: Table II's layout (mean ± std over seeds) plus the feasible path length over
  the exact shortest path (2-D discs) and over RRT*.

``<run>`` is the run's label (``run_labels``): its folder name, or, when runs share a folder
name (``a/s0`` and ``b/s0``), the shortest path suffix that tells them apart (``a-s0``, ``b-s0``).
"""

from __future__ import annotations

import json
import os
import re
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from common.cli.options import RRT_BUDGET_S
from common.sim.default_scenarios import load_scenario
from common.sim.drawing import draw_paths, draw_scenario, new_axes, save_figure
from common.sim.env import normalize_states
from common.sim.eval_file import EvalFile, read_eval_file
from common.sim.scenario import Scenario


def read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def _safe(label: str) -> str:
    """``label`` with every character outside ``[A-Za-z0-9._-]`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", label) or "_"


def run_labels(runs: list[Path]) -> list[str]:
    """A distinct, filesystem-safe label per run for its picture names.

    The last ``k`` parts of every run's absolute path joined by ``-``, with the smallest ``k``
    that tells the distinct runs apart (so a run whose folder name is unique keeps it:
    ``server``; ``x/a/s0`` and ``x/b/s0`` become ``a-s0`` and ``b-s0``). A label still shared
    (the same folder given twice, or names alike once made safe) gets ``-2``, ``-3``, ... added
    in order.
    """
    parts = [Path(os.path.normpath(os.path.abspath(r))).parts[1:] or ("run",) for r in runs]
    distinct = list(dict.fromkeys(parts))
    k = 1
    while k < max((len(p) for p in distinct), default=1):
        if len({p[-k:] for p in distinct}) == len(distinct):
            break
        k += 1
    labels = [_safe("-".join(p[-k:])) for p in parts]
    taken, seen, out = set(labels), Counter[str](), []
    for label in labels:
        seen[label] += 1
        if seen[label] > 1:
            n = seen[label]
            while f"{label}-{n}" in taken:
                n += 1
            label = f"{label}-{n}"
            taken.add(label)
        out.append(label)
    return out


def _variant(run: Path) -> str:
    """The run's variant and reading, as the tables name it: ``rvsddpg (guided)``."""
    cfg = json.loads((run / "config.json").read_text())
    variant = cfg.get("variant", run.name)
    return f"{variant} ({cfg['reading']})" if "reading" in cfg else variant


# fields in which runs pooled as seeds of one row may differ: what they learn is the same
POOLABLE = ("seed", "tensorboard", "agent.device", "agent.precision",
            "common.checkpoint_every", "decentralized.checkpoint_every")  # fmt: skip


def pooling_conflicts(runs: list[Path]) -> list[str]:
    """Where runs that the report pools into one row (same variant, reading and map) were
    trained with different settings beyond ``POOLABLE``: one line per row, naming the fields."""
    from common.checkpoint import config_identity

    rows: dict[tuple[str, str], list[Path]] = defaultdict(list)
    for run in runs:
        rows[(_variant(run), load_scenario(run / "scenario.json").name)].append(run)
    out = []
    for (label, name), members in rows.items():
        flat = [_flatten(config_identity(json.loads((r / "config.json").read_text()), POOLABLE))
                for r in members]  # fmt: skip
        fields = sorted(k for k in set().union(*flat) if len({repr(f.get(k)) for f in flat}) > 1)
        if fields:
            shown = ", ".join(fields[:5]) + (
                f" and {len(fields) - 5} more" if len(fields) > 5 else ""
            )
            out.append(f"{label} on {name}: {len(members)} runs differ in {shown}")
    return out


def _flatten(tree: dict, prefix: str = "") -> dict[str, object]:
    flat: dict[str, object] = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            flat |= _flatten(v, f"{prefix}{k}.")
        else:
            flat[f"{prefix}{k}"] = v
    return flat


def by_episode(logs: list[list[dict]], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Episodes (the logs' own ``episode`` field, so a thinned log keeps its axis) and the mean
    and std of ``key`` over the runs that logged it there: each curve runs to its longest
    run's end."""
    at: dict[int, list[float]] = defaultdict(list)
    for log in logs:
        for i, m in enumerate(log):
            if m.get(key) is not None:
                at[int(m.get("episode", i + 1))].append(float(m[key]))
    ep = np.array(sorted(at))
    vals = [np.array(at[e]) for e in ep]
    mean = np.array([v.mean() for v in vals])
    std = np.array([v.std() for v in vals])
    return ep, mean, std


def learning_curves(runs: list[Path], out: Path, labels: dict[Path, str] | None = None) -> Path:
    """Return and completeness per episode: one curve per variant (and map, when the runs span
    several), mean ± std over its runs."""
    import matplotlib.pyplot as plt

    maps = {run: load_scenario(run / "scenario.json").name for run in runs}
    several = len(set(maps.values())) > 1
    groups: dict[str, list[list[dict]]] = defaultdict(list)
    for run in runs:
        variant = (labels or {}).get(run) or _variant(run)
        name = f"{variant} on {maps[run]}" if several else variant
        groups[name].append(read_jsonl(run / "train.jsonl"))
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.5))
    for variant, logs in sorted(groups.items()):
        if not any(logs):
            continue
        for ax, key in zip(axes, ("swarm_return", "swarm_completeness"), strict=True):
            ep, mean, std = by_episode(logs, key)
            (line,) = ax.plot(ep, mean, label=f"{variant} ({len(logs)} run{'s' * (len(logs) > 1)})")
            ax.fill_between(ep, mean - std, mean + std, color=line.get_color(), alpha=0.2)
            at, g, _ = by_episode(logs, f"greedy_{key}")  # the greedy evaluations, where logged
            if len(at):
                ax.plot(at, g, "--o", ms=3, color=line.get_color())
    axes[0].set(
        xlabel="decentralized episode",
        ylabel="mean return of the swarm (eq. 16)\n(solid: exploring, dashed: greedy)",
    )
    axes[1].set(
        xlabel="decentralized episode",
        ylabel="completeness (solid: exploring, dashed: greedy)",
        ylim=(0, 1),
    )
    handles, names = axes[0].get_legend_handles_labels()
    rows = -(-len(names) // 3)  # three columns under the plots
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize="small", frameon=False)
    fig.subplots_adjust(bottom=0.14 + 0.045 * rows)
    for ax in axes:
        ax.grid(alpha=0.3)
    return save_figure(fig, out / "learning_curves.png")


def value_map(run: Path, out: Path, grid: int = 50, label: str | None = None) -> Path:
    """Fig. 4 b–d: V(s) of UAV 0's agent with every UAV's greedy path (2-D); 3-D: paths only.

    Written to ``out/value_map_<label>.png`` (``label`` defaults to the run's folder name)."""
    import matplotlib.pyplot as plt

    from common.run_folder import load_swarm_agent

    sc = load_scenario(run / "scenario.json")
    ev = read_eval_file(run / "eval.json")
    paths = [np.array(u.path) for u in ev.uavs]
    reached = "white" if sc.dim == 2 else "tab:blue"  # over the value map / over white
    colors = ["tab:red" if u.outcome != "goal" else reached for u in ev.uavs]
    fig, ax = new_axes(sc)
    if sc.dim == 2:
        _, agent = load_swarm_agent(run)
        xs = np.linspace(sc.low[0], sc.high[0], grid)
        ys = np.linspace(sc.low[1], sc.high[1], grid)
        pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        obs = np.zeros((agent.k, len(pts), 2), np.float32)
        obs[0] = normalize_states(sc, pts)
        v = agent.value(obs)[0].reshape(grid, grid)
        mesh = ax.pcolormesh(xs, ys, v, shading="nearest", cmap="viridis")
        plt.colorbar(mesh, ax=ax, label="V(s) = Q(s, μ(s)) of UAV 0")
    draw_scenario(ax, sc, starts=False)
    draw_paths(ax, paths, colors)
    s = ev.summary
    ax.set_title(
        f"{ev.label()}\ncompleteness {s.completeness:.2f}, mean return {s.mean_return:.1f}"
    )  # two lines: one is wider than the axes, and the colour bar covered its end
    return save_figure(fig, out / f"value_map_{label or _safe(run.name)}.png")


def rrg_picture(
    run: Path, out: Path, max_edges: int = 40_000, label: str | None = None
) -> Path | None:
    """The common stage's RRG over the map (a uniform sample of its edges), written to
    ``out/rrg_<label>.png`` (``label`` defaults to the run's folder name)."""
    from matplotlib.collections import LineCollection

    from common.checkpoint import load_checkpoint

    found = load_checkpoint(run / "common")
    if found is None or "rrg.verts" not in found[0]:  # no common stage, or an online one
        return None
    state, _ = found
    sc = load_scenario(run / "scenario.json")
    if sc.dim != 2:
        return None
    verts, src, dst = (state[k].numpy() for k in ("rrg.verts", "rrg.src", "rrg.dst"))
    keep = src < dst
    src, dst = src[keep], dst[keep]
    if len(src) > max_edges:
        pick = np.random.default_rng(0).choice(len(src), max_edges, replace=False)
        src, dst = src[pick], dst[pick]
    fig, ax = new_axes(sc)
    ax.add_collection(
        LineCollection(np.stack([verts[src], verts[dst]], 1), lw=0.2, color="tab:blue", alpha=0.35)
    )
    draw_scenario(ax, sc, starts=False)
    ax.set_title(
        f"RRG: {len(verts):,} vertices, {int(keep.sum()):,} links (sample of {len(src):,} drawn)"
    )
    return save_figure(fig, out / f"rrg_{label or _safe(run.name)}.png")


def reference_lengths(
    sc: Scenario, cache: Path, rrt_budget: float
) -> dict[str, list[float | None]]:
    """Exact (2-D) and RRT* shortest lengths from every start, cached in ``cache``."""
    from rvsdrl.reference import exact_shortest_2d, rrt_star

    key = f"{sc.model_dump_json()}|{rrt_budget}"
    if cache.exists():
        data = json.loads(cache.read_text())
        if data.get("key") == key:
            return data
    exact = [None] * len(sc.starts)
    if sc.dim == 2:
        exact = [(r.length if (r := exact_shortest_2d(sc, s)) else None) for s in sc.start_points]
    rrt = [
        (r.length if (r := rrt_star(sc, s, rrt_budget, seed=j)) else None)
        for j, s in enumerate(sc.start_points)
    ]
    data = {"key": key, "exact": exact, "rrt_star": rrt, "rrt_budget_s": rrt_budget}
    cache.write_text(json.dumps(data))
    return data


def mean_std(values: list[float], fmt: str = "{:.3f}") -> str:
    """``mean ± std`` over runs; one run: its value, no spread; none: a dash."""
    if not values:
        return "—"
    a = np.array(values, float)
    return fmt.format(a.mean()) + (f" ± {fmt.format(a.std())}" if len(a) > 1 else "")


def table(
    runs: list[Path],
    out: Path,
    rrt_budget: float = RRT_BUDGET_S,
    labels: dict[Path, str] | None = None,
) -> Path:
    """Table II layout: per variant and map, mean ± std over its runs (seeds) of each run's
    swarm average."""
    groups: dict[tuple[str, str], list[EvalFile]] = defaultdict(list)
    refs = {}
    for run in runs:
        ev = read_eval_file(run / "eval.json")
        groups[((labels or {}).get(run) or ev.label(), ev.scenario)].append(ev)
        sc = load_scenario(run / "scenario.json")
        if ev.scenario not in refs:
            refs[ev.scenario] = reference_lengths(
                sc, out / f"references_{sc.name}.json", rrt_budget
            )
    lines = [
        "| Algorithm | Map | Runs | Average Reward | Completeness Rate | Path Difference (vs RRT*) | Length / exact shortest |",
        "|---|---|---|---|---|---|---|",
    ]
    for (variant, scenario), evs in sorted(groups.items()):
        rew, comp, diff, ratio = [], [], [], []
        ref = refs[scenario]
        for ev in evs:
            rew.append(float(np.mean([u.reward_sum for u in ev.uavs])))
            comp.append(ev.summary.completeness)
            goal = [u for u in ev.uavs if u.outcome == "goal"]
            d = [u.length - ref["rrt_star"][u.id] for u in goal if ref["rrt_star"][u.id]]
            q = [u.length / ref["exact"][u.id] for u in goal if ref["exact"][u.id]]
            if d:
                diff.append(float(np.mean(d)))
            if q:
                ratio.append(float(np.mean(q)))
        lines.append(
            f"| {variant} | {scenario} | {len(evs)} | {mean_std(rew)} | {mean_std(comp)} |"
            f" {mean_std(diff)} | {mean_std(ratio)} |"
        )
    lines += [
        "",
        f"Average reward: undiscounted reward sum of the greedy test episode, mean over UAVs; "
        f"RRT*: OMPL, {rrt_budget:g} s per start, re-checked exactly and cut at the goal entry.",
    ]
    path = out / "table.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def make_report(runs: list[Path], out: Path, rrt_budget: float = 1.0) -> list[Path]:
    """All pictures and the table for ``runs``; returns the files written."""
    out.mkdir(parents=True, exist_ok=True)
    files = [learning_curves(runs, out)]
    for run, label in zip(runs, run_labels(runs), strict=True):
        files.append(value_map(run, out, label=label))
        rrg = rrg_picture(run, out, label=label)
        if rrg:
            files.append(rrg)
    files.append(table(runs, out, rrt_budget))
    return files
