"""Run configs from files and ``--set section.key=value`` pairs: layered (base, file, pairs),
each layer migrated (``config_migrations.migrate_config``), validated once, errors naming field
and value."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from common.config import ConfigError, RunConfig
from common.config_migrations import migrate_config
from common.presets import VARIANTS

M = TypeVar("M", bound=BaseModel)


def format_error(model: type[BaseModel], err: ValidationError, source: str) -> str:
    """One line naming each invalid field and its value: ``source: invalid Model: a.b = 3: …``."""
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "missing":
            parts.append(f"{loc}: missing (required)")
        else:
            parts.append(f"{loc} = {e.get('input')!r}: {msg}" if loc else msg)
    return f"{source}: invalid {model.__name__}: " + "; ".join(parts)


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """Turn ``["a=1", "b.c=x"]`` into a nested dict; scalar values stay text for pydantic to coerce."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {pair!r} is not of the form key=value")
        node = out
        *parents, leaf = key.strip().split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {pair!r} conflicts with another override of {p}")
        node[leaf] = _override_value(value.strip(), pair)
    return out


def _override_value(value: str, pair: str) -> Any:
    """``none``/``null`` → None, JSON lists and objects decoded; other text left to pydantic."""
    if value.lower() in ("none", "null"):
        return None
    if value and value[0] in "[{":
        try:
            return json.loads(value)
        except json.JSONDecodeError as err:
            raise ConfigError(f"override {pair!r}: the value is not valid JSON: {err}") from None
    return value


def _deep_update(base: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for k, v in new.items():
        merged[k] = (
            _deep_update(merged[k], v)
            if isinstance(v, dict) and isinstance(merged.get(k), dict)
            else v
        )
    return merged


def read_mapping(
    path: str | Path, error: type[ValueError] = ConfigError, what: str = "file"
) -> dict[str, Any]:
    """A JSON or TOML file (by its suffix) whose top level is an object, as a dict; ``error``
    names the file and what is wrong."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: no such {what}")
    text = p.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise error(f"{p}: not valid {p.suffix.lstrip('.') or 'JSON'}: {err}") from None
    if not isinstance(data, dict):
        raise error(f"{p}: the top level must be an object, got {type(data).__name__}")
    return data


def read_config_file(path: str | Path) -> dict[str, Any]:
    """Read a JSON or TOML run config into a dict."""
    return read_mapping(path, ConfigError, "config file")


def build_config(
    model: type[M],
    path: str | Path | None = None,
    overrides: list[str] | None = None,
    base: dict[str, Any] | None = None,
) -> M:
    """Build ``model`` from ``base``, then a file, then ``key=value`` overrides (last wins)."""
    data: dict[str, Any] = migrate_config(dict(base or {}))
    source = "config"
    if path is not None:
        data = _deep_update(data, migrate_config(read_config_file(path)))
        source = str(path)
    if overrides:
        data = _deep_update(data, migrate_config(parse_overrides(overrides)))
        source = f"{source} + overrides"
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_error(model, err, source)) from None


def variant_config(
    variant: str, path: str | Path | None = None, overrides: list[str] | None = None
) -> RunConfig:
    """RunConfig of ``variant``: its preset (``common.presets``), then the config file, then
    ``key=value`` overrides."""
    if variant not in VARIANTS:
        raise ConfigError(f"variant = {variant!r}: use one of {', '.join(VARIANTS)}")
    return build_config(RunConfig, path, overrides, base={"variant": variant})
