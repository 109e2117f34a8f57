"""The one typed configuration of pbrmap.

Every parameter of the method (``docs/method.md`` restates the authors' paper
and code) lives here with the authors' value as its default. A configuration
is a tree of frozen dataclasses: ``Config.camera.extrinsic_translation``,
``Config.points.m`` ... It loads from TOML (sections are the dataclass names),
can be overridden key by key (``section.key=value``), and dumps back to TOML.

Each field carries its unit, its allowed range and a one-line meaning in its
metadata; :func:`load_config` refuses unknown keys and out-of-range values
with a :class:`~pbrcli.errors.ConfigError` that names the key and the range.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pbrcli.errors import ConfigError


def _p(
    default: Any,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    unit: str = "",
    choices: Sequence[str] | None = None,
    lo_open: bool = False,
) -> Any:
    """A configuration field: default, meaning, unit and allowed range."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "unit": unit, "choices": choices, "lo_open": lo_open}
    if isinstance(default, list | tuple):
        value = tuple(default)
        return field(default_factory=lambda: value, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class CameraConfig:
    """Camera mount and the fallback intrinsics (the authors' RealSense r200 on a 3DR Iris)."""

    extrinsic_translation: tuple[float, ...] = _p(
        (0.10, 0.0, -0.01), "camera position in the body frame (FLU), used when the log has no /tf_static", unit="m")
    extrinsic_quaternion: tuple[float, ...] = _p(
        (-0.6830127, 0.6830127, -0.1830127, 0.1830127),
        "camera optical frame to body rotation, quaternion x, y, z, w (60 deg below the horizon)")
    depression_deg: float = _p(60.0, "camera depression angle gamma below the horizon", 0.0, 90.0, "deg")
    width: int = _p(640, "image width when the log has no CameraInfo", 1, 100000, "px")
    height: int = _p(480, "image height when the log has no CameraInfo", 1, 100000, "px")
    hfov_deg: float = _p(60.0, "horizontal field of view when the log has no CameraInfo", 1.0, 179.0, "deg")


@dataclass(frozen=True)
class PosesConfig:
    """Pose interpolation at image and detection stamps."""

    max_gap_s: float = _p(0.5, "longest gap in the pose stream that may be interpolated across", 0.0, 60.0, "s", lo_open=True)


@dataclass(frozen=True)
class SortConfig:
    """SORT bounding-box tracking (Bewley et al.; the authors' ROS tracker)."""

    iou_threshold: float = _p(0.3, "minimum IoU for a detection-track match", 0.0, 1.0)
    t_bbox_hit_s: float = _p(
        0.3, "T_bbox_hit as a time: consecutive hits before a track is registered, converted to frames at the "
        "log's detection rate (authors: 50 frames at ~30 Hz; with a recall of 78 % fifty consecutive hits "
        "almost never happen, so pbrmap uses original SORT's 3 frames at 10 Hz)", 0.0, 600.0, "s")
    t_bbox_missing_s: float = _p(
        50 / 30, "T_bbox_missing as a time: a track is dropped after this long without a match "
        "(authors: 50 frames at ~30 Hz)", 0.0, 600.0, "s")
    min_hits: int = _p(0, "T_bbox_hit in frames; 0 derives it from t_bbox_hit_s and the detection rate", 0, 100000)
    max_age: int = _p(0, "T_bbox_missing in frames; 0 derives it from t_bbox_missing_s and the detection rate", 0, 100000)


@dataclass(frozen=True)
class PointsConfig:
    """3D points tracking: a particle filter of m points per target."""

    m: int = _p(2000, "points per target", 10, 1000000)
    edge_margin_px: float = _p(5.0, "boxes closer than this to the image border are dropped", 0.0, 1000.0, "px")
    box_enlarge_px: float = _p(30.0, "each side of a box is enlarged by this before generation", 0.0, 1000.0, "px")
    depth_min: float = _p(3.0, "nearest depth of generated points along the camera z axis", 0.0, 1000.0, "m", lo_open=True)
    depth_max: float = _p(18.0, "farthest depth of generated points along the camera z axis", 0.0, 1000.0, "m", lo_open=True)
    depth_from_altitude: bool = _p(
        True, "derive the generation depth range from the height above ground and the camera's view "
        "of the box (falls back to depth_min..depth_max when the ground height is unknown)")
    n_pts_fraction: float = _p(0.1, "N_pts = n_pts_fraction * m: fewer points inside a box reject the pair", 0.0, 1.0)
    keyframe_translation: float = _p(1.0, "a new keyframe needs the camera to move more than this", 0.0, 1000.0, "m")
    keyframe_yaw_deg: float = _p(30.0, "... or to turn more than this in yaw", 0.0, 360.0, "deg")
    noise_std: float = _p(0.1, "isotropic Gaussian noise added to the points before each update", 0.0, 100.0, "m")
    w1: float = _p(0.2, "weight of the Gaussian term N(p; c_x, S_x) in the observation model", 0.0, 1.0)
    w2: float = _p(0.8, "weight of the uniform term U_x(p) in the observation model", 0.0, 1.0)
    h_c: float = _p(3.0, "converging once the differential entropy drops below h_c "
                    "(authors: 3.0 Granite Dells, 2.65 Blender world)", -100.0, 100.0, "nats")
    kld_threshold: float = _p(0.01, "converged once KLD stays below this ...", 0.0, 100.0, "nats", lo_open=True)
    n_kld: int = _p(3, "... for this many consecutive keyframe updates while converging", 1, 1000)
    t_pts_missing: int = _p(50, "T_pts_missing: tracking iterations without update before a non-converged "
                            "target is deregistered. The authors' 10 iterations of their 2 Hz timer are 5 s; at a "
                            "10 Hz detector 5 s are 50 iterations (10 would drop a target 1 s out of view)", 1, 100000)
    timer_hz: float = _p(2.0, "rate of the tracking-iteration timer when no detection message comes", 0.0, 1000.0, "Hz", lo_open=True)
    min_updates_for_state_change: int = _p(6, "updates a target needs before it may change state", 0, 100000)
    duplicate_radius: float = _p(1.0, "a converged target within this of a mapped one is not mapped again", 0.0, 1000.0, "m")
    generate_only_when_searching: bool = _p(True, "new targets are generated only while the UAV searches (authors' code)")
    rock_height_max: float = _p(
        8.0, "depth_from_altitude: tallest rock expected; generated points start where the box's rays "
        "come down to this height above the ground", 0.0, 1000.0, "m", lo_open=True)
    ground_tolerance: float = _p(
        3.0, "depth_from_altitude: the ground under a rock may lie this much below the ground under the UAV "
        "(slopes, ground-height error); generated points end where the rays reach that depth", 0.0, 1000.0, "m")
    ground_depth_limit: float = _p(
        60.0, "depth_from_altitude: farthest depth the ground-derived range may reach; the authors' fixed "
        "depth_max (18 m) suits their altitude, not every flight: at 15 m with a 60 deg mount a rock at the "
        "top of the image lies about 25 m away", 0.0, 10000.0, "m", lo_open=True)


@dataclass(frozen=True)
class MotionConfig:
    """Motion states, the b-cylinder estimation circle and the mapping circles."""

    search_altitude: float = _p(15.0, "lawn-mower altitude above the take-off point", 0.0, 1000.0, "m", lo_open=True)
    side_overlap: float = _p(0.3, "side overlap of neighbouring lawn-mower image footprints", 0.0, 0.95)
    gamma0_deg: float = _p(45.0, "estimation circle: C_e is seen this far below the horizon", 1.0, 89.0, "deg")
    estimation_turns: float = _p(1.0, "turns of the estimation circle before an unconverged target is dropped "
                                 "(paper: one full circle; authors' code flies two)", 0.1, 10.0)
    estimation_keypoints: int = _p(25, "key points of the estimation path", 4, 10000)
    r_m: float = _p(1.5, "mapping circles keep this distance from the b-cylinder surface", 0.0, 100.0, "m", lo_open=True)
    beta_deg: float = _p(40.0, "vertical angle of the camera's scanning band", 1.0, 179.0, "deg")
    mapping_depression_deg: float = _p(45.0, "camera depression angle while mapping (authors: 40 to 45)", 0.0, 90.0, "deg")
    waypoints_per_circle: int = _p(15, "way points on each mapping circle", 3, 10000)
    base_circle: bool = _p(True, "fly a low 'base' circle first, with the gimbal pitched up, to see the rock's "
                           "underside near its contact (a departure from the paper: docs/planning.md); false "
                           "gives the authors' circles exactly")
    max_mapping_radius: float = _p(3.0, "a converged target whose b-cylinder is wider than this is not mapped: "
                                   "its points spread over more than one rock (a departure from the paper)",
                                   0.1, 1000.0, "m")
    base_circle_height: float = _p(1.0, "height of the base circle above the b-cylinder's bottom", 0.0, 100.0, "m")
    base_depression_deg: float = _p(15.0, "gimbal depression below the horizon on the base circle", -90.0, 90.0, "deg")
    base_clearance: float = _p(0.8, "the base circle stays at least this high above the ground, where the ground "
                               "height is known", 0.0, 100.0, "m")
    ground_floor_radius: float = _p(25.0, "rangefinder readings this close to a rock's axis give the coarse "
                                    "ground that floors its b-cylinder's bottom before mapping", 1.0, 1000.0, "m")
    ground_floor_margin: float = _p(1.5, "the b-cylinder's bottom is kept no lower than this below that coarse "
                                    "ground (its error, measured in the simulator: up to 1.4 m)", 0.0, 100.0, "m")
    ground_band: float = _p(0.75, "rangefinder readings this close to the circles' radius measure the ground "
                            "under the base circle", 0.01, 100.0, "m")
    ground_min_readings: int = _p(30, "the ground under the base circle needs at least this many rangefinder "
                                  "readings", 1, 1_000_000)
    ground_min_coverage_deg: float = _p(270.0, "and on at least this much of the circle (10 deg bins)", 10.0,
                                        360.0, "deg")
    survey_run_in: float = _p(
        0.0, "each lawn-mower line starts this many footprint depths before the region, so that rocks near "
        "a line's start get a whole pass of the forward-looking camera (0: lines start at the region)", 0.0, 10.0)
    resume_rewind: float = _p(
        1.0, "after an estimation or mapping, the search resumes this many footprint depths (the image's "
        "ground footprint along the track) back along the lawn-mower line it left, so that rocks in view "
        "when it left are seen again over a whole pass; 0 resumes where it was left", 0.0, 10.0)
    v_max: float = _p(1.0, "maximum speed of the trajectory", 0.0, 100.0, "m/s", lo_open=True)
    a_max: float = _p(1.0, "maximum acceleration of the trajectory", 0.0, 100.0, "m/s^2", lo_open=True)
    trajectory_degree: int = _p(9, "degree of the minimum-snap polynomial pieces (paper: 10th)", 9, 15)
    yaw_rate_max_deg: float = _p(45.0, "maximum yaw rate of the trajectory (method.md is silent)", 0.0, 1000.0,
                                 "deg/s", lo_open=True)
    replay_follow_end: float = _p(0.9, "replay: mapping has ended once this fraction of the planned mapping path "
                                  "has been flown within follow_tolerance", 0.0, 1.0, lo_open=True)
    replay_time_budget: float = _p(1.5, "replay: an estimation or mapping phase ends at the latest after this "
                                   "multiple of its planned duration", 1.0, 100.0)
    coverage_max_range: float = _p(8.0, "coverage check: a view sees the b-cylinder only this far "
                                   "(as reconstruction.depth_max)", 0.0, 1000.0, "m", lo_open=True)
    follow_tolerance: float = _p(2.0, "a planned path point counts as flown within this distance", 0.0, 100.0, "m", lo_open=True)


@dataclass(frozen=True)
class ReconstructionConfig:
    """Per-target reconstruction (TSDF from RGB-D, or SfM)."""

    method: str = _p("rgbd", "reconstruction method", choices=("rgbd", "sfm"))
    voxel_size: float = _p(0.01, "TSDF voxel size", 0.0, 1.0, "m", lo_open=True)
    sdf_trunc_voxels: float = _p(4.0, "TSDF truncation distance in voxels", 1.0, 100.0)
    depth_min: float = _p(0.3, "nearest depth integrated", 0.0, 100.0, "m")
    depth_max: float = _p(8.0, "farthest depth integrated", 0.0, 100.0, "m", lo_open=True)
    refine_poses: bool = _p(True, "refine the logged poses by RGB-D odometry / coloured ICP before integration")
    crop_margin: float = _p(0.5, "the b-cylinder is enlarged by this before cropping", 0.0, 100.0, "m")
    compact_voxel: float = _p(0.05, "voxel of the compact cloud (authors: 5 cm)", 0.0, 10.0, "m", lo_open=True)
    outlier_neighbours: int = _p(20, "neighbours of the statistical outlier filter", 1, 1000)
    outlier_std_ratio: float = _p(2.0, "standard-deviation ratio of the statistical outlier filter", 0.0, 100.0, lo_open=True)
    min_frames: int = _p(5, "a target with fewer usable frames is not reconstructed", 1, 100000)
    color_depth_max_dt: float = _p(0.02, "colour and depth frames pair when their stamps differ by at most this", 0.0, 10.0, "s")
    reproducible: bool = _p(True, "reconstruct each target in a worker process pinned to one CPU, so that two runs "
                            "give the same clouds bit for bit (Open3D's multi-threaded reductions do not)")


@dataclass(frozen=True)
class AnalysisConfig:
    """Fragility analysis of the compact clouds."""

    contact_tolerance: float = _p(0.03, "points this close to both rock and ground form the basal contact", 0.0, 10.0, "m", lo_open=True)
    density: float = _p(2700.0, "rock density for the mass (granite)", 0.0, 100000.0, "kg/m^3", lo_open=True)
    ground_radius: float = _p(1.0, "ground is fitted in a ring this wide around the base", 0.0, 100.0, "m", lo_open=True)
    surface: str = _p("poisson", "watertight surface of each rock (Poisson falls back to the convex hull when it fails)",
                      choices=("poisson", "convex_hull"))
    neck_ratio: float = _p(0.75, "a horizontal section narrower than this share of the widest one above it is the "
                           "neck between a balanced rock and its pedestal", 0.0, 1.0, lo_open=True)
    min_points: int = _p(200, "a cloud with fewer points is too sparse for an analysis", 10, 10000000)
    max_base_gap: float = _p(0.10, "a rock whose lowest seen point is more than this above what it rests on has no "
                             "observed base: no alpha is made up for it", 0.0, 10.0, "m", lo_open=True)


@dataclass(frozen=True)
class Config:
    """The whole configuration. ``seed`` seeds the one random generator of a replay."""

    seed: int = _p(0, "seed of the one numpy random Generator of a run", 0, 2**63 - 1)
    camera: CameraConfig = field(default_factory=CameraConfig)
    poses: PosesConfig = field(default_factory=PosesConfig)
    sort: SortConfig = field(default_factory=SortConfig)
    points: PointsConfig = field(default_factory=PointsConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    reconstruction: ReconstructionConfig = field(default_factory=ReconstructionConfig)
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)


def _is_section(f: dataclasses.Field[Any]) -> bool:
    return isinstance(f.type, str) and f.type.endswith("Config") or (
        isinstance(f.type, type) and dataclasses.is_dataclass(f.type))


_SECTIONS: dict[str, type[Any]] = {
    f.name: type(getattr(Config(), f.name)) for f in dataclasses.fields(Config) if _is_section(f)
}


def _range_text(meta: Mapping[str, Any]) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def _coerce(key: str, f: dataclasses.Field[Any], value: Any, default: Any) -> Any:
    """Check one value against its field's type and range; return it typed."""
    meta = f.metadata
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"configuration key '{key}' must be true or false, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple) or len(value) != len(default) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"configuration key '{key}' must be a list of {len(default)} numbers, got {value!r}")
        values = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"configuration key '{key}' must hold finite numbers, got {value!r}")
        return values
    if isinstance(default, str):
        if not isinstance(value, str) or (meta.get("choices") and value not in meta["choices"]):
            raise ConfigError(f"configuration key '{key}' must be {_range_text(meta)}, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"configuration key '{key}' must be a whole number in {_range_text(meta)}, got {value!r}")
        number: float = value
    else:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"configuration key '{key}' must be a number in {_range_text(meta)}, got {value!r}")
        number = float(value)
        if not math.isfinite(number):
            raise ConfigError(f"configuration key '{key}' must be a finite number in {_range_text(meta)}, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and (number < lo or (meta.get("lo_open") and number == lo))) or (
            hi is not None and number > hi):
        unit = f" {meta['unit']}" if meta.get("unit") else ""
        raise ConfigError(f"configuration key '{key}' = {value!r} is out of range: allowed {_range_text(meta)}{unit}")
    return number


def _build(cls: type[Any], prefix: str, data: Mapping[str, Any]) -> Any:
    defaults = cls()
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"unknown configuration key '{dotted}' (known keys here: {known})")
        f = fields[key]
        if prefix == "" and key in _SECTIONS:
            if not isinstance(value, Mapping):
                raise ConfigError(f"configuration key '{dotted}' must be a table [{key}]")
            kwargs[key] = _build(_SECTIONS[key], f"{key}.", value)
        else:
            kwargs[key] = _coerce(dotted, f, value, getattr(defaults, key))
    return dataclasses.replace(defaults, **kwargs)


def _check_consistency(cfg: Config) -> None:
    if cfg.points.depth_min >= cfg.points.depth_max:
        raise ConfigError(
            f"configuration keys 'points.depth_min' ({cfg.points.depth_min}) must be below 'points.depth_max' ({cfg.points.depth_max})")
    if cfg.reconstruction.depth_min >= cfg.reconstruction.depth_max:
        raise ConfigError("configuration key 'reconstruction.depth_min' must be below 'reconstruction.depth_max'")
    if abs(cfg.points.w1 + cfg.points.w2 - 1.0) > 1e-9:
        raise ConfigError(f"configuration keys 'points.w1' + 'points.w2' must add up to 1, got {cfg.points.w1 + cfg.points.w2}")
    q = cfg.camera.extrinsic_quaternion
    if len(q) != 4 or abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
        raise ConfigError("configuration key 'camera.extrinsic_quaternion' must be a unit quaternion x, y, z, w")


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """Build a :class:`Config` from nested mappings (as TOML gives), validating every key."""
    cfg: Config = _build(Config, "", data)
    _check_consistency(cfg)
    return cfg


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override '{text}' must look like section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word such as  method=sfm
    return key.strip().split("."), value


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Config:
    """Load the configuration: defaults, then the TOML file, then ``section.key=value`` overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError("configuration file not found", p) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"not a valid TOML file ({exc})", p) from None
    for text in overrides:
        keys, value = _parse_override(text)
        node = data
        for k in keys[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override '{text}': '{k}' is not a section")
        node[keys[-1]] = value
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        if path is not None and exc.path is None:
            exc.path = str(path)
        raise


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The configuration as nested plain dicts (tuples become lists)."""
    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v
    out: dict[str, Any] = conv(cfg)
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def config_to_toml(cfg: Config, comments: bool = True) -> str:
    """The configuration as TOML, each key with its meaning, unit and range as a comment."""
    lines: list[str] = []

    def emit(obj: Any) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                continue
            if comments and f.metadata.get("doc"):
                unit = f" [{f.metadata['unit']}]" if f.metadata.get("unit") else ""
                rng = "" if isinstance(value, bool | tuple) else f"; allowed {_range_text(f.metadata)}"
                lines.append(f"# {f.metadata['doc']}{unit}{rng}")
            lines.append(f"{f.name} = {_toml_value(value)}")

    emit(cfg)
    for name in _SECTIONS:
        lines.append("")
        section = getattr(cfg, name)
        if comments and section.__doc__:
            lines.append(f"# {section.__doc__.strip().splitlines()[0]}")
        lines.append(f"[{name}]")
        emit(section)
    return "\n".join(lines) + "\n"
