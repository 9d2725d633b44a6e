"""``rvsdrl launch``'s budget: preset < config file < ``--set`` (and ``--seed``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.config import ConfigError, RunConfig
from common.config_files import variant_config
from rvsdrl.launch import PRESETS, launch_overrides


def effective(
    preset: str, config: Path | None, sets: list[str] | None = None, seed: int | None = None
) -> RunConfig:
    """The config the launched server builds: its file, then the launch's ``--set`` fields."""
    return variant_config("rvsddpg", config, launch_overrides(preset, config, sets, seed))


def test_the_config_files_budget_wins_over_the_preset(tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text("[common]\niterations = 123\n")
    cfg = effective("small", toml)
    assert cfg.common.iterations == 123
    # the preset still applies where the file is silent
    assert cfg.common.checkpoint_every == 2000
    assert cfg.decentralized.episodes == 30
    assert cfg.decentralized.updates_per_episode == 20
    assert "common.iterations=8000" not in launch_overrides("small", toml, None, None)


def test_set_wins_over_the_file_and_the_preset(tmp_path: Path) -> None:
    js = tmp_path / "run.json"
    js.write_text('{"common": {"iterations": 123}, "decentralized": {"episodes": 7}}')
    cfg = effective("small", js, ["common.iterations=456", "decentralized.checkpoint_every=3"], 5)
    assert cfg.common.iterations == 456  # --set over the file
    assert cfg.decentralized.episodes == 7  # the file over the preset
    assert cfg.decentralized.checkpoint_every == 3  # --set over the preset
    assert cfg.common.checkpoint_every == 2000  # the preset where nothing else speaks
    assert cfg.seed == 5


def test_without_a_file_the_preset_applies_and_set_wins() -> None:
    cfg = effective("small", None, ["decentralized.episodes=4"])
    assert cfg.common.iterations == 8000
    assert cfg.decentralized.episodes == 4
    assert effective("default", None) == variant_config("rvsddpg")
    assert PRESETS["default"] == []


def test_a_file_setting_a_whole_section_keeps_its_fields(tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text("seed = 2\n[decentralized]\nepisodes = 11\n")
    kept = launch_overrides("small", toml, None, None)
    assert "decentralized.episodes=30" not in kept
    assert "common.iterations=8000" in kept
    assert effective("small", toml).seed == 2
    assert effective("small", toml, seed=9).seed == 9  # --seed over the file


def test_unknown_retired_presets_and_bad_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not the paper's budget"):
        launch_overrides("paper", None, None, None)
    with pytest.raises(ConfigError, match="use one of demo, small, default, paper-episodes"):
        launch_overrides("huge", None, None, None)
    with pytest.raises(ConfigError, match="no such config file"):
        launch_overrides("small", tmp_path / "missing.toml", None, None)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid"):
        launch_overrides("small", bad, None, None)
