"""``pbrmap report``: analyse every PBR of a RUN and write RUN/report/.

Outputs (all atomic): ``index.html`` (self-contained: figures are PNG data
URIs, styles inline, no script, no external URL), ``pbrs.csv``,
``pbrs.geojson`` and ``fragility.json`` (the same numbers for programs).
A RUN without reconstructions still gets a report of what replay found,
every PBR marked "not reconstructed" with the reason; a cloud that cannot be
analysed is shown with its status and reason, never a made-up alpha.
"""

from __future__ import annotations

import importlib.metadata
import math
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from jinja2 import Environment, FileSystemLoader, StrictUndefined
from numpy.typing import NDArray

from pbrcli import __version__
from pbrcli.analysis.fragility import LABEL_CONTACT, FragilityAnalyzer, FragilityResult
from pbrcli.config import Config
from pbrcli.errors import RunFolderError
from pbrcli.io.atomic import write_json, write_text
from pbrcli.pipeline.run_folder import jsonable, load_run
from pbrcli.report import exports, figures
from pbrcli.report.inputs import RunInput, TargetInput, load_cloud, read_run

FloatArray = NDArray[np.float64]
TEMPLATES = Path(__file__).parent / "templates"
ANALYSIS_VOXEL = 0.01  # m: dense clouds are thinned to this before analysis
MAX_ANALYSIS_POINTS = 1_500_000  # ... or to a coarser voxel that leaves at most this many (memory)
SOFTWARE = ("numpy", "scipy", "open3d", "matplotlib", "Jinja2", "laspy", "rosbags", "pycolmap", "rerun-sdk")


@dataclass(frozen=True)
class PbrEntry:
    """One PBR of the report: its target, its analysis (or why none), its position and figures."""

    target: TargetInput
    fragility: FragilityResult | None
    status: str
    reason: str
    position: FloatArray
    wgs84: FloatArray | None
    figures: dict[str, str] = field(default_factory=dict)

    @property
    def row(self) -> dict[str, Any]:
        """The entry as a CSV/GeoJSON row."""
        return exports.pbr_row(self)


@dataclass(frozen=True)
class ReportSummary:
    """What ``pbrmap report`` wrote: the folder, the index, counts of targets and PBRs."""

    folder: Path
    index: Path
    n_targets: int
    n_pbrs: int
    n_analysed: int
    georeferenced: bool
    statuses: dict[str, int]


def _origin(info: dict[str, Any]) -> Any:
    if not info.get("gps_origin"):
        return None
    from pbrcli.geometry.geo import GeoError, GeoOrigin

    try:
        return GeoOrigin.from_dict(info["gps_origin"])
    except GeoError:
        return None


def _to_wgs84(xyz: FloatArray, origin: Any) -> FloatArray:
    from pbrcli.geometry.geo import enu_to_geodetic

    return np.asarray(enu_to_geodetic(np.asarray(xyz, dtype=float), origin))


def analyse_target(target: TargetInput, cfg: Config,
                   surface: str | None = None) -> tuple[FragilityResult | None, str, str]:
    """Fragility of one reconstructed target: (result, status, reason); (None, ..) when not reconstructed."""
    rec = target.reconstruction
    if rec.status != "reconstructed":
        return None, "not reconstructed", rec.reason
    points, voxel = load_cloud(rec, ANALYSIS_VOXEL, MAX_ANALYSIS_POINTS)
    a = cfg.analysis
    analyser = FragilityAnalyzer(a.contact_tolerance, a.density, a.ground_radius, surface=surface or a.surface,
                                 neck_ratio=a.neck_ratio, min_points=a.min_points, max_base_gap=a.max_base_gap)
    result = analyser.step(points, np.random.default_rng([cfg.seed, target.id]), target.axis_xy)
    reason = result.reason
    if voxel > ANALYSIS_VOXEL:
        coarse = (f"the cloud was thinned to {voxel * 100:.1f} cm voxels for the analysis, not "
                  f"{ANALYSIS_VOXEL * 100:.0f} cm (more than {MAX_ANALYSIS_POINTS} points: is the b-cylinder "
                  f"far larger than a rock?)")
        reason = f"{reason}; {coarse}" if reason else coarse
    return result, "analysed" if result.ok else result.status.replace("_", " "), reason


def _figures(entry_target: TargetInput, fr: FragilityResult | None, run: RunInput, t_end: float,
             tracked: FloatArray | None = None) -> dict[str, str]:
    figs: dict[str, str] = {}
    rec = entry_target.record
    states = [(float(s["t"]), str(s["state"])) for s in rec.get("states") or [] if "t" in s]
    if states:
        seen = [float(o["t"]) for o in rec.get("observations") or [] if "t" in o]
        figs["timeline"] = figures.state_timeline(states, seen, run.start, t_end)
    if fr is not None and fr.n_points:
        figs["views"] = figures.cloud_views(fr.points, fr.labels, fr.centre_of_mass, fr.contact_z)
    elif tracked is not None and len(tracked):
        # No reconstruction: show what replay had, the target's tracked 3D points.
        figs["tracked"] = figures.cloud_views(tracked, np.full(len(tracked), 3, dtype=np.int8), None, None)
    if fr is not None and fr.ok:
        assert fr.contact_outline is not None and fr.centre_of_mass is not None
        assert fr.theta is not None and fr.alpha_theta is not None and fr.alpha is not None
        assert fr.direction is not None and fr.alpha_deg is not None
        contact = fr.points[fr.labels == LABEL_CONTACT, :2]
        figs["contact"] = figures.contact_figure(fr.contact_outline, contact, fr.centre_of_mass,
                                                 fr.direction, fr.alpha_deg)
        figs["polar"] = figures.alpha_polar(fr.theta, fr.alpha_theta, fr.alpha, fr.direction)
    return figs


def _versions() -> dict[str, str]:
    out = {"pbrmap": __version__, "python": platform.python_version()}
    for name in SOFTWARE:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _fmt(v: Any, digits: int = 2, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    text = f"{v:.{digits}f}" if isinstance(v, float) else str(v)
    return f"{text}{unit}"


def _environment() -> Environment:
    env = Environment(loader=FileSystemLoader(str(TEMPLATES)), autoescape=True, undefined=StrictUndefined,
                      trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    env.filters["fmt"] = _fmt
    env.filters["deg"] = lambda rad, digits=1: _fmt(None if rad is None else math.degrees(rad), digits)
    env.globals["state_colour"] = figures.state_colour
    return env


def build_report(run_path: str | Path, cfg: Config | None = None, surface: str | None = None,
                 progress: Callable[[int, int], None] | None = None) -> ReportSummary:
    """Analyse every PBR of the RUN at ``run_path`` and write ``RUN/report/``.

    ``cfg`` defaults to the RUN's own config.toml. ``progress(done, total)``
    is called after each PBR.
    """
    run_folder = load_run(run_path)
    run = read_run(run_folder)
    cfg = cfg if cfg is not None else run_folder.config()
    origin = _origin(run.info)
    t_end = float(run.info.get("end") or (run.poses[-1, 0] if len(run.poses) else run.start))
    pbr_targets = [t for t in run.targets if t.is_pbr]
    entries: list[PbrEntry] = []
    for k, target in enumerate(pbr_targets):
        fr, status, reason = analyse_target(target, cfg, surface)
        if fr is not None and fr.ok and fr.centre_of_mass is not None and fr.contact_z is not None:
            position = np.array([fr.centre_of_mass[0], fr.centre_of_mass[1], fr.contact_z])
        else:
            position = target.centre
        wgs84 = _to_wgs84(position, origin) if origin is not None and np.all(np.isfinite(position)) else None
        tracked = None
        if fr is None:
            try:
                tracked = np.asarray(run_folder.points(target.id), dtype=float)
            except RunFolderError:
                tracked = None
        entries.append(PbrEntry(target, fr, status, reason, position, wgs84,
                                _figures(target, fr, run, t_end, tracked)))
        if progress is not None:
            progress(k + 1, len(pbr_targets))
    out = run.path / "report"
    rows = [e.row for e in entries]
    write_text(out / "pbrs.csv", exports.csv_text(rows))
    trace = None
    if len(run.poses):
        step = max(1, len(run.poses) // 2000)
        xyz = run.poses[::step, 1:4]
        trace = _to_wgs84(xyz, origin)[:, [1, 0, 2]] if origin is not None else xyz
    write_json(out / "pbrs.geojson", exports.geojson(rows, origin is not None, trace))
    write_json(out / "fragility.json", _fragility_json(entries, cfg))
    html = _render(run, entries, cfg, origin, t_end, surface or cfg.analysis.surface)
    write_text(out / "index.html", html)
    statuses: dict[str, int] = {}
    for e in entries:
        statuses[e.status] = statuses.get(e.status, 0) + 1
    return ReportSummary(out, out / "index.html", len(run.targets), len(entries),
                         sum(1 for e in entries if e.fragility is not None and e.fragility.ok),
                         origin is not None, statuses)


def _fragility_json(entries: list[PbrEntry], cfg: Config) -> dict[str, Any]:
    items = []
    for e in entries:
        item: dict[str, Any] = dict(e.row)
        fr = e.fragility
        if fr is not None and fr.ok:
            item.update({"centre_of_mass": fr.centre_of_mass, "contact_outline": fr.contact_outline,
                         "principal_axes": fr.principal_axes, "on_pedestal": fr.on_pedestal,
                         "ground_slope_deg": fr.ground_slope_deg, "surface_note": fr.surface_note,
                         "alpha_by_direction": {"theta_rad": fr.theta, "alpha_rad": fr.alpha_theta}})
        items.append(item)
    return jsonable({"contact_tolerance_m": cfg.analysis.contact_tolerance, "density_kg_m3": cfg.analysis.density,
                     "pbrs": items})


def _render(run: RunInput, entries: list[PbrEntry], cfg: Config, origin: Any, t_end: float, surface: str) -> str:
    lonlat = None
    if origin is not None:
        g = _to_wgs84(np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0]]), origin)
        lonlat = (float(g[0, 1]), float(g[1, 1] - g[0, 1]) / 1000.0, float(g[0, 0]), float(g[2, 0] - g[0, 0]) / 1000.0)
    markers = [(t.id, t.centre, t.state) for t in run.targets]
    ok = [e.fragility for e in entries if e.fragility is not None and e.fragility.ok]
    site = {
        "map": figures.site_map(run.poses, markers, lonlat),
        "histogram": figures.fragility_histograms([f.alpha_deg for f in ok if f.alpha_deg is not None],
                                                  [f.toppling_acceleration_g for f in ok
                                                   if f.toppling_acceleration_g is not None]) if ok else None,
    }
    by_state: dict[str, int] = {}
    for t in run.targets:
        by_state[t.state] = by_state.get(t.state, 0) + 1
    log = run.info.get("log") or {}
    context = {
        "run": run, "info": run.info, "entries": entries, "site": site, "cfg": cfg, "origin": origin,
        "by_state": sorted(by_state.items()), "duration": t_end - run.start, "surface": surface,
        "log_name": ", ".join(Path(p).name for p in log.get("paths") or []) or "unknown log",
        "versions": _versions(), "n_analysed": len(ok), "events": sorted(run.events_by_kind.items()),
        "azimuth": exports.azimuth_deg, "math": math,
    }
    return _environment().get_template("index.html.j2").render(**context)
