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

import numpy as np
from pydantic import Field, ValidationError, field_validator

from common.config import ConfigError, Reading, StrictModel
from common.config_files import format_error
from common.presets import VARIANTS
from common.sim.default_scenarios import load_scenario
from common.sim.scenario import save_scenario
from common.unseen import UNSEEN_FILE
from rvsdrl.diagnose import DIAGNOSIS_FILES, GRAPH_PATHS_FILE, write_diagnosis

KEEP_LINES = 400  # curves kept in the repository: at most this many lines a log
TRAIN_KEYS = (
    "episode",
    "swarm_return",
    "swarm_completeness",
    "greedy_swarm_return",
    "greedy_swarm_completeness",
    "mean_step",
    "greedy_mean_step",
    "updates",
    "env_steps",
    "wall_s",
    "kept_swarm_completeness",
    "stopped",
    "stopped_length",
    "stopped_stalled",
    "learning",
    "stop_reason",
)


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


def prune(spec: ExperimentSpec) -> int:
    """Delete the UAVs' checkpoints (``decentralized/state-*.pt``, 1.5-2.7 GB a run at the
    default budget) of every finished run whose small results are kept; returns the bytes
    freed. The tables and the pictures already drawn stand; the run can no longer be drawn
    again, planned from or diagnosed (its common stage's checkpoint stays, for the RRG)."""
    from common.checkpoint import delete_states

    return sum(
        delete_states(spec.out / run.name / "decentralized")
        for run in grid(spec)
        if finished(spec.out / run.name) and finished(spec.results / run.name)
    )


def _scenario_file(spec: ExperimentSpec, scenario: str) -> Path:
    """The map a run flies (its first ``uavs`` starts), written once into OUT/maps/."""
    sc = load_scenario(scenario).model_copy(update={"name": map_name(scenario)})
    if spec.uavs is not None:
        if spec.uavs > len(sc.starts):
            raise ConfigError(f"uavs = {spec.uavs}: {scenario} has {len(sc.starts)} starts")
        sc = sc.model_copy(update={"starts": sc.starts[: spec.uavs]})
    path = spec.out / "maps" / f"{Path(scenario).stem}-{len(sc.starts)}.json"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        save_scenario(sc, path)
    return path


def map_name(scenario: str) -> str:
    """A map's name in the grid's runs and tables: its built-in name or its file's stem (two
    files of one grid never share a row, whatever names they carry inside)."""
    return Path(scenario).stem


def command(spec: ExperimentSpec, run: Run) -> list[str]:
    """The ``rvsdrl train`` command line of one run."""
    args = [
        sys.executable,
        "-m",
        "rvsdrl.cli",
        "train",
        "--variant",
        run.variant,
        "-s",
        str(_scenario_file(spec, run.scenario)),
        "-o",
        str(spec.out / run.name),
        "--seed",
        str(run.seed),
        "--set",
        f"reading={run.reading.value}",
        "--threads",
        str(spec.threads_per_run),
    ]
    for o in [*spec.overrides, *spec.settings[run.setting]]:
        args += ["--set", o]
    return args


def run_grid(spec: ExperimentSpec, log=print, poll_s: float = 2.0) -> list[Run]:
    """Run every unfinished run, ``threads // threads_per_run`` at a time; returns the runs
    that failed (each one's output is in ``OUT/<run>.log``). A run whose small results are
    kept is finished, even where its run folder is not (a fresh clone)."""
    runs = grid(spec)
    todo = [r for r in runs if not (finished(spec.out / r.name) or finished(spec.results / r.name))]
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
                    proc = subprocess.Popen(
                        command(spec, run),
                        stdout=f,
                        stderr=subprocess.STDOUT,
                        env=env,
                        start_new_session=True,
                    )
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
                log(
                    f"  {'done' if ok else 'FAILED'} {run.name} in {took / 60:.1f} min"
                    f" ({time.monotonic() - t0:.0f} s since start)"
                )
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


def _unnamed(eval_text: str) -> dict:
    """An evaluation without its map's name: the same evaluation, however it was named."""
    data = json.loads(eval_text)
    data.pop("scenario", None)
    return data


def keep_results(spec: ExperimentSpec) -> list[Path]:
    """Copy every finished run's small results into RESULTS/<run>/; returns those folders."""
    kept = []
    for run in grid(spec):
        src, dst = spec.out / run.name, spec.results / run.name
        if not finished(src):
            continue
        dst.mkdir(parents=True, exist_ok=True)
        named = {}  # scenario.json and eval.json, named by the grid's map (map_name)
        for name, field in (("scenario.json", "name"), ("eval.json", "scenario")):
            data = json.loads((src / name).read_text())
            named[name] = json.dumps(data | {field: map_name(run.scenario)}, indent=1)
        kept_eval = dst / "eval.json"
        if kept_eval.exists() and _unnamed(kept_eval.read_text()) != _unnamed(named["eval.json"]):
            for name in DIAGNOSIS_FILES:  # a run done again: its old diagnosis is not of it
                (dst / name).unlink(missing_ok=True)
        shutil.copyfile(src / "config.json", dst / "config.json")
        if (src / UNSEEN_FILE).exists():  # random starts not trained on (rvsdrl train)
            shutil.copyfile(src / UNSEEN_FILE, dst / UNSEEN_FILE)
        for name, text in named.items():
            (dst / name).write_text(text)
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
