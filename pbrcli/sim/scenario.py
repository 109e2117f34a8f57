"""Simulation scenarios: a TOML file describing a survey world, checked before any work.

A scenario has top-level ``name`` and ``seed``, tables ``[area]``,
``[gps_origin]``, ``[camera]``, ``[detector]``, ``[pose]``, ``[flight]``, and
arrays of tables ``[[pbr]]`` and ``[[distractor]]``. Every key is listed in
:data:`SCHEMA` with its default and allowed range; docs/simulator.md
describes them. Positions are local ENU metres (the origin is the take-off
point's ground, the GPS origin); sizes metres; rates Hz.

An unknown key, a value outside its range, rocks that overlap or stick out
of the area, or a mesh file that does not exist raise
:class:`~pbrcli.errors.ScenarioError` naming the problem.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from pbrcli.errors import ScenarioError

# (default, lo, hi); a default of None means optional; a tuple default is a list of numbers.
_Spec = tuple[Any, float | None, float | None]

SCHEMA: dict[str, dict[str, _Spec]] = {
    "area": {
        "min": ((-20.0, -15.0), None, None), "max": ((20.0, 15.0), None, None),
        "margin": (15.0, 0.0, 500.0), "resolution": (0.25, 0.02, 10.0),
        "relief": (0.6, 0.0, 50.0), "wavelength": (30.0, 1.0, 10000.0),
    },
    "gps_origin": {
        "latitude": (34.6115, -90.0, 90.0), "longitude": (-112.4440, -180.0, 180.0),
        "altitude": (1600.0, -1000.0, 10000.0),
    },
    "camera": {
        "width": (None, 8, 10000), "height": (None, 8, 10000), "hfov_deg": (None, 1.0, 179.0),
        "rate_hz": (5.0, 0.01, 100.0), "estimation_rate_hz": (None, 0.0, 100.0),
        "search_rate_hz": (1.0, 0.0, 100.0),
        "depth_min": (0.3, 0.0, 100.0), "depth_max": (10.0, 0.1, 1000.0),
        "depth_noise": (0.001, 0.0, 1.0), "compressed": (True, None, None),
    },
    "detector": {
        "rate_hz": (10.0, 0.1, 100.0), "precision": (0.887, 0.05, 1.0), "recall": (0.783, 0.0, 1.0),
        "corner_noise": (0.03, 0.0, 0.5), "min_pixels": (60, 1, 10**7),
        "clutter_fraction": (0.5, 0.0, 1.0),
    },
    "pose": {
        "rate_hz": (30.0, 1.0, 1000.0), "error": (0.3, 0.0, 100.0), "correlation_s": (30.0, 0.1, 1e5),
        "jitter": (0.02, 0.0, 10.0), "gps_rate_hz": (5.0, 0.1, 100.0),
    },
    "rangefinder": {
        "rate_hz": (20.0, 0.0, 1000.0), "noise": (0.02, 0.0, 10.0), "min_range": (0.1, 0.0, 100.0),
        "max_range": (40.0, 0.1, 10000.0),
    },
    "flight": {
        "home": (None, None, None), "altitude": (None, 1.0, 500.0), "speed": (None, 0.1, 20.0),
        "line_spacing": (None, 0.5, 1000.0), "search": (True, None, None),
        "estimation": (True, None, None), "mapping": (True, None, None),
    },
    "pbr": {
        "position": (None, None, None), "size": (1.2, 0.1, 20.0), "aspect": (0.8, 0.2, 5.0),
        "pedestal_height": (0.6, 0.1, 20.0), "pedestal_size": (None, 0.1, 40.0),
        "contact_fraction": (0.3, 0.05, 0.9), "contact_flank_deg": (30.0, 0.0, 80.0), "tilt_deg": (None, 0.0, 30.0),
        "mesh": (None, None, None), "mesh_scale": (1.0, 1e-3, 1e3),
    },
    "distractor": {
        "position": (None, None, None), "size": (1.5, 0.1, 20.0), "aspect": (0.6, 0.1, 5.0),
    },
}
_TOP = {"name", "seed", "pbr", "distractor", *SCHEMA}
_LISTS = {"pbr", "distractor"}
_REQUIRED_IN_LIST = {"position"}


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario: ``sections[name][key]`` with defaults filled in."""

    name: str
    seed: int
    sections: dict[str, dict[str, Any]]
    pbrs: tuple[dict[str, Any], ...]
    distractors: tuple[dict[str, Any], ...]
    source: str

    def get(self, section: str, key: str) -> Any:
        """One value of a table section (its default when the file left it out)."""
        return self.sections[section][key]


def shipped_scenarios() -> dict[str, Path]:
    """The scenarios shipped with pbrmap, by name."""
    folder = resources.files("pbrcli.sim") / "scenarios"
    return {Path(str(p)).stem: Path(str(p)) for p in folder.iterdir() if str(p).endswith(".toml")}


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A scenario file from a path, or from the name of a shipped scenario."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped = shipped_scenarios()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    raise ScenarioError(
        f"no such scenario file or shipped scenario (shipped: {', '.join(sorted(shipped))})", p)


def _check_value(where: str, value: Any, spec: _Spec, path: Path) -> Any:
    default, lo, hi = spec
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ScenarioError(f"'{where}' must be true or false, got {value!r}", path)
        return value
    if isinstance(default, tuple) or where.endswith(("position", "home")):
        if not (isinstance(value, list) and len(value) == 2 and all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
            raise ScenarioError(f"'{where}' must be a list of two numbers [x, y], got {value!r}", path)
        return (float(value[0]), float(value[1]))
    if where.endswith("mesh"):
        if not isinstance(value, str):
            raise ScenarioError(f"'{where}' must be a file name, got {value!r}", path)
        return value
    is_int = isinstance(default, int) or where in ("camera.width", "camera.height")
    if isinstance(value, bool) or not isinstance(value, int | float) or (is_int and not isinstance(value, int)):
        kind = "a whole number" if is_int else "a number"
        raise ScenarioError(f"'{where}' must be {kind}, got {value!r}", path)
    if not math.isfinite(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ScenarioError(f"'{where}' = {value!r} is out of range [{lo}, {hi}]", path)
    return value if is_int else float(value)


def _table(where: str, data: Any, schema: dict[str, _Spec], path: Path) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ScenarioError(f"'{where}' must be a table", path)
    for key in data:
        if key not in schema:
            raise ScenarioError(
                f"unknown key '{where}.{key}' (known: {', '.join(sorted(schema))})", path)
    out = {key: spec[0] for key, spec in schema.items()}
    for key, value in data.items():
        out[key] = _check_value(f"{where}.{key}", value, schema[key], path)
    return out


def footprint_radius(kind: str, item: dict[str, Any]) -> float:
    """Horizontal radius (m) a rock may occupy: the layout check keeps these discs apart."""
    if kind == "pbr":
        ped = item["pedestal_size"] if item["pedestal_size"] is not None else 1.2 * item["size"]
        return 0.5 * max(float(item["size"]) * 1.15, float(ped) * 1.15)
    return 0.5 * float(item["size"]) * 1.15


def _check_layout(area: dict[str, Any], rocks: list[tuple[str, dict[str, Any]]], path: Path) -> None:
    (x0, y0), (x1, y1) = area["min"], area["max"]
    if not (x1 > x0 and y1 > y0):
        raise ScenarioError("'area.max' must be above 'area.min' in both x and y", path)
    discs: list[tuple[str, tuple[float, float, float]]] = []
    for name, item in rocks:
        x, y = item["position"]
        r = footprint_radius(name.split()[0], item)
        if x - r < x0 or x + r > x1 or y - r < y0 or y + r > y1:
            raise ScenarioError(f"{name} at ({x:g}, {y:g}) lies outside the area", path)
        for other, (ox, oy, orad) in discs:
            if math.hypot(x - ox, y - oy) < r + orad:
                raise ScenarioError(f"{name} at ({x:g}, {y:g}) overlaps {other}", path)
        discs.append((name, (x, y, r)))


def parse_scenario(text: str, path: Path) -> Scenario:
    """Parse and validate a scenario's TOML text; ``path`` names it in errors and anchors mesh files."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not a valid TOML file ({exc})", path) from None
    for key in data:
        if key not in _TOP:
            raise ScenarioError(f"unknown key '{key}' (known: {', '.join(sorted(_TOP))})", path)
    name = data.get("name", path.stem)
    seed = data.get("seed", 0)
    if not isinstance(name, str):
        raise ScenarioError("'name' must be a string", path)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"'seed' must be a whole number >= 0, got {seed!r}", path)
    sections = {s: _table(s, data.get(s, {}), SCHEMA[s], path) for s in SCHEMA if s not in _LISTS}
    lists: dict[str, list[dict[str, Any]]] = {}
    for kind in _LISTS:
        raw = data.get(kind, [])
        if not isinstance(raw, list):
            raise ScenarioError(f"'{kind}' must be an array of tables [[{kind}]]", path)
        items = []
        for i, entry in enumerate(raw):
            item = _table(f"{kind}[{i + 1}]", entry, SCHEMA[kind], path)
            for req in _REQUIRED_IN_LIST:
                if item[req] is None:
                    raise ScenarioError(f"'{kind}[{i + 1}]' needs '{req}'", path)
            if item.get("mesh") is not None:
                mesh = (path.parent / item["mesh"]).resolve()
                if not mesh.is_file():
                    raise ScenarioError(f"mesh file of {kind} {i + 1} not found: {mesh}", path)
                item["mesh"] = str(mesh)
            items.append(item)
        lists[kind] = items
    if not lists["pbr"]:
        raise ScenarioError("a scenario needs at least one [[pbr]]", path)
    cam = sections["camera"]
    if cam["depth_min"] >= cam["depth_max"]:
        raise ScenarioError("'camera.depth_min' must be below 'camera.depth_max'", path)
    _check_layout(sections["area"], [(f"pbr {i + 1}", p) for i, p in enumerate(lists["pbr"])]
                  + [(f"distractor {i + 1}", d) for i, d in enumerate(lists["distractor"])], path)
    home = sections["flight"]["home"]
    if home is not None:
        (x0, y0), (x1, y1) = sections["area"]["min"], sections["area"]["max"]
        m = sections["area"]["margin"]
        if not (x0 - m <= home[0] <= x1 + m and y0 - m <= home[1] <= y1 + m):
            raise ScenarioError("'flight.home' lies outside the simulated terrain", path)
    return Scenario(name=name, seed=seed, sections=sections, pbrs=tuple(lists["pbr"]),
                    distractors=tuple(lists["distractor"]), source=str(path))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario file (a path, or a shipped scenario's name)."""
    path = resolve_scenario(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read the scenario ({exc})", path) from None
    return parse_scenario(text, path)
