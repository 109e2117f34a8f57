"""``pbrmap report RUN``: the HTML report, CSV and GeoJSON of a RUN folder."""

from __future__ import annotations

from pathlib import Path

import click

from pbrcli.cli._common import config_options, progress_bar, quiet_option
from pbrcli.config import load_config


@click.command("report")
@click.argument("run", type=click.Path(path_type=Path))
@config_options
@click.option("--surface", type=click.Choice(["poisson", "convex_hull"]), default=None,
              help="Watertight surface of each rock (default: the configuration's analysis.surface, poisson).")
@quiet_option
def command(run: Path, config_path: Path | None, overrides: tuple[str, ...], surface: str | None, quiet: bool) -> None:
    """Analyse every PBR of RUN and write RUN/report/ (index.html, pbrs.csv, pbrs.geojson).

    The configuration is the RUN's own config.toml unless --config is given;
    --set overrides either (e.g. --set analysis.contact_tolerance=0.05).
    """
    from pbrcli.pipeline.run_folder import load_run
    from pbrcli.report.build import build_report

    folder = load_run(run)  # refuses a missing, damaged or other-version RUN before any work
    base = config_path if config_path is not None else folder.path / "config.toml"
    cfg = load_config(base if base.is_file() else None, overrides)

    with progress_bar("report", quiet, unit="PBR", tty_only=True) as progress:
        summary = build_report(run, cfg, surface=surface, progress=progress)
    states = ", ".join(f"{n} {s}" for s, n in sorted(summary.statuses.items())) or "none"
    click.echo(f"{summary.n_targets} targets, {summary.n_pbrs} PBRs ({states}); "
               f"contact tolerance {cfg.analysis.contact_tolerance} m"
               f"{'' if summary.georeferenced else '; not georeferenced (no GPS origin)'}")
    click.echo(f"report: {summary.index}")
