"""``rvsdrl config show``: every field of a run config, its value and what it does."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.table import Table

from common.cli.options import ConfigOpt, SetOpt, VariantOpt, console, get_variant_config

config_app = typer.Typer(help="Show run configs.", no_args_is_help=True)


def config_rows(cfg) -> list[tuple[str, str, str]]:
    """(dotted field, value as JSON, description) of every field of a ``RunConfig``."""
    data = cfg.model_dump(mode="json")
    rows = []
    for name, field in type(cfg).model_fields.items():
        model = field.annotation
        if isinstance(model, type) and hasattr(model, "model_fields"):
            for sub, f in model.model_fields.items():
                rows.append((f"{name}.{sub}", json.dumps(data[name][sub]), f.description or ""))
        else:
            rows.append((name, json.dumps(data[name]), field.description or ""))
    return rows


@config_app.command("show")
def config_show(
    variant: VariantOpt = "rvsddpg",
    reading: Annotated[
        str, typer.Option(help="Reading of Algorithm 1: guided or as_written.")
    ] = "guided",
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="The config as JSON instead.")] = False,
) -> None:
    """Every field of the run config a variant and reading give (after --config and --set):
    its value and its description."""
    cfg = get_variant_config(variant, config, [f"reading={reading}", *(set_ or [])])
    if as_json:
        console.print_json(cfg.model_dump_json())
        return
    table = Table(title=f"{variant} ({reading})")
    for col in ("field", "value", "description"):
        table.add_column(col, overflow="fold")
    for row in config_rows(cfg):
        table.add_row(*row)
    console.print(table)
