"""Options and helpers shared by the commands."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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


@contextmanager
def progress_bar(desc: str, quiet: bool, unit: str = "", bar_format: str | None = None,
                 tty_only: bool = False) -> Iterator[Callable[[float, float], None]]:
    """A ``progress(done, total)`` callback drawn as one tqdm bar on standard error.

    The bar appears with the first report, so that an error found before any
    work prints its one line alone, and is closed on leaving the block, also
    on an error. ``quiet`` draws nothing; ``tty_only`` draws only on a terminal.
    """
    bars: list[Any] = []

    def progress(done: float, total: float) -> None:
        if quiet:
            return
        if not bars:
            from tqdm import tqdm

            bars.append(tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, leave=False,
                             disable=None if tty_only else False, bar_format=bar_format))
        bar = bars[0]
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        yield progress
    finally:
        for bar in bars:
            bar.close()
