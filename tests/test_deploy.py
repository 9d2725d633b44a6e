"""deploy/: the files it documents are what the project uses (the router and the security
modes: tests/test_security.py)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_small_run_config_is_the_launch_preset() -> None:
    from common.config import RunConfig
    from common.config_files import build_config
    from rvsdrl.launch import PRESETS

    from_file = build_config(RunConfig, ROOT / "deploy" / "run-small.toml")
    assert from_file == build_config(RunConfig, overrides=PRESETS["small"])
