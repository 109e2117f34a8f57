"""``pbrmap reconstruct RUN``: dense and compact point clouds of every converged or mapped PBR."""

from __future__ import annotations

import os
from pathlib import Path

import click

from pbrcli.cli._common import config_options, quiet_option
from pbrcli.config import load_config
from pbrcli.errors import UsageError


@click.command("reconstruct")
@click.argument("run", type=click.Path(path_type=Path))
@click.option("--method", type=click.Choice(["rgbd", "sfm"]), default=None,
              help="rgbd: TSDF fusion of colour + depth (default); sfm: pycolmap from colour only.")
@click.option("--jobs", "-j", "n_jobs", type=int, default=None,
              help="Targets reconstructed in parallel (default: the number of cores).")
@click.option("--force", is_flag=True, help="Reconstruct targets that already have a complete reconstruction.")
@click.option("--target", "targets", type=int, multiple=True, help="Only this target id (repeatable).")
@config_options
@quiet_option
def command(run: Path, method: str | None, n_jobs: int | None, force: bool, targets: tuple[int, ...],
            config_path: Path | None, overrides: tuple[str, ...], quiet: bool) -> None:
    """Reconstruct each converged or mapped target of RUN from the log it names.

    Writes RUN/reconstructions/<id>/ (dense.ply, compact.ply, compact.laz,
    cloud.rrd, reconstruction.json), replaces the target's points by the
    compact cloud and marks it mapped. The configuration is the RUN's own
    (config.toml) unless --config is given; --set overrides either. Exit
    status 1 unless every target was reconstructed (or already was).
    """
    from pbrcli.reconstruction.run import reconstruct_run

    if n_jobs is not None and n_jobs < 1:
        raise UsageError("--jobs must be at least 1")
    base = config_path if config_path is not None else (run / "config.toml" if (run / "config.toml").is_file() else None)
    cfg = load_config(base, overrides)
    outcomes = reconstruct_run(run, cfg, method=method, n_jobs=n_jobs or os.cpu_count() or 1, force=force,
                               ids=list(targets) or None, progress=not quiet)
    if not outcomes:
        click.echo("no converged or mapped target with a b-cylinder: nothing to reconstruct")
        return
    failed = 0
    for o in outcomes:
        if o.status == "ok":
            click.echo(f"target {o.target_id}: ok, {o.frames_used} frames, {o.n_dense} dense / "
                       f"{o.n_compact} compact points, {o.seconds:.1f} s")
        elif o.status == "skipped":
            click.echo(f"target {o.target_id}: skipped, {o.reason}")
        else:
            failed += 1
            click.echo(f"target {o.target_id}: NOT reconstructed: {o.reason}")
    done = len(outcomes) - failed
    click.echo(f"{done} of {len(outcomes)} targets reconstructed in {run / 'reconstructions'}")
    if failed:
        raise SystemExit(1)
