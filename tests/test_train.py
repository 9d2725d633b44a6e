"""The single-process pipeline: variants reach their code, evaluation files, kill and resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from common.algorithm.algorithm1 import decentralized_episode, run_training
from common.checkpoint import CheckpointMismatch
from common.config import ConfigError
from common.config_files import variant_config
from common.learning.replay import MixedReplay
from common.presets import VARIANTS
from common.run_folder import evaluate_run
from common.sim.eval_file import read_eval_file
from common.sim.scenario import Scenario

TINY = [
    "common.iterations=300",
    "common.warmup_transitions=200",
    "common.checkpoint_every=100",
    "agent.hidden=[16, 16]",
    "agent.batch_size=32",
    "decentralized.episodes=6",
    "decentralized.updates_per_episode=3",
    "decentralized.warmup_transitions=32",
    "env.max_steps=15",
    "env.route_step=null",
]


def small_map(n: int = 3) -> Scenario:
    return Scenario(
        name="small",
        dim=2,
        bounds=[(0, 6), (0, 6)],
        obstacles=[{"center": [3, 3], "radius": 0.8}],
        goal={"center": [5.2, 5.2], "radius": 0.5},
        starts=[[0.5 + 0.4 * i, 0.8] for i in range(n)],
    )


@pytest.mark.parametrize(
    ("variant", "extra"),
    [(v, []) for v in sorted(VARIANTS)] + [("rvsddpg", ["decentralized.own_fraction=none"])],
)
def test_each_variant_runs_and_its_flags_reach_the_code(
    variant: str, extra: list[str], tmp_path: Path
) -> None:
    cfg = variant_config(variant, overrides=[*TINY, *extra])
    stage, ev = run_training(small_map(), cfg, tmp_path)
    assert ev is not None
    assert ev.variant == variant
    assert len(ev.uavs) == 3
    rep = stage.replay
    split = cfg.decentralized.own_fraction is not None and cfg.common.enabled
    assert isinstance(rep, MixedReplay) == split
    if split:  # decentralized.own_fraction: own rows in a store of their own
        own, n_common, rows, prioritized = (
            rep.own.store.view(),
            rep.common.n_common,
            slice(None),
            rep.common.prioritized,
        )
    else:
        own, n_common, prioritized = rep.store.view(), rep.n_common, rep.prioritized
        rows = slice(n_common, None)
    discounts = own.discount[rows]
    terminal = own.terminal[rows]
    if cfg.env.discount_mode.value == "fixed":
        assert np.all(discounts == np.float32(cfg.env.gamma_fixed))
    else:
        assert len(np.unique(discounts)) > 1  # γ_k = γ0^(L/κ) varies with the step length
    if cfg.env.step_mode.value == "fixed":
        moved = ~terminal
        step = np.linalg.norm(
            (own.next_obs[rows] - own.obs[rows])[moved] * 3.0, axis=1
        )  # [-1,1] → 6 units
        np.testing.assert_allclose(step, cfg.env.fixed_step, rtol=1e-4)
    assert (n_common > 0) == cfg.common.enabled
    assert prioritized == cfg.replay.prioritized


def test_a_uav_whose_kept_policy_reached_the_goal_replays_no_own_transition(
    tmp_path: Path,
) -> None:
    """decentralized.own_until_goal: from the episode after its kept policy reached the goal a
    UAV's batches are common rows only; the others still replay (and re-prioritize) their own."""
    cfg = variant_config("rvsddpg", overrides=[*TINY, "decentralized.own_until_goal=true"])
    stage, _ = run_training(small_map(), cfg, tmp_path)
    rep = stage.replay
    stage.best_completeness[:] = [1.0, 0.0, 0.0]
    stage.stopped_at[:] = -1  # all three learning
    n = rep.own.size.copy()
    own, common = rep.own.prio.copy(), rep.common.prio.copy()
    decentralized_episode(stage)
    assert rep.common_only.tolist() == [True, False, False]
    assert np.array_equal(rep.own.prio[0, : n[0]], own[0, : n[0]])
    assert not np.array_equal(rep.common.prio[0], common[0])
    for k in (1, 2):
        assert not np.array_equal(rep.own.prio[k, : n[k]], own[k, : n[k]])


def test_unknown_variant_is_refused() -> None:
    with pytest.raises(ConfigError, match="variant = 'ddpg-xyz': use one of rvsddpg"):
        variant_config("ddpg-xyz")


def test_killed_and_resumed_run_ends_with_the_same_evaluation(tmp_path: Path) -> None:
    cfg = variant_config("rvsddpg", overrides=TINY)
    sc = small_map()
    _, ev_straight = run_training(sc, cfg, tmp_path / "a", checkpoint_every=2)
    _, partial = run_training(sc, cfg, tmp_path / "b", checkpoint_every=2, stop_after=4)
    assert partial is None
    _, ev_resumed = run_training(sc, cfg, tmp_path / "b", checkpoint_every=2)
    assert ev_resumed.model_dump() == ev_straight.model_dump()
    episodes = [
        json.loads(x)["episode"] for x in (tmp_path / "b" / "train.jsonl").read_text().splitlines()
    ]
    assert episodes == [1, 2, 3, 4, 5, 6]
    # the file on disk validates against FORMATS.md and the evaluate command reproduces it
    on_disk = read_eval_file(tmp_path / "b" / "eval.json")
    assert on_disk.model_dump() == ev_resumed.model_dump()
    again = evaluate_run(tmp_path / "b", sc)
    assert again.model_dump() == ev_resumed.model_dump()
    with pytest.raises(ValueError, match="2 starts, the swarm has 3 UAVs"):
        evaluate_run(tmp_path / "b", small_map(2))


def test_resume_with_another_config_is_refused_but_more_episodes_continue(tmp_path: Path) -> None:
    sc = small_map()
    run_training(
        sc, variant_config("rvsddpg", overrides=TINY), tmp_path, checkpoint_every=2, stop_after=4
    )
    other = variant_config("rvsddpg", overrides=[*TINY, "decentralized.own_fraction=0.5"])
    with pytest.raises(CheckpointMismatch, match=r"decentralized.own_fraction: 0.1 → 0.5"):
        run_training(sc, other, tmp_path)
    longer = variant_config("rvsddpg", overrides=[*TINY, "decentralized.episodes=8"])
    stage, ev = run_training(sc, longer, tmp_path)
    assert ev is not None and stage.episodes == 8
    episodes = [
        json.loads(x)["episode"] for x in (tmp_path / "train.jsonl").read_text().splitlines()
    ]
    assert episodes == list(range(1, 9))


def folder_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_a_refused_resume_leaves_a_finished_run_byte_identical(tmp_path: Path) -> None:
    """Run again on a finished run folder with another config, ``rvsdrl train`` is refused
    (the common stage's or the decentralized stage's checkpoint) and writes nothing: the run's
    config.json and scenario.json stay those it ran with, and it still evaluates."""
    sc = small_map()
    run_training(sc, variant_config("rvsddpg", overrides=TINY), tmp_path)
    before = folder_bytes(tmp_path)
    for change in ("common.iterations=400", "decentralized.own_fraction=0.5"):
        other = variant_config("rvsddpg", overrides=[*TINY, change])
        with pytest.raises(CheckpointMismatch):
            run_training(sc, other, tmp_path, fresh=False)
        assert folder_bytes(tmp_path) == before, change
    assert evaluate_run(tmp_path, sc).summary.completeness >= 0


def test_timeout_terminal_option_marks_truncated_steps_terminal() -> None:
    from common.algorithm.decentralized import DecentralizedStage
    from common.learning.agent import EnsembleDDPG

    open_map = Scenario(
        dim=2,
        bounds=[(0, 20), (0, 20)],
        goal={"center": [19, 19], "radius": 0.5},
        starts=[[10, 10], [9, 9], [11, 8]],
    )
    for flag in (False, True):
        cfg = variant_config(
            "ddpg-fs-0.6",
            overrides=[
                *TINY,
                f"env.timeout_terminal={flag}",
                "env.max_steps=2",
                "env.route_step=null",
                "decentralized.updates_per_episode=0",
            ],
        )
        agent = EnsembleDDPG(3, 2, 3, cfg.agent)
        stage = DecentralizedStage(open_map, cfg, agent, open_map.start_points[:, None, :])
        decentralized_episode(stage)  # every UAV makes two free 0.6 steps, the second one truncates
        t = stage.replay.store.view()
        assert len(t.terminal) == 6
        assert int(t.terminal.sum()) == (3 if flag else 0)


def test_report_draws_every_run_and_tables_seeds_per_variant_and_map(tmp_path: Path) -> None:
    from PIL import Image

    from rvsdrl.report import make_report

    sc = small_map()
    runs = []
    for seed in (0, 1):
        run = tmp_path / f"rvsddpg-s{seed}"
        run_training(sc, variant_config("rvsddpg", overrides=[*TINY, f"seed={seed}"]), run)
        runs.append(run)
    run = tmp_path / "ddpg-vs-s0"
    run_training(sc, variant_config("ddpg-vs", overrides=[*TINY, "reading=as_written"]), run)
    runs.append(run)
    files = make_report(runs, tmp_path / "report", rrt_budget=0.05)
    names = sorted(f.name for f in files)
    assert names == sorted(
        [
            "learning_curves.png",
            "value_map_rvsddpg-s0.png",
            "value_map_rvsddpg-s1.png",
            "value_map_ddpg-vs-s0.png",
            "rrg_rvsddpg-s0.png",
            "rrg_rvsddpg-s1.png",
            "table.md",
        ]
    )
    for f in files:
        if f.suffix == ".png":
            with Image.open(f) as im:
                assert im.size[0] > 300 and im.size[1] > 300
    rows = [
        r for r in (tmp_path / "report" / "table.md").read_text().splitlines() if "| small |" in r
    ]
    # every row says its reading, as config.json and eval.json do
    assert [r.split("|")[1].strip() for r in rows] == ["ddpg-vs (as_written)", "rvsddpg (guided)"]
    assert read_eval_file(runs[2] / "eval.json").reading == "as_written"
    assert json.loads((runs[0] / "config.json").read_text())["reading"] == "guided"
    assert [r.split("|")[3].strip() for r in rows] == ["1", "2"]  # seeds per variant and map
    comps = [read_eval_file(r / "eval.json").summary.completeness for r in runs[:2]]
    assert rows[1].split("|")[5].strip() == f"{np.mean(comps):.3f} ± {np.std(comps):.3f}"
    ddpg_vs = read_eval_file(runs[2] / "eval.json").summary.completeness
    assert rows[0].split("|")[5].strip() == f"{ddpg_vs:.3f}"  # one run: no ± 0
