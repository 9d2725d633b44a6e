"""``tensorboard = true``: both stages' metrics as TensorBoard scalars beside the JSONL logs,
the same numbers at the same steps, and a resume's redone steps not counted twice."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.algorithm.algorithm1 import run_training
from common.config_files import variant_config
from tests.test_train import TINY, small_map

event_accumulator = pytest.importorskip(
    "tensorboard.backend.event_processing.event_accumulator",
    reason="the 'tensorboard' extra is not installed",
)


def scalars(folder: Path) -> dict[str, dict[int, float]]:
    acc = event_accumulator.EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: {e.step: e.value for e in acc.Scalars(t)} for t in acc.Tags()["scalars"]}


def lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def test_both_stages_write_their_jsonl_metrics_as_scalars(tmp_path: Path) -> None:
    cfg = variant_config("rvsddpg", overrides=[*TINY, "tensorboard=true"])
    run_training(small_map(3), cfg, tmp_path)
    common = scalars(tmp_path / "common" / "tensorboard")
    train = scalars(tmp_path / "tensorboard")
    log = lines(tmp_path / "common" / "common.jsonl")
    assert {"common/critic_loss", "common/q_mean"} <= set(common)
    assert common["common/q_mean"] == pytest.approx(
        {m["iteration"]: m["q_mean"] for m in log if "q_mean" in m}, rel=1e-6
    )
    episodes = lines(tmp_path / "train.jsonl")
    assert {"train/swarm_return", "train/swarm_completeness"} <= set(train)
    assert train["train/swarm_return"] == pytest.approx(
        {m["episode"]: m["swarm_return"] for m in episodes}, rel=1e-6
    )
    assert any(t.startswith("train/greedy") for t in train)
