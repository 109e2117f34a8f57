"""``pbrmap plan``: estimation / mapping paths for a target, or a lawn-mower survey for a region.

``pbrmap plan TARGET.json`` plans for a target (``plan target`` spelled out);
``pbrmap plan survey REGION`` plans a survey. Both write plan.json and
plan.csv, and with a GPS origin a QGroundControl plan.plan and plan.geojson.
"""

from __future__ import annotations

import math
from pathlib import Path

import click
import numpy as np

from pbrcli.cli._common import build_config, config_options
from pbrcli.errors import UsageError
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.geo import GeoOrigin


class _DefaultTarget(click.Group):
    """A group whose first argument, when not a subcommand, is a target file for ``plan target``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        """Insert ``target`` in front of arguments that do not start with a subcommand."""
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = ["target", *args]
        return super().parse_args(ctx, args)


def _triple(text: str | None, what: str) -> np.ndarray | None:
    if text is None:
        return None
    try:
        v = np.array([float(p) for p in text.split(",")])
    except ValueError:
        raise UsageError(f"{what} '{text}' must be X,Y,Z numbers") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise UsageError(f"{what} '{text}' must be three finite numbers X,Y,Z")
    return v


def _summary(plan: object, paths: list[Path]) -> None:
    from pbrcli.planning.plans import Plan

    assert isinstance(plan, Plan)
    tr = plan.trajectory
    click.echo(f"{plan.kind} plan: {len(plan.keypoints)} key points, {tr.duration:.1f} s, "
               f"peak speed {tr.max_speed:.2f}/{tr.v_max:g} m/s, peak acceleration "
               f"{tr.max_acceleration:.2f}/{tr.a_max:g} m/s^2")
    if plan.coverage is not None:
        click.echo(f"coverage: side {plan.coverage.side:.1%}, lowest {plan.coverage.base_height:g} m "
                   f"{plan.coverage.base:.1%} ({plan.n_circles} circles)")
    if plan.spacing is not None:
        click.echo(f"line spacing {plan.spacing:.2f} m")
    for p in paths:
        click.echo(f"wrote {p}")
    if not any(p.suffix == ".plan" for p in paths):
        click.echo("no GPS origin known: no .plan / .geojson (pass --origin LAT,LON,ALT)")


@click.group("plan", cls=_DefaultTarget, context_settings={"help_option_names": ["-h", "--help"]})
def command() -> None:
    """Plan paths: `pbrmap plan TARGET.json` or `pbrmap plan survey REGION`.

    TARGET.json is a RUN's targets.json (with --id N), a file with a
    b_cylinder, or a file with points. REGION is a GeoJSON polygon (WGS84) or
    {"polygon": [[x, y], ...]} in local metres.
    """


@command.command("target")
@click.argument("target", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--id", "target_id", type=int, default=None, help="Target id in a RUN's targets.json.")
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder [default: plans/<id or name>/<kind> beside TARGET].")
@click.option("--kind", type=click.Choice(["auto", "estimation", "mapping"]), default="auto", show_default=True,
              help="auto: mapping when a b-cylinder is known or can be fitted, else estimation.")
@click.option("--origin", default=None, metavar="LAT,LON,ALT", help="GPS origin of the local frame (home).")
@click.option("--start", default=None, metavar="X,Y,Z",
              help="UAV position when the plan starts [default: on the estimation circle, east of the target].")
@click.option("--ground-z", type=float, default=None, metavar="Z",
              help="Highest ground (m, local frame) under the mapping circles, for the base circle "
                   "[default: the target file's ground_z; without one the plan has no base circle].")
@config_options
def target_command(target: Path, target_id: int | None, output: Path | None, kind: str, origin: str | None,
                   start: str | None, ground_z: float | None, config_path: Path | None,
                   overrides: tuple[str, ...]) -> None:
    """Estimation circle or mapping circles for one target, with the minimum-snap trajectory."""
    from pbrcli.planning.estimation import estimation_radius
    from pbrcli.planning.export import write_plan
    from pbrcli.planning.inputs import load_target, load_target_points
    from pbrcli.planning.plans import plan_estimation, plan_mapping

    cfg = build_config(config_path, overrides)
    geo = GeoOrigin.parse(origin) if origin is not None else None
    start_xyz = _triple(start, "--start")
    tg = load_target(target, target_id)
    geo = geo or tg.origin
    cyl = tg.b_cylinder
    if kind == "auto":
        kind = "mapping" if cyl is not None else "estimation"
    if kind == "mapping" and cyl is None:
        cyl = load_target_points(tg, target)
    centre = tg.centre
    if start_xyz is None:
        z = cfg.motion.search_altitude
        if not z > centre[2]:
            raise UsageError(f"the target (z = {centre[2]:.2f} m) is not below the search altitude "
                             f"(motion.search_altitude = {z:g} m): pass --start X,Y,Z or a higher "
                             "--set motion.search_altitude=...")
        r = estimation_radius(float(centre[2]), z, math.radians(cfg.motion.gamma0_deg))
        start_xyz = np.array([centre[0] + r, centre[1], z])
    if kind == "estimation":
        plan = plan_estimation(centre, start_xyz, cfg.motion, target_id=tg.target_id)
    else:
        assert cyl is not None
        cam = tg.camera or CameraModel.from_fov(cfg.camera.width, cfg.camera.height, cfg.camera.hfov_deg)
        hfov = 2.0 * math.atan2(cam.width / 2.0, cam.fx)
        ground = ground_z if ground_z is not None else tg.ground_z
        plan = plan_mapping(cyl, start_xyz, cfg.motion, hfov, cam.vfov, target_id=tg.target_id, ground_z=ground)
        if cfg.motion.base_circle and ground is None:
            click.echo("no ground height known: no base circle (pass --ground-z Z)")
    if output is None:
        name = str(tg.target_id) if tg.target_id is not None else target.stem
        output = target.parent / "plans" / name / kind
    _summary(plan, write_plan(output, plan, geo))


@command.command("survey")
@click.argument("region", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--altitude", type=float, default=None, help="Survey altitude (m) [default: motion.search_altitude].")
@click.option("--spacing", type=float, default=None,
              help="Line spacing (m) [default: from the camera footprint and motion.side_overlap].")
@click.option("--heading", type=float, default=None, help="Line heading (deg, ENU: 0 = east) [default: longest edge].")
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder [default: plans/survey beside REGION].")
@click.option("--origin", default=None, metavar="LAT,LON,ALT", help="GPS origin of the local frame (home).")
@config_options
def survey_command(region: Path, altitude: float | None, spacing: float | None, heading: float | None,
                   output: Path | None, origin: str | None, config_path: Path | None,
                   overrides: tuple[str, ...]) -> None:
    """Lawn-mower over a survey region, with the minimum-snap trajectory."""
    from pbrcli.planning.errors import PlanError
    from pbrcli.planning.export import write_plan
    from pbrcli.planning.inputs import load_region
    from pbrcli.planning.plans import plan_survey

    cfg = build_config(config_path, overrides)
    geo = GeoOrigin.parse(origin) if origin is not None else None
    given = geo
    poly, geo = load_region(region, geo)
    if given is None and geo is not None:
        click.echo(f"GPS origin (home) {geo.latitude:.7f}, {geo.longitude:.7f}, {geo.altitude:g} m "
                   "(from the region file, or its first vertex; pass --origin to choose it)")
    alt = cfg.motion.search_altitude if altitude is None else altitude
    if not (math.isfinite(alt) and alt > 0):
        raise UsageError(f"--altitude must be positive, got {alt}")
    if spacing is not None and not (math.isfinite(spacing) and spacing > 0):
        raise UsageError(f"--spacing must be positive, got {spacing}")
    cam = CameraModel.from_fov(cfg.camera.width, cfg.camera.height, cfg.camera.hfov_deg)
    try:
        plan = plan_survey(poly, alt, cfg.motion, cam, math.radians(cfg.camera.depression_deg), spacing,
                           None if heading is None else math.radians(heading))
    except PlanError as exc:
        raise PlanError(exc.message, region) from None
    _summary(plan, write_plan(output or region.parent / "plans" / "survey", plan, geo))
