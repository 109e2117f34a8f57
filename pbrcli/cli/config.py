"""``pbrmap config``: print the effective configuration as TOML."""

from __future__ import annotations

from pathlib import Path

import click

from pbrcli.cli._common import build_config, config_options
from pbrcli.config import config_to_toml


@click.command("config")
@config_options
@click.option("--no-comments", is_flag=True, help="Print keys and values only.")
def command(config_path: Path | None, overrides: tuple[str, ...], no_comments: bool) -> None:
    """Print the effective configuration (defaults, file, overrides) as TOML."""
    cfg = build_config(config_path, overrides)
    click.echo(config_to_toml(cfg, comments=not no_comments), nl=False)
