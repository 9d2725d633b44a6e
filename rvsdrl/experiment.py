"""``rvsdrl experiment FILE``: a grid of training runs (variants × readings × seeds × scenarios,
given in a TOML file), several side by side within a thread budget, then the tables and
pictures of the results from the run folders.

Each run is one ``rvsdrl train`` process in ``OUT/<run>``: a finished run (its ``eval.json``
exists) is skipped, an unfinished one resumes from its checkpoints. Every finished run's small
results (``config.json``, ``scenario.json``, ``eval.json``, thinned ``train.jsonl`` and
``common.jsonl``; for an RRG run its ``rvsdrl diagnose`` output and the graph's own paths from
every start) are kept under ``RESULTS/<run>/``, so the tables regenerate on a fresh clone
without the checkpoints (``--report-only``); the value maps need the run folders.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, ValidationError, field_validator

from common.config import ConfigError, Reading, StrictModel
from common.config_files import format_error
from common.sim.default_scenarios import load_scenario
from common.sim.eval_file import read_eval_file
from common.sim.scenario import save_scenario
from common.variants import VARIANTS
from rvsdrl.diagnose import DIAGNOSIS_FILES, GRAPH_PATHS_FILE, write_diagnosis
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
KEEP_LINES = 400  # curves kept in the repository: at most this many lines a log
TRAIN_KEYS = ("episode", "swarm_return", "swarm_completeness", "greedy_swarm_return",
              "greedy_swarm_completeness", "updates", "env_steps", "wall_s")  # fmt: skip


class ExperimentSpec(StrictModel):
    """An experiment file (TOML): the grid and where its runs and results go."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$", description="Name of the experiment.")
    out: Path = Field(description="Folder of the run folders (checkpoints: not committed).")
    results: Path = Field(description="Folder of the kept small results (committed).")
    variants: list[str] = Field(min_length=1, description="Table I variants.")
    readings: list[Reading] = Field([Reading.GUIDED], min_length=1, description="Readings.")
    seeds: list[int] = Field([0], min_length=1, description="Seeds.")
    scenarios: list[str] = Field(["default-2d"], min_length=1, description="Scenarios.")
    uavs: int | None = Field(None, ge=1, description="Fly the first N starts of each map.")
    overrides: list[str] = Field([], description="--set key=value for every run.")
    settings: dict[str, list[str]] = Field(
        {"": []},
        description="Named sets of --set key=value, one more axis of the grid (an ablation:"
        " {'' = [], 'no-graph-targets' = ['guidance.graph_targets=false'], ...}); a name is"
        " added to its runs' names and table rows.",
    )
    threads: int = Field(2, ge=1, description="Threads for all runs together.")
    threads_per_run: int = Field(1, ge=1, description="torch threads of each run.")
    document: Path | None = Field(
        None,
        description="A Markdown file (docs/RESULTS.md) whose block between the markers"
        " '<!-- BEGIN experiment NAME -->' and '<!-- END experiment NAME -->' is rewritten with"
        " the tables and pictures (added at its end if missing).",
    )
    paper_table: bool = Field(
        True, description="Add the paper's Table II to the tables (for grids of its variants)."
    )
    as_written_variants: list[str] | None = Field(
        None,
        description="Variants that also run as written (default: those with an RRG common"
        " stage); the others run in the readings they get from `readings` only.",
    )

    @field_validator("variants")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        bad = [x for x in v if x not in VARIANTS]
        if bad:
            raise ValueError(f"unknown variants {bad}: use {', '.join(VARIANTS)}")
        return v


@dataclass(frozen=True)
class Run:
    """One cell of the grid."""

    variant: str
    reading: Reading
    scenario: str
    seed: int
    setting: str = ""

    @property
    def name(self) -> str:
        setting = f"-{self.setting}" if self.setting else ""
        return (
            f"{self.variant}-{self.reading.value}{setting}-{Path(self.scenario).stem}-s{self.seed}"
        )

    @property
    def label(self) -> str:
        """Its row in the tables: ``rvsddpg (guided)``, ``rvsddpg (guided, no-graph-targets)``."""
        extra = f", {self.setting}" if self.setting else ""
        return f"{self.variant} ({self.reading.value}{extra})"


def load_spec(path: Path) -> ExperimentSpec:
    """The experiment of a TOML file (relative folders are relative to the working dir)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: {err}") from None
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_error(ExperimentSpec, err, str(path))) from None


def grid(spec: ExperimentSpec) -> list[Run]:
    """Every run of the experiment, in a stable order: seed by seed, so that a grid stopped
    half-way holds whole seeds of every cell."""
    rrg = [v for v in spec.variants if VARIANTS[v]["common"].get("kind", "rrg") == "rrg"]
    written = set(spec.as_written_variants if spec.as_written_variants is not None else rrg)
    return [
        Run(variant, reading, scenario, seed, setting)
        for seed in spec.seeds
        for scenario in spec.scenarios
        for variant in spec.variants
        for reading in spec.readings
        if reading is not Reading.AS_WRITTEN or variant in written
        for setting in spec.settings
    ]


def finished(folder: Path) -> bool:
    return (folder / "eval.json").is_file()


def _scenario_file(spec: ExperimentSpec, scenario: str) -> Path:
    """The map a run flies (its first ``uavs`` starts), written once into OUT/maps/."""
    sc = load_scenario(scenario)
    if spec.uavs is not None:
        if spec.uavs > len(sc.starts):
            raise ConfigError(f"uavs = {spec.uavs}: {scenario} has {len(sc.starts)} starts")
        sc = sc.model_copy(update={"starts": sc.starts[: spec.uavs]})
    path = spec.out / "maps" / f"{Path(scenario).stem}-{len(sc.starts)}.json"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        save_scenario(sc, path)
    return path


def command(spec: ExperimentSpec, run: Run) -> list[str]:
    """The ``rvsdrl train`` command line of one run."""
    args = [sys.executable, "-m", "rvsdrl.cli", "train", "--variant", run.variant,
            "-s", str(_scenario_file(spec, run.scenario)), "-o", str(spec.out / run.name),
            "--seed", str(run.seed), "--set", f"reading={run.reading.value}",
            "--threads", str(spec.threads_per_run)]  # fmt: skip
    for o in [*spec.overrides, *spec.settings[run.setting]]:
        args += ["--set", o]
    return args


def run_grid(spec: ExperimentSpec, log=print, poll_s: float = 2.0) -> list[Run]:
    """Run every unfinished run, ``threads // threads_per_run`` at a time; returns the runs
    that failed (each one's output is in ``OUT/<run>.log``)."""
    runs = grid(spec)
    todo = [r for r in runs if not finished(spec.out / r.name)]
    log(f"{spec.name}: {len(runs)} runs, {len(runs) - len(todo)} finished, {len(todo)} to run")
    slots = max(1, spec.threads // spec.threads_per_run)
    # numba's replay kernels too: threads beyond the cores slowed a run ~40× here
    n = str(spec.threads_per_run)
    env = os.environ | {"OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n, "NUMBA_NUM_THREADS": n}
    running: dict[Run, tuple[subprocess.Popen, float]] = {}
    failed: list[Run] = []
    spec.out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()

    def interrupted(signum: int, _frame) -> None:  # SIGTERM too (a background job ignores INT)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, interrupted)
    try:
        while todo or running:
            while todo and len(running) < slots:
                run = todo.pop(0)
                with (spec.out / f"{run.name}.log").open("w") as f:
                    proc = subprocess.Popen(command(spec, run), stdout=f, stderr=subprocess.STDOUT,
                                            env=env, start_new_session=True)  # fmt: skip
                running[run] = (proc, time.monotonic())
                log(f"  start {run.name}")
            time.sleep(poll_s)
            for run, (proc, started) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[run]
                ok = proc.returncode == 0 and finished(spec.out / run.name)
                if not ok:
                    failed.append(run)
                took = time.monotonic() - started
                log(f"  {'done' if ok else 'FAILED'} {run.name} in {took / 60:.1f} min"
                    f" ({time.monotonic() - t0:.0f} s since start)")  # fmt: skip
    finally:
        signal.signal(signal.SIGTERM, previous)
        for proc, _ in running.values():  # interrupted: the runs checkpoint and resume next time
            proc.terminate()
        for proc, _ in running.values():
            proc.wait(120)
    return failed


def _thin(lines: list[str], keys: tuple[str, ...] | None) -> list[str]:
    """At most KEEP_LINES lines (evenly spaced, the last kept), with only ``keys``."""
    if len(lines) > KEEP_LINES:
        idx = set(np.linspace(0, len(lines) - 1, KEEP_LINES).round().astype(int).tolist())
        walls = [json.loads(x).get("wall_s", 0.0) for x in lines]
        idx |= {i for i in range(len(lines) - 1) if walls[i + 1] < walls[i]}  # before a resume
        lines = [lines[i] for i in sorted(idx)]
    if keys is None:
        return lines
    out = []
    for line in lines:
        d = json.loads(line)
        out.append(json.dumps({k: d[k] for k in keys if k in d}))
    return out


def keep_results(spec: ExperimentSpec) -> list[Path]:
    """Copy every finished run's small results into RESULTS/<run>/; returns those folders."""
    kept = []
    for run in grid(spec):
        src, dst = spec.out / run.name, spec.results / run.name
        if not finished(src):
            continue
        dst.mkdir(parents=True, exist_ok=True)
        kept_eval = dst / "eval.json"
        if kept_eval.exists() and kept_eval.read_bytes() != (src / "eval.json").read_bytes():
            for name in DIAGNOSIS_FILES:  # a run done again: its old diagnosis is not of it
                (dst / name).unlink(missing_ok=True)
        for name in ("config.json", "scenario.json", "eval.json"):
            shutil.copyfile(src / name, dst / name)
        for log, keys in (
            (src / "train.jsonl", TRAIN_KEYS),
            (src / "common" / "common.jsonl", None),
        ):
            if log.exists():
                lines = [x for x in log.read_text().splitlines() if x.strip()]
                (dst / log.name).write_text("".join(x + "\n" for x in _thin(lines, keys)))
        if not (dst / GRAPH_PATHS_FILE).exists():
            with contextlib.suppress(FileNotFoundError, ValueError):  # no RRG, or no checkpoint
                write_diagnosis(src, dst)
        kept.append(dst)
    return kept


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


def _groups(
    folders: list[Path], labels: dict[Path, str] | None
) -> dict[tuple[str, str], list[Path]]:
    groups: dict[tuple[str, str], list[Path]] = {}
    for f in folders:
        label = (labels or {}).get(f) or "{} ({})".format(*_label(f))
        groups.setdefault((label, read_eval_file(f / "eval.json").scenario), []).append(f)
    return dict(sorted(groups.items()))


FAILURE_NAMES = {"collision": "collision", "out_of_bounds": "out of bounds",
                 "max_steps": "out of steps"}  # fmt: skip


def maps_table(folders: list[Path], out: Path, rrt_budget: float,
               labels: dict[Path, str] | None = None) -> str:  # fmt: skip
    """Per row and map: what the swarm learnt against what its own RRG knows. Greedy
    completeness, the failures' outcomes (all runs together), feasible length over the exact
    shortest, the graph's own best path from the same starts (``graph_paths.json`` of
    ``rvsdrl diagnose``) over the exact shortest and over the swarm's, and the wall time."""
    from rvsdrl.report import reference_lengths

    rows = ["| Algorithm | Map | Runs | Greedy completeness | Failures (all runs) |"
            " Length / exact shortest | RRG reaches the goal | RRG's best path / exact shortest |"
            " Swarm / RRG length (both reach) | Wall time (min) |",
            "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for (label, scenario), fs in _groups(folders, labels).items():
        comp, fails, ratio, g_reach, g_ratio, vs_graph, walls = [], {}, [], [], [], [], []
        for f in fs:
            ev = read_eval_file(f / "eval.json")
            sc = load_scenario(f / "scenario.json")
            exact = reference_lengths(sc, out / f"references_{sc.name}.json", rrt_budget)["exact"]
            comp.append(ev.summary.completeness)
            for u in ev.uavs:
                if u.outcome != "goal":
                    fails[u.outcome] = fails.get(u.outcome, 0) + 1
            if q := [
                u.length / exact[u.id] for u in ev.uavs if u.outcome == "goal" and exact[u.id]
            ]:
                ratio.append(float(np.mean(q)))
            if (gp := f / GRAPH_PATHS_FILE).exists():
                g = json.loads(gp.read_text())
                g_reach.append(float(np.mean(g["reaches"])))
                if q := [n / e for n, e in zip(g["length"], exact, strict=True) if n and e]:
                    g_ratio.append(float(np.mean(q)))
                both = [u.length / g["length"][u.id] for u in ev.uavs
                        if u.outcome == "goal" and g["length"][u.id]]  # fmt: skip
                if both:
                    vs_graph.append(float(np.mean(both)))
            common_wall, train_wall, _ = _walls(f)
            walls.append((common_wall + (train_wall[-1] if train_wall else 0.0)) / 60)
        failures = ", ".join(f"{n} {FAILURE_NAMES.get(o, o)}" for o, n in
                             sorted(fails.items(), key=lambda x: -x[1])) or "none"  # fmt: skip
        rows.append(
            f"| {label} | {scenario} | {len(fs)} | {mean_std(comp)} | {failures} |"
            f" {mean_std(ratio)} | {mean_std(g_reach, '{:.2f}')} | {mean_std(g_ratio)} |"
            f" {mean_std(vs_graph)} | {mean_std(walls, '{:.1f}')} |"
        )
    return "\n".join(rows) + "\n"


def extra_table(folders: list[Path], labels: dict[Path, str] | None = None) -> str:
    """The columns Table II lacks, per row of the table and map: time, updates and env steps
    to 0.9 greedy completeness, and the wall time of both stages."""
    rows = ["| Algorithm | Map | Runs | Greedy completeness at the end | Runs reaching 0.9 greedy |"
            " Episodes to 0.9 | Updates per UAV to 0.9 | Env steps to 0.9 | Wall time to 0.9 (s) |"
            " Wall time, both stages (s) |",
            "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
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
                reach.append((hit["episode"], hit.get("updates", 0),
                              hit.get("env_steps", 0) / n_uavs, at))  # fmt: skip
        cols = [list(x) for x in zip(*reach, strict=True)] if reach else [[], [], [], []]
        rows.append(
            f"| {label} | {scenario} | {len(fs)} | {mean_std(final)} |"
            f" {len(reach)}/{len(fs)} | {mean_std(cols[0], '{:.0f}')} |"
            f" {mean_std(cols[1], '{:.0f}')} | {mean_std(cols[2], '{:.0f}')} |"
            f" {mean_std(cols[3], '{:.0f}')} | {mean_std(walls, '{:.0f}')} |"
        )
    return "\n".join(rows) + "\n"


def paper_table() -> str:
    rows = ["| Algorithm (paper) | Average Reward | Completeness Rate | Path Difference |",
            "|---|---|---|---|"]  # fmt: skip
    for v, (r, c, d) in PAPER_TABLE_II.items():
        rows.append(f"| {v} | {r} | {c} | {d} |")
    return "\n".join(rows) + "\n"


def report(spec: ExperimentSpec, rrt_budget: float = 0.2) -> list[Path]:
    """Tables and pictures of the kept results (value maps only where the run folders with
    their checkpoints exist); written into RESULTS/ and returned."""
    from rvsdrl.report import learning_curves, rrg_picture, table, value_map

    done = [r for r in grid(spec) if finished(spec.results / r.name)]
    if not done:
        raise ConfigError(f"{spec.results}: no finished run of {spec.name} to report")
    folders = [spec.results / r.name for r in done]
    labels = {spec.results / r.name: r.label for r in done}
    out = spec.results
    files = [table(folders, out, rrt_budget, labels), learning_curves(folders, out, labels)]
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
        files.append(paper)
    graphs: set[str] = set()  # one RRG per map: the variants and readings of a seed share it
    for r in grid(spec):
        run_folder = spec.out / r.name
        if finished(run_folder) and r.seed == spec.seeds[0]:  # the first seed's pictures
            with contextlib.suppress(FileNotFoundError):  # no checkpoints: the table stands
                files.append(value_map(run_folder, out, label=r.name))
            if r.scenario not in graphs and (rrg := rrg_picture(run_folder, out, label=r.name)):
                graphs.add(r.scenario)
                files.append(rrg)
    return files


def summary(spec: ExperimentSpec) -> dict[str, Any]:
    """How many runs of the grid are finished, and where."""
    runs = grid(spec)
    return {"runs": len(runs), "finished": sum(finished(spec.out / r.name) for r in runs),
            "kept": sum(finished(spec.results / r.name) for r in runs)}  # fmt: skip


def write_document(spec: ExperimentSpec, files: list[Path]) -> Path | None:
    """Rewrite the experiment's block of ``spec.document`` from the report's files."""
    if spec.document is None:
        return None
    doc = spec.document
    base = doc.parent.resolve()

    def rel(p: Path) -> str:
        return os.path.relpath(p.resolve(), base)

    s = summary(spec)
    parts = [f"_Generated by `rvsdrl experiment` from {s['kept']} of {s['runs']} runs of"
             f" `{spec.name}`; do not edit this block by hand._", ""]  # fmt: skip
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
