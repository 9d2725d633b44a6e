"""``rvsdrl experiment``: a grid of real ``rvsdrl train`` processes side by side, skipped when
finished, its small results kept, and the tables regenerated from those alone."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common.config import ConfigError
from common.sim.eval_file import read_eval_file
from rvsdrl.experiment import grid, load_spec
from rvsdrl.experiment_tables import _paper_order, _walls
from tests.swarm import TINY, TINY_SCENARIO

pytestmark = pytest.mark.timeout(400)


def write_spec(tmp: Path, **extra: str) -> Path:
    (tmp / "tiny.json").write_text(TINY_SCENARIO)
    (tmp / "RESULTS.md").write_text("# Results\n\nHand-written text stays.\n")
    sets = ", ".join(f'"{o}"' for o in TINY)
    lines = [
        'name = "tiny-grid"',
        f'out = "{tmp / "runs"}"',
        f'results = "{tmp / "kept"}"',
        f'document = "{tmp / "RESULTS.md"}"',
        'variants = ["rvsddpg", "ddpg-vs"]',
        'readings = ["guided", "as_written"]',
        "seeds = [0]",
        f'scenarios = ["{tmp / "tiny.json"}"]',
        f"overrides = [{sets}]",
        "threads = 2",
        "threads_per_run = 1",
        *[f"{k} = {v}" for k, v in extra.items()],
    ]
    path = tmp / "grid.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def experiment(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "rvsdrl.cli", "experiment", *args, "--rrt-budget", "0.05"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=360)


def test_a_grid_runs_once_keeps_its_results_and_regenerates_its_tables(tmp_path: Path) -> None:
    spec_file = write_spec(tmp_path)
    spec = load_spec(spec_file)
    names = [r.name for r in grid(spec)]  # as written: only the variant with an RRG stage
    assert names == [
        "rvsddpg-guided-tiny-s0",
        "rvsddpg-as_written-tiny-s0",
        "ddpg-vs-guided-tiny-s0",
    ]
    res = experiment(str(spec_file))
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    log = (tmp_path / "runs" / f"{names[0]}.log").read_text()
    assert "episodes of up to 20 steps (env.max_steps)" in log  # the budget and its source
    for name in names:
        kept = tmp_path / "kept" / name
        assert {p.name for p in kept.iterdir()} >= {
            "config.json",
            "scenario.json",
            "eval.json",
            "train.jsonl",
        }
    guided = tmp_path / "kept" / "rvsddpg-guided-tiny-s0"  # its diagnosis and the graph's paths
    assert {"diagnosis.md", "diagnosis.json", "graph_paths.json"} <= {
        p.name for p in guided.iterdir()
    }
    for name in names[1:]:  # as written keeps no graph values; ddpg-vs has no RRG
        assert not (tmp_path / "kept" / name / "graph_paths.json").exists()
    maps = (tmp_path / "kept" / "table_maps.md").read_text()
    failing = sum(u.outcome != "goal" for u in read_eval_file(guided / "eval.json").uavs)
    row = next(x for x in maps.splitlines() if x.startswith("| rvsddpg (guided) | tiny | 1 |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    counts = 0 if cells[4] == "none" else sum(int(w.split()[0]) for w in cells[4].split(", "))
    assert counts == failing
    assert 0 <= float(cells[6]) <= 1  # the share of starts from which the RRG reaches the goal
    common_wall, train_wall, _ = _walls(guided)
    assert float(cells[9]) == pytest.approx((common_wall + train_wall[-1]) / 60, abs=0.05)
    table = (tmp_path / "kept" / "table.md").read_text()
    for label in ("rvsddpg (guided)", "rvsddpg (as_written)", "ddpg-vs (guided)"):
        assert f"| {label} | tiny | 1 |" in table
    doc = (tmp_path / "RESULTS.md").read_text()
    assert "Hand-written text stays." in doc and "<!-- BEGIN experiment tiny-grid -->" in doc
    assert "| rvsddpg (as_written) | tiny | 1 |" in doc and "learning_curves.png" in doc
    assert "0.939 ± 0.073" in doc  # the paper's Table II beside ours
    ours = {n.split("-tiny")[0]: read_eval_file(tmp_path / "kept" / n / "eval.json")
            for n in names}  # fmt: skip
    base = ours["ddpg-vs-guided"].summary.completeness
    for reading in ("as_written", "guided"):  # the paper: rvsddpg 0.939 > ddpg-vs 0.313
        c = ours[f"rvsddpg-{reading}"].summary.completeness
        counts = f"{int(c > base)} of 1 | {int(c == base)} | {int(c < base)} |"
        row = next(x for x in doc.splitlines() if x.startswith(f"| {reading} | "))
        assert row.endswith(counts), row
    assert "| the paper | rvsddpg 0.939, ddpg-fs-0.6 0.912, ddpg-fs-2 0.646," in doc

    again = experiment(str(spec_file))  # everything finished: nothing runs again
    assert again.returncode == 0 and "3 finished, 0 to run" in again.stdout

    states = list((tmp_path / "runs").glob("*/decentralized/state-*.pt"))
    assert len(states) >= len(names)
    freed = experiment(str(spec_file), "--report-only", "--prune")  # the disk freed
    assert freed.returncode == 0, freed.stdout[-3000:] + freed.stderr[-3000:]
    assert "pruned" in freed.stdout and not any(s.exists() for s in states)
    assert all((tmp_path / "runs" / n / "common").is_dir() for n in names)
    pruned = experiment(str(spec_file), "--report-only")  # the tables and pictures stand
    assert pruned.returncode == 0, pruned.stdout[-3000:] + pruned.stderr[-3000:]
    assert (tmp_path / "kept" / "table.md").read_text() == table
    assert "value_map_rvsddpg-guided-tiny-s0.png" in (tmp_path / "RESULTS.md").read_text()

    shutil.rmtree(tmp_path / "runs")  # a fresh clone: the kept results alone
    (tmp_path / "kept" / "table.md").unlink()
    only = experiment(str(spec_file), "--report-only")
    assert only.returncode == 0, only.stdout[-3000:] + only.stderr[-3000:]
    assert (tmp_path / "kept" / "table.md").read_text() == table
    assert (tmp_path / "kept" / "table_maps.md").read_text() == maps
    assert doc.count("<!-- BEGIN experiment") == 1
    pictures = ("value_map_rvsddpg-guided-tiny-s0.png", "rrg_rvsddpg-guided-tiny-s0.png")
    clone_doc = (tmp_path / "RESULTS.md").read_text()
    assert all(p in doc and p in clone_doc for p in pictures)  # drawn before, still shown
    resumed = experiment(str(spec_file))  # a clone runs nothing the kept results hold
    assert resumed.returncode == 0 and "3 finished, 0 to run" in resumed.stdout

    plain = experiment(str(write_spec(tmp_path, paper_table="false")), "--report-only")
    assert plain.returncode == 0, plain.stdout[-3000:] + plain.stderr[-3000:]
    doc = (tmp_path / "RESULTS.md").read_text()
    assert "| rvsddpg (as_written) | tiny | 1 |" in doc and "0.939 ± 0.073" not in doc


def test_a_run_done_again_drops_its_old_diagnosis(tmp_path: Path) -> None:
    """The kept diagnosis (graph paths, failures) is of the kept evaluation: a run whose new
    evaluation differs (run again on a changed map, say) loses the old one; an unchanged run
    keeps it. Here the run has no checkpoints, so nothing new is drawn in its place."""
    import json

    from common.config_files import variant_config
    from rvsdrl.diagnose import DIAGNOSIS_FILES
    from rvsdrl.experiment import keep_results

    spec = load_spec(write_spec(tmp_path))
    run = grid(spec)[0]  # rvsddpg guided; the others never ran: not kept
    src, dst = spec.out / run.name, spec.results / run.name
    src.mkdir(parents=True)
    (src / "scenario.json").write_text(TINY_SCENARIO.replace('"tiny"', '"another-name"'))
    (src / "config.json").write_text(variant_config("rvsddpg", overrides=TINY).model_dump_json())
    (src / "eval.json").write_text(json.dumps({"run": 1}))
    dst.mkdir(parents=True)
    (dst / "eval.json").write_text(json.dumps({"run": 1}))
    for name in DIAGNOSIS_FILES:
        (dst / name).write_text("of run 1")
    keep_results(spec)  # the same evaluation: the diagnosis stays
    assert all((dst / name).read_text() == "of run 1" for name in DIAGNOSIS_FILES)
    (src / "eval.json").write_text(json.dumps({"run": 2}))
    keep_results(spec)
    assert not any((dst / name).exists() for name in DIAGNOSIS_FILES)
    assert json.loads((dst / "eval.json").read_text()) == {"run": 2, "scenario": "tiny"}
    # kept results are named by the grid's map (its file's stem), whatever the file says
    assert json.loads((dst / "scenario.json").read_text())["name"] == "tiny"


def test_a_bad_experiment_file_names_the_field(tmp_path: Path) -> None:
    spec_file = write_spec(tmp_path)
    spec_file.write_text(spec_file.read_text().replace('"ddpg-vs"', '"ddpg-xyz"'))
    with pytest.raises(ConfigError, match="ddpg-xyz"):
        load_spec(spec_file)


def test_named_settings_are_one_more_axis_with_their_own_rows(tmp_path: Path) -> None:
    spec_file = write_spec(tmp_path)
    spec_file.write_text(
        spec_file.read_text() + '\n[settings]\n"" = []\n'
        'no-graph-targets = ["guidance.graph_targets=false"]\n'
    )
    spec = load_spec(spec_file)
    runs = grid(spec)
    assert len(runs) == 6 and len({r.name for r in runs}) == 6
    ablated = next(r for r in runs if r.setting == "no-graph-targets" and r.variant == "rvsddpg")
    assert ablated.name == "rvsddpg-guided-no-graph-targets-tiny-s0"
    assert ablated.label == "rvsddpg (guided, no-graph-targets)"
    from rvsdrl.experiment import command

    assert command(spec, ablated)[-2:] == ["--set", "guidance.graph_targets=false"]


def test_a_grid_runs_seed_by_seed(tmp_path: Path) -> None:
    """A grid stopped half-way holds whole seeds of every cell, not every seed of a few cells."""
    spec = load_spec(write_spec(tmp_path))
    spec = spec.model_copy(update={"seeds": [0, 1]})
    assert [r.name for r in grid(spec)] == [
        "rvsddpg-guided-tiny-s0",
        "rvsddpg-as_written-tiny-s0",
        "ddpg-vs-guided-tiny-s0",
        "rvsddpg-guided-tiny-s1",
        "rvsddpg-as_written-tiny-s1",
        "ddpg-vs-guided-tiny-s1",
    ]


def test_wall_time_adds_up_the_segments_of_a_resumed_run() -> None:
    from rvsdrl.experiment_tables import wall_times

    log = [{"wall_s": w} for w in (1.0, 2.0, 5.0, 0.5, 3.0)]  # resumed after the third line
    assert wall_times(log) == [1.0, 2.0, 5.0, 5.5, 8.0]


def test_the_papers_ordering_is_checked_pair_by_pair() -> None:
    """Pairs the paper's completeness orders (rvsddpg 0.939 > ddpg-fs-0.6 0.912 > rvsddpg-fd
    0.268): held where ours order them the same way, tied, or reversed."""
    assert _paper_order({"rvsddpg": 1.0, "ddpg-fs-0.6": 0.5, "rvsddpg-fd": 0.5}) == (2, 1, 0)
    assert _paper_order({"ddpg-vs": 1.0, "rvsddpg": 0.0, "not-a-variant": 2.0}) == (0, 0, 1)
