"""EnvConfig: documented defaults, validation naming the field, files and command-line overrides."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.config import ConfigError, DiscountMode, EnvConfig, RewardMode, StepMode
from common.config_files import build_config


def test_defaults_reproduce_the_paper_step_range() -> None:
    cfg = EnvConfig()
    assert (cfg.step_min, cfg.step_max) == (0.01, 2.0)
    assert cfg.reward_mode is RewardMode.PATH and cfg.discount_mode is DiscountMode.STEP
    assert cfg.step_mode is StepMode.VARIABLE
    for name, field in EnvConfig.model_fields.items():
        assert field.description, f"{name} has no description"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["step_min=0"], r"step_min = '0': Input should be greater than 0"),
        (["gamma0=1"], r"gamma0 = '1': Input should be less than 1"),
        (["gamma0=0"], r"gamma0 = '0': Input should be greater than 0"),
        (["kappa=-1"], r"kappa = '-1'"),
        (["step_min=3"], r"step_max = 2.0 is below step_min = 3.0"),
        (["reward_mode=wavy"], r"reward_mode = 'wavy': Input should be 'path' or 'pointwise'"),
        (["max_steps=0"], r"max_steps = '0'"),
        (["no_such_key=1"], r"no_such_key = '1': Extra inputs are not permitted"),
        (["gamma0"], r"override 'gamma0' is not of the form key=value"),
    ],
)
def test_invalid_values_name_the_field_and_value(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        build_config(EnvConfig, overrides=overrides)


def test_file_then_overrides(tmp_path: Path) -> None:
    (tmp_path / "c.json").write_text(json.dumps({"gamma0": 0.95, "kappa": 0.2}))
    (tmp_path / "c.toml").write_text('gamma0 = 0.97\nreward_mode = "pointwise"\n')
    cfg = build_config(EnvConfig, tmp_path / "c.json", ["kappa=0.3", "d_ref=none"])
    assert (cfg.gamma0, cfg.kappa, cfg.d_ref) == (0.95, 0.3, None)
    cfg = build_config(EnvConfig, tmp_path / "c.toml")
    assert cfg.gamma0 == 0.97 and cfg.reward_mode is RewardMode.POINTWISE
    with pytest.raises(ConfigError, match=r"missing.json: no such config file"):
        build_config(EnvConfig, tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text(json.dumps({"gamma0": 2}))
    with pytest.raises(ConfigError, match=r"bad.json: invalid EnvConfig: gamma0 = 2"):
        build_config(EnvConfig, tmp_path / "bad.json")


def test_assignment_is_validated() -> None:
    cfg = EnvConfig()
    with pytest.raises(ValueError, match="greater than 0"):
        cfg.step_min = -1.0


def test_guidance_fields_keep_their_old_names(tmp_path: Path) -> None:
    """Fields that moved into ``guidance`` load under their old names from files, ``--set``
    pairs and recorded configs; a later layer wins whichever name it uses."""
    from common.config import OwnTargets, RunConfig
    from common.config_migrations import MOVED_TO_GUIDANCE

    old = tmp_path / "old.toml"
    old.write_text(
        "[common]\ngraph_bc = 0.5\ngraph_backup_every = 7\n"
        "[decentralized]\nown_targets = 'bootstrap'\ngraph_guidance = false\n"
    )
    cfg = build_config(RunConfig, old)
    g = cfg.guidance
    assert (g.behaviour_weight, g.backup_every, g.own_targets, g.swarm) == (
        0.5,
        7,
        OwnTargets.BOOTSTRAP,
        False,
    )
    assert (
        build_config(RunConfig, old, ["guidance.behaviour_weight=2"]).guidance.behaviour_weight == 2
    )
    assert (
        build_config(RunConfig, overrides=["common.graph_targets=false"]).guidance.graph_targets
        is False
    )
    recorded = RunConfig().model_dump(mode="json")
    recorded["common"]["graph_bc"] = recorded["guidance"].pop("behaviour_weight")
    assert RunConfig.model_validate(recorded) == RunConfig()
    assert len({new for new in MOVED_TO_GUIDANCE.values()}) == len(MOVED_TO_GUIDANCE)


def test_reading_as_written_sets_the_preset_fields_and_refuses_contradictions() -> None:
    from common.config import Reading, RunConfig
    from common.presets import READINGS
    from common.types import NO_TERMS

    cfg = build_config(RunConfig, overrides=["reading=as_written"])
    assert cfg.reading is Reading.AS_WRITTEN
    for section, fields in READINGS["as_written"].items():
        for name, value in fields.items():
            assert getattr(getattr(cfg, section), name) == value, (section, name)
    assert cfg.swarm_terms() == cfg.common_terms() == NO_TERMS
    guided = RunConfig()
    assert guided.reading is Reading.GUIDED and guided.guidance.graph_targets
    # a saved config (every field explicit) loads back unchanged
    assert RunConfig.model_validate(cfg.model_dump(mode="json")) == cfg
    # a setting that contradicts the reading is refused, naming the field and both values
    with pytest.raises(
        ConfigError, match=r"guidance\.graph_targets = False, this config sets True"
    ):
        build_config(RunConfig, overrides=["reading=as_written", "guidance.graph_targets=true"])
    with pytest.raises(ConfigError, match="reading"):
        build_config(RunConfig, overrides=["reading=literally"])


def test_guided_reading_floors_the_step_and_as_written_keeps_the_papers() -> None:
    """The guided reading's step floor (presets.READINGS) fills env.step_min and route_step
    for every variant; as_written keeps the paper's Δs_min; a run's own value wins."""
    from common.config import EnvConfig, RunConfig

    paper = EnvConfig()
    assert paper.step_min == 0.01
    for variant in ("rvsddpg", "ddpg-vs"):
        cfg = build_config(RunConfig, overrides=[f"variant={variant}"])
        assert (cfg.env.step_min, cfg.env.route_step) == (0.15, 0.15)
        assert cfg.guidance.length_bonus == cfg.guidance.swarm_length_bonus == 0.0
    written = build_config(RunConfig, overrides=["reading=as_written"])
    assert (written.env.step_min, written.env.route_step) == (paper.step_min, paper.route_step)
    own = build_config(RunConfig, overrides=["env.step_min=0.01"])
    assert (own.env.step_min, own.env.route_step) == (0.01, 0.15)
    assert RunConfig.model_validate(own.model_dump(mode="json")) == own


def test_as_written_with_named_additions_changes_only_those_fields() -> None:
    from common.config import Reading, RunConfig

    cfg = build_config(
        RunConfig,
        overrides=[
            "reading=as_written",
            'additions=["guidance.length_bonus"]',
            "guidance.length_bonus=0.5",
        ],
    )
    assert cfg.reading is Reading.AS_WRITTEN and cfg.guidance.length_bonus == 0.5
    assert not cfg.guidance.graph_targets and cfg.guidance.action_reg == 0.0
    assert RunConfig.model_validate(cfg.model_dump(mode="json")) == cfg
    # a field not named stays refused, an unknown name is named, and guided has no additions
    with pytest.raises(ConfigError, match=r"guidance\.action_reg = 0\.0"):
        build_config(
            RunConfig,
            overrides=[
                "reading=as_written",
                'additions=["guidance.length_bonus"]',
                "guidance.action_reg=0.1",
            ],
        )
    with pytest.raises(ConfigError, match=r"additions = \['env\.step_min'\]: not fields"):
        build_config(RunConfig, overrides=["reading=as_written", 'additions=["env.step_min"]'])
    with pytest.raises(ConfigError, match="needs reading = 'as_written'"):
        build_config(RunConfig, overrides=['additions=["guidance.length_bonus"]'])


def test_one_preset_table_sets_each_field_once_and_follows_the_variant() -> None:
    """Variants and readings set disjoint fields, every one a real field; a config validated
    from its variant's name alone has its preset's fields (file, pairs or Python alike)."""
    from common.config import RunConfig
    from common.config_files import variant_config
    from common.presets import READINGS, VARIANTS

    for table in (VARIANTS, READINGS):
        for name, sections in table.items():
            for section, fields in sections.items():
                model = type(getattr(RunConfig(), section))
                assert set(fields) <= set(model.model_fields), (name, section)
    set_by_variants = {(s, f) for p in VARIANTS.values() for s, fs in p.items() for f in fs}
    set_by_readings = {(s, f) for p in READINGS.values() for s, fs in p.items() for f in fs}
    assert not set_by_variants & set_by_readings
    vs = RunConfig.model_validate({"variant": "ddpg-fs-0.6"})
    assert (vs.env.step_mode.value, vs.env.fixed_step, vs.common.kind.value) == (
        "fixed",
        0.6,
        "online",
    )
    assert vs == variant_config("ddpg-fs-0.6")
    assert variant_config("ddpg-fs-0.6", overrides=["env.fixed_step=2"]).env.fixed_step == 2
    with pytest.raises(ValueError, match="variant"):
        RunConfig.model_validate({"variant": "ddpg-xyz"})


def test_no_setting_is_in_two_sections() -> None:
    """A name in two sections is a duplicated setting, except the two each stage has of its
    own (how long it warms up, how often it checkpoints)."""
    from common.config import RunConfig

    per_stage = {"warmup_transitions", "checkpoint_every"}
    seen: dict[str, str] = {}
    for section, field in RunConfig.model_fields.items():
        model = field.annotation
        if isinstance(model, type) and hasattr(model, "model_fields"):
            for name in set(model.model_fields) - per_stage:
                assert name not in seen, f"{section}.{name} and {seen[name]}.{name}"
                seen[name] = section


def test_a_run_saved_before_the_positional_encoding_loads_as_it_ran() -> None:
    """agent.fourier_octaves came later with a default of 5: a saved config.json without it ran
    with the raw position (0), and a config given today keeps the default."""
    from common.config import RunConfig
    from common.config_migrations import saved_run_config

    old = RunConfig().model_dump(mode="json")
    del old["agent"]["fourier_octaves"]
    assert RunConfig.model_validate(saved_run_config(old)).agent.fourier_octaves == 0
    assert RunConfig.model_validate(old).agent.fourier_octaves == 5
    now = RunConfig().model_dump(mode="json") | {"seed": 3}
    assert RunConfig.model_validate(saved_run_config(now)).agent.fourier_octaves == 5
