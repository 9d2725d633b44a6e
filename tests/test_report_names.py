"""``rvsdrl report``: every run's pictures get names of their own."""

from __future__ import annotations

import re
from pathlib import Path

from common.algorithm.algorithm1 import run_training
from common.config_files import variant_config
from common.sim.scenario import Scenario
from rvsdrl.report import make_report, run_labels

TINY = [  # a swarm trained just enough to have a checkpoint, an RRG and an eval.json
    "common.iterations=60",
    "common.warmup_transitions=40",
    "common.checkpoint_every=30",
    "common.updates_per_iteration=1",
    "agent.hidden=[16, 16]",
    "agent.batch_size=16",
    "decentralized.episodes=2",
    "decentralized.updates_per_episode=1",
    "decentralized.warmup_transitions=8",
    "env.max_steps=8",
    "env.route_step=null",
]


def test_runs_sharing_a_folder_name_get_distinct_labels(tmp_path: Path) -> None:
    assert run_labels([Path("x/a/s0"), Path("x/b/s0")]) == ["a-s0", "b-s0"]
    assert run_labels([tmp_path / "x/a/s0", tmp_path / "x/b/s0"]) == ["a-s0", "b-s0"]
    # only as long a suffix as needed, the same length for every run
    assert run_labels([Path("p/a/s0"), Path("p/b/s0"), Path("p/c/s1")]) == ["a-s0", "b-s0", "c-s1"]
    # folder names that already differ stay as they are (tests/test_train.py's report names)
    assert run_labels([Path("r/rvsddpg-s0"), Path("r/ddpg-vs-s0")]) == ["rvsddpg-s0", "ddpg-vs-s0"]


def test_a_single_run_keeps_its_folder_name(tmp_path: Path) -> None:
    assert run_labels([Path("runs/launch/server")]) == ["server"]
    assert run_labels([tmp_path / "server"]) == ["server"]
    assert run_labels([Path("s0/")]) == ["s0"]


def test_labels_are_filesystem_safe_and_repeats_get_an_index() -> None:
    assert run_labels([Path("x/my run/s0"), Path("x/o:b/s0")]) == ["my_run-s0", "o_b-s0"]
    assert run_labels([Path("a/s0"), Path("a/s0"), Path("./a/s0/")]) == ["s0", "s0-2", "s0-3"]
    twice = [Path("x/a/s0"), Path("x/a/s0"), Path("x/b/s0")]
    assert run_labels(twice) == ["a-s0", "a-s0-2", "b-s0"]
    assert run_labels([Path("s0"), Path("s0-2"), Path("s0")]) == ["s0", "s0-2", "s0-3"]
    odd = [Path("x/é ü/s0"), Path("x/a*b?/s0"), Path("x/<>|/s0"), Path("x/a/s0")]
    labels = run_labels(odd)
    assert len(set(labels)) == len(odd)
    assert all(re.fullmatch(r"[A-Za-z0-9._-]+", lab) for lab in labels)


def test_report_of_two_runs_named_alike_writes_two_value_maps(tmp_path: Path) -> None:
    sc = Scenario(
        name="tiny",
        dim=2,
        bounds=[(0, 4), (0, 4)],
        obstacles=[{"center": [2, 2], "radius": 0.5}],
        goal={"center": [3.5, 3.5], "radius": 0.4},
        starts=[[0.5, 0.5], [0.5, 1.0]],
    )
    runs = [tmp_path / "a" / "s0", tmp_path / "b" / "s0"]
    for seed, run in enumerate(runs):
        run_training(sc, variant_config("rvsddpg", overrides=[*TINY, f"seed={seed}"]), run)
    files = make_report(runs, tmp_path / "report", rrt_budget=0.02)
    names = sorted(f.name for f in files)
    assert names == sorted(
        [
            "learning_curves.png",
            "value_map_a-s0.png",
            "value_map_b-s0.png",
            "rrg_a-s0.png",
            "rrg_b-s0.png",
            "table.md",
        ]
    )
    assert all(f.is_file() for f in files)
    a, b = (tmp_path / "report" / f"value_map_{x}-s0.png" for x in "ab")
    assert a.read_bytes() != b.read_bytes()  # two seeds, two pictures: neither overwrote the other
