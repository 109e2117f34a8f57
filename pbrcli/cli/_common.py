"""Options and helpers shared by the commands."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from pbrcli.config import Config, load_config

F = TypeVar("F", bound=Callable[..., Any])


def config_options(func: F) -> F:
    """Add ``--config FILE`` and repeatable ``--set section.key=value`` to a command."""
    func = click.option(
        "--set", "overrides", multiple=True, metavar="KEY=VALUE",
        help="Override one configuration value, e.g. --set points.m=1000 (repeatable).")(func)
    func = click.option(
        "--config", "config_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
        help="TOML configuration file (see `pbrmap config`).")(func)
    return func


def build_config(config_path: Path | None, overrides: tuple[str, ...]) -> Config:
    """The effective configuration of a command."""
    return load_config(config_path, overrides)


def quiet_option(func: F) -> F:
    """Add ``--quiet`` (no progress bars)."""
    return click.option("--quiet", "-q", is_flag=True, help="No progress bars.")(func)
