"""The tables and pictures of an experiment's kept results (``rvsdrl experiment``): the
paper's Table II beside ours, per-map tables, the extra columns, and the block of
``docs/RESULTS.md`` they regenerate."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError
from common.run_folder import load_run_config
from common.sim.default_scenarios import load_scenario
from common.sim.eval_file import read_eval_file
from common.unseen import UNSEEN_FILE, read_unseen
from rvsdrl.diagnose import GRAPH_PATHS_FILE
from rvsdrl.experiment import ExperimentSpec, finished, grid
from rvsdrl.report import mean_std, read_jsonl

# Table II of the paper (mean ± std over its runs), for the column beside ours
PAPER_TABLE_II: dict[str, tuple[str, str, str]] = {
    "rvsddpg": ("56.206 ± 1.929", "0.939 ± 0.073", "-0.305 ± 0.08"),
    "rvsddpg-fd": ("48.885 ± 3.326", "0.268 ± 0.051", "-0.201 ± 0.194"),
    "rvsddpg-star": ("45.834 ± 5.959", "0.579 ± 0.184", "0.056 ± 0.167"),
    "ddpg-vs": ("25.161 ± 4.172", "0.313 ± 0.117", "0.351 ± 0.316"),
    "ddpg-fs-0.6": ("55.317 ± 1.231", "0.912 ± 0.067", "-0.039 ± 0.123"),
    "ddpg-fs-2": ("46.375 ± 0.584", "0.646 ± 0.137", "0.401 ± 0.196"),
}


def wall_times(log: list[dict]) -> list[float]:
    """Seconds of the stage up to each line: a resumed run restarts ``wall_s`` at 0, so the
    segments before each restart are added up (the work redone after a checkpoint is not in
    the log, and not counted)."""
    total, prev, out = 0.0, 0.0, []
    for m in log:
        w = float(m.get("wall_s", 0.0))
        if w < prev:
            total += prev
        prev = w
        out.append(total + w)
    return out


def first_reaching(log: list[dict], key: str, level: float) -> dict | None:
    """The first logged line where ``key`` reaches ``level`` (None: never)."""
    return next((m for m in log if m.get(key) is not None and m[key] >= level), None)


def _label(folder: Path) -> tuple[str, str]:
    cfg = json.loads((folder / "config.json").read_text())
    return cfg["variant"], cfg.get("reading", "guided")


def _walls(f: Path) -> tuple[float, list[float], list[dict]]:
    """The common stage's wall time, the decentralized stage's per logged episode, its log."""
    train, common = read_jsonl(f / "train.jsonl"), read_jsonl(f / "common.jsonl")
    return (wall_times(common)[-1] if common else 0.0), wall_times(train), train


def stop_cell(train: list[dict], episodes: int | None) -> str:
    """Why a run's decentralized stage ended, in a table cell: every UAV stopped (by the
    margin to the graph's routes, by patience) or its maximum ``episodes``, with the UAVs
    still learning (logged since the stop reasons; before, told by the episode count)."""
    if not train:
        return "—"
    last = train[-1]
    if "learning" not in last:
        early = episodes is not None and last["episode"] < episodes
        return f"all stopped at {last['episode']}" if early else f"max {last['episode']}"
    if last["learning"] == 0:
        return (f"all stopped at {last['episode']} ({last['stopped_length']} margin,"
                f" {last['stopped_stalled']} patience)")  # fmt: skip
    return f"max {last['episode']} ({last['learning']} learning)"


def _groups(
    folders: list[Path], labels: dict[Path, str] | None
) -> dict[tuple[str, str], list[Path]]:
    groups: dict[tuple[str, str], list[Path]] = {}
    for f in folders:
        label = (labels or {}).get(f) or "{} ({})".format(*_label(f))
        groups.setdefault((label, read_eval_file(f / "eval.json").scenario), []).append(f)
    return dict(sorted(groups.items()))


FAILURE_NAMES = {
    "collision": "collision",
    "out_of_bounds": "out of bounds",
    "max_steps": "out of steps",
}


UNSEEN_HEAD = (" Random starts: nearest UAV | Random starts: planner |", "---|---|")


def _unseen_cells(folders: list[Path]) -> str:
    """The random starts' completeness, nearest UAV and planner, over the runs that flew them."""
    got = [u for f in folders if (u := read_unseen(f)) is not None]
    return (f" {mean_std([u['nearest']['completeness'] for u in got])} |"
            f" {mean_std([u['best']['completeness'] for u in got])} |")  # fmt: skip


def _map_run(f: Path, exact: list, cols: dict[str, list], fails: dict[str, int]) -> None:
    """One run's cells of ``maps_table``, appended to ``cols``; its failures counted."""
    ev = read_eval_file(f / "eval.json")
    cols["comp"].append(ev.summary.completeness)
    for u in ev.uavs:
        if u.outcome != "goal":
            fails[u.outcome] = fails.get(u.outcome, 0) + 1
    if q := [u.length / exact[u.id] for u in ev.uavs if u.outcome == "goal" and exact[u.id]]:
        cols["ratio"].append(float(np.mean(q)))
    if (gp := f / GRAPH_PATHS_FILE).exists():
        g = json.loads(gp.read_text())
        cols["g_reach"].append(float(np.mean(g["reaches"])))
        if q := [n / e for n, e in zip(g["length"], exact, strict=True) if n and e]:
            cols["g_ratio"].append(float(np.mean(q)))
        gl = g["length"]
        if both := [u.length / gl[u.id] for u in ev.uavs if u.outcome == "goal" and gl[u.id]]:
            cols["vs_graph"].append(float(np.mean(both)))
    common_wall, train_wall, train = _walls(f)
    cols["walls"].append((common_wall + (train_wall[-1] if train_wall else 0.0)) / 60)
    cols["stops"].append(stop_cell(train, load_run_config(f).decentralized.episodes))


def maps_table(
    folders: list[Path], out: Path, rrt_budget: float, labels: dict[Path, str] | None = None
) -> str:
    """Per row and map: what the swarm learnt against what its own RRG knows. Greedy
    completeness, the failures' outcomes (all runs together), feasible length over the exact
    shortest, the graph's own best path from the same starts (``graph_paths.json`` of
    ``rvsdrl diagnose``) over the exact shortest and over the swarm's, the wall time and why
    the decentralized stage ended; where runs flew random starts they were not trained on
    (``unseen.json``), the completeness from those of the nearest UAV and of the planner."""
    from rvsdrl.report import reference_lengths

    unseen = any((f / UNSEEN_FILE).exists() for f in folders)
    more = UNSEEN_HEAD if unseen else ("", "")
    rows = [
        "| Algorithm | Map | Runs | Greedy completeness | Failures (all runs) |"
        " Length / exact shortest | RRG reaches the goal | RRG's best path / exact shortest |"
        " Swarm / RRG length (both reach) | Wall time (min) | Decentralized stage ended |"
        + more[0],
        "|---|---|---|---|---|---|---|---|---|---|---|" + more[1],
    ]
    names = ("comp", "ratio", "g_reach", "g_ratio", "vs_graph", "walls", "stops")
    for (label, scenario), fs in _groups(folders, labels).items():
        cols: dict[str, list] = {n: [] for n in names}
        fails: dict[str, int] = {}
        for f in fs:
            sc = load_scenario(f / "scenario.json")
            exact = reference_lengths(sc, out / f"references_{sc.name}.json", rrt_budget)["exact"]
            _map_run(f, exact, cols, fails)
        failures = ", ".join(
            f"{n} {FAILURE_NAMES.get(o, o)}" for o, n in sorted(fails.items(), key=lambda x: -x[1])
        )
        rows.append(
            f"| {label} | {scenario} | {len(fs)} | {mean_std(cols['comp'])} | {failures or 'none'} |"
            f" {mean_std(cols['ratio'])} | {mean_std(cols['g_reach'], '{:.2f}')} |"
            f" {mean_std(cols['g_ratio'])} | {mean_std(cols['vs_graph'])} |"
            f" {mean_std(cols['walls'], '{:.1f}')} | {'; '.join(cols['stops'])} |"
            + (_unseen_cells(fs) if unseen else "")
        )
    return "\n".join(rows) + "\n"


def extra_table(folders: list[Path], labels: dict[Path, str] | None = None) -> str:
    """The columns Table II lacks, per row of the table and map: time, updates and env steps
    to 0.9 greedy completeness, and the wall time of both stages."""
    rows = [
        "| Algorithm | Map | Runs | Greedy completeness at the end | Runs reaching 0.9 greedy |"
        " Episodes to 0.9 | Updates per UAV to 0.9 | Env steps to 0.9 | Wall time to 0.9 (s) |"
        " Wall time, both stages (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (label, scenario), fs in _groups(folders, labels).items():
        final, reach, walls = [], [], []
        for f in fs:
            final.append(read_eval_file(f / "eval.json").summary.completeness)
            common_wall, train_wall, train = _walls(f)
            walls.append(common_wall + (train_wall[-1] if train else 0.0))
            hit = first_reaching(train, "greedy_swarm_completeness", 0.9)
            if hit is not None:
                n_uavs = len(read_eval_file(f / "eval.json").uavs)
                at = common_wall + train_wall[train.index(hit)]
                reach.append(
                    (hit["episode"], hit.get("updates", 0), hit.get("env_steps", 0) / n_uavs, at)
                )
        cols = [list(x) for x in zip(*reach, strict=True)] if reach else [[], [], [], []]
        rows.append(
            f"| {label} | {scenario} | {len(fs)} | {mean_std(final)} |"
            f" {len(reach)}/{len(fs)} | {mean_std(cols[0], '{:.0f}')} |"
            f" {mean_std(cols[1], '{:.0f}')} | {mean_std(cols[2], '{:.0f}')} |"
            f" {mean_std(cols[3], '{:.0f}')} | {mean_std(walls, '{:.0f}')} |"
        )
    return "\n".join(rows) + "\n"


def paper_table() -> str:
    rows = [
        "| Algorithm (paper) | Average Reward | Completeness Rate | Path Difference |",
        "|---|---|---|---|",
    ]
    for v, (r, c, d) in PAPER_TABLE_II.items():
        rows.append(f"| {v} | {r} | {c} | {d} |")
    return "\n".join(rows) + "\n"


PAPER_COMPLETENESS = {v: float(c.split(" ")[0]) for v, (_, c, _) in PAPER_TABLE_II.items()}


def _paper_order(ours: dict[str, float]) -> tuple[int, int, int]:
    """Of the pairs of these variants that the paper's completeness orders, how many ours
    order the same way, tie, and reverse."""
    paper = PAPER_COMPLETENESS
    held = tied = reversed_ = 0
    for a in ours:
        for b in ours:
            if a in paper and b in paper and paper[a] > paper[b]:
                held += ours[a] > ours[b]
                tied += ours[a] == ours[b]
                reversed_ += ours[a] < ours[b]
    return held, tied, reversed_


def ordering_table(folders: list[Path]) -> str:
    """The paper's ordering of the variants by completeness, checked per reading: the RRG
    variants of each reading beside the baselines (which have one reading)."""
    by: dict[tuple[str, str], list[float]] = {}
    for f in folders:
        by.setdefault(_label(f), []).append(read_eval_file(f / "eval.json").summary.completeness)
    readings = sorted({r for v, r in by if v.startswith("rvsddpg")})
    rows = [
        "| Reading | Ours, by greedy completeness (mean over runs) | Paper's pairs: same order"
        " | tied | reversed |",
        "|---|---|---|---|---|",
    ]
    for reading in readings:
        ours = {v: float(np.mean(c)) for (v, r), c in by.items()
                if r == reading or not v.startswith("rvsddpg")}  # fmt: skip
        order = sorted(ours, key=lambda v: -ours[v])
        held, tied, rev = _paper_order(ours)
        cells = ", ".join(f"{v} {ours[v]:.3f}" for v in order)
        rows.append(f"| {reading} | {cells} | {held} of {held + tied + rev} | {tied} | {rev} |")
    paper = sorted(PAPER_COMPLETENESS, key=lambda v: -PAPER_COMPLETENESS[v])
    cells = ", ".join(f"{v} {PAPER_COMPLETENESS[v]:.3f}" for v in paper)
    rows.append(f"| the paper | {cells} | | | |")
    return "\n".join(rows) + "\n"


def report(spec: ExperimentSpec, rrt_budget: float = 0.2) -> list[Path]:
    """Tables and pictures of the kept results (value maps only where the run folders with
    their checkpoints exist); written into RESULTS/ and returned."""
    from common.checkpoint import CheckpointCorrupt
    from rvsdrl.report import learning_curves, rrg_picture, table, value_map
    from rvsdrl.step_analysis import step_curves

    done = [r for r in grid(spec) if finished(spec.results / r.name)]
    if not done:
        raise ConfigError(f"{spec.results}: no finished run of {spec.name} to report")
    folders = [spec.results / r.name for r in done]
    labels = {spec.results / r.name: r.label for r in done}
    out = spec.results
    files = [table(folders, out, rrt_budget, labels), learning_curves(folders, out, labels)]
    if (steps := step_curves(folders, out, labels)) is not None:
        files.append(steps)
    extra = out / "table_extra.md"
    extra.write_text(extra_table(folders, labels))
    files.append(extra)
    if any((f / GRAPH_PATHS_FILE).exists() for f in folders):
        maps = out / "table_maps.md"
        maps.write_text(maps_table(folders, out, rrt_budget, labels))
        files.append(maps)
    if spec.paper_table:
        paper = out / "table_paper.md"
        paper.write_text(paper_table())
        order = out / "table_order.md"
        order.write_text(ordering_table(folders))
        files += [paper, order]
    graphs: set[str] = set()  # one RRG per map: the variants and readings of a seed share it
    for r in grid(spec):
        run_folder = spec.out / r.name
        if r.seed != spec.seeds[0]:  # the first seed's pictures
            continue
        if not finished(run_folder):  # a clone: the pictures drawn where the run folder was
            files += [p for p in (out / f"value_map_{r.name}.png",) if p.exists()]
            if r.scenario not in graphs and (rrg := out / f"rrg_{r.name}.png").exists():
                graphs.add(r.scenario)
                files.append(rrg)
            continue
        try:
            files.append(value_map(run_folder, out, label=r.name))
        except (FileNotFoundError, CheckpointCorrupt):  # no usable checkpoint: the table stands
            files += [p for p in (out / f"value_map_{r.name}.png",) if p.exists()]
        if r.scenario not in graphs and (rrg := rrg_picture(run_folder, out, label=r.name)):
            graphs.add(r.scenario)
            files.append(rrg)
    return files


def summary(spec: ExperimentSpec) -> dict[str, Any]:
    """How many runs of the grid are finished, and where."""
    runs = grid(spec)
    return {
        "runs": len(runs),
        "finished": sum(finished(spec.out / r.name) for r in runs),
        "kept": sum(finished(spec.results / r.name) for r in runs),
    }


def write_document(spec: ExperimentSpec, files: list[Path]) -> Path | None:
    """Rewrite the experiment's block of ``spec.document`` from the report's files."""
    if spec.document is None:
        return None
    doc = spec.document
    base = doc.parent.resolve()

    def rel(p: Path) -> str:
        return os.path.relpath(p.resolve(), base)

    s = summary(spec)
    parts = [
        f"_Generated by `rvsdrl experiment` from {s['kept']} of {s['runs']} runs of"
        f" `{spec.name}`; do not edit this block by hand._",
        "",
    ]
    for f in files:
        if f.suffix == ".md":
            parts += [f.read_text().strip(), ""]
    for f in files:
        if f.suffix == ".png":
            parts += [f"![{f.stem}]({rel(f)})", ""]
    begin, end = f"<!-- BEGIN experiment {spec.name} -->", f"<!-- END experiment {spec.name} -->"
    block = "\n".join([begin, *parts, end])
    text = doc.read_text() if doc.exists() else "# Results\n\n"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + block + rest.split(end, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(text)
    return doc
