"""Point-cloud files: PLY (written with numpy, read through Open3D), LAS/LAZ through laspy (lazrs backend).

A cloud in memory is a pair of arrays: ``points`` (N, 3) float64 metres in the
world (local ENU) frame and ``colors`` (N, 3) uint8 RGB (or None). Every file
is written atomically (:mod:`pbrcli.io.atomic`): a reader never sees a half
cloud under its final name.

LAS stores coordinates as int32 counts of a scale plus an offset,
``x = X * scale + offset``; pbrmap uses a 0.1 mm scale and offsets at the
cloud's minimum corner (rounded to the metre), which is exact to well under
the reconstruction voxel for any survey within +-200 km of the origin. Colour
goes in point format 2 (LAS 1.2, RGB, 16 bit per channel, value * 257), which
CloudCompare and PDAL read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pbrcli.errors import PbrmapError
from pbrcli.io.atomic import atomic_open, atomic_path

LAS_SCALE = 1e-4  # m per integer count: 0.1 mm


class CloudFileError(PbrmapError):
    """A point-cloud file that cannot be read (missing, not a cloud, empty where points are needed)."""


@dataclass(frozen=True)
class Cloud:
    """A coloured point cloud: ``points`` (N, 3) float64 m, ``colors`` (N, 3) uint8 RGB or None."""

    points: NDArray[np.float64]
    colors: NDArray[np.uint8] | None = None

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def bounds(self) -> tuple[list[float], list[float]]:
        """Axis-aligned bounds (min xyz, max xyz) in metres; zeros for an empty cloud."""
        if len(self) == 0:
            return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        return self.points.min(axis=0).tolist(), self.points.max(axis=0).tolist()


def _check(cloud: Cloud) -> None:
    if cloud.points.ndim != 2 or cloud.points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {cloud.points.shape}")
    if cloud.colors is not None and cloud.colors.shape != cloud.points.shape:
        raise ValueError(f"colors must match points {cloud.points.shape}, got {cloud.colors.shape}")


def write_ply(path: str | Path, cloud: Cloud) -> None:
    """Write a binary little-endian PLY (float64 x, y, z; uint8 red, green, blue) atomically.

    Written with numpy rather than Open3D, which refuses an empty cloud; an
    empty PLY (a target with nothing reconstructed) is still a valid file.
    """
    _check(cloud)
    n = len(cloud)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    props = ["property double x", "property double y", "property double z"]
    if cloud.colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        props += ["property uchar red", "property uchar green", "property uchar blue"]
    rec = np.empty(n, dtype=fields)
    rec["x"], rec["y"], rec["z"] = cloud.points[:, 0], cloud.points[:, 1], cloud.points[:, 2]
    if cloud.colors is not None:
        rec["red"], rec["green"], rec["blue"] = cloud.colors[:, 0], cloud.colors[:, 1], cloud.colors[:, 2]
    header = "\n".join(["ply", "format binary_little_endian 1.0", "comment written by pbrmap",
                        f"element vertex {n}", *props, "end_header"]) + "\n"
    with atomic_open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(rec.tobytes())


def read_ply(path: str | Path) -> Cloud:
    """Read a PLY point cloud (colours as uint8 when present)."""
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise CloudFileError("point-cloud file not found", p)
    pcd = o3d.io.read_point_cloud(p, format="ply")
    points = np.asarray(pcd.points, dtype=np.float64)
    if len(points) == 0:
        with open(p, "rb") as fh:
            head = fh.read(4)
        if head != b"ply\n":
            raise CloudFileError("not a PLY point cloud", p)
    colors = None
    if pcd.has_colors():
        colors = np.clip(np.rint(np.asarray(pcd.colors) * 255.0), 0, 255).astype(np.uint8)
    return Cloud(points, colors)


def las_offset(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """LAS offset for ``points``: the minimum corner floored to the metre (zeros when empty)."""
    if len(points) == 0:
        return np.zeros(3)
    return np.asarray(np.floor(points.min(axis=0)), dtype=np.float64)


def write_laz(path: str | Path, cloud: Cloud) -> None:
    """Write LAS 1.2 point format 2 (xyz + RGB) compressed as LAZ (lazrs), atomically.

    Coordinates are stored as ``round((x - offset) / LAS_SCALE)`` int32 counts;
    the round trip error is at most half a count, 0.05 mm. A point farther than
    about 200 km from the offset cannot be represented and raises ValueError.
    """
    import laspy

    _check(cloud)
    header = laspy.LasHeader(point_format=2, version="1.2")
    header.scales = np.array([LAS_SCALE] * 3)
    header.offsets = las_offset(cloud.points)
    las = laspy.LasData(header)
    if len(cloud):
        span = (cloud.points - header.offsets) / LAS_SCALE
        if np.abs(span).max() >= 2**31 - 1:
            raise ValueError("points span more than the LAS int32 range at 0.1 mm scale")
    las.x = cloud.points[:, 0]
    las.y = cloud.points[:, 1]
    las.z = cloud.points[:, 2]
    if cloud.colors is not None:
        rgb16 = cloud.colors.astype(np.uint16) * 257  # 8 -> 16 bit: 255 maps to 65535
        las.red, las.green, las.blue = rgb16[:, 0], rgb16[:, 1], rgb16[:, 2]
    final = Path(path)
    with atomic_path(final) as tmp, open(tmp, "wb") as fh:
        las.write(fh, do_compress=True, laz_backend=laspy.LazBackend.Lazrs)


def read_laz(path: str | Path) -> Cloud:
    """Read a LAS or LAZ file: xyz in metres (scale and offset applied) and 8-bit RGB when present."""
    import laspy

    p = Path(path)
    if not p.is_file():
        raise CloudFileError("point-cloud file not found", p)
    try:
        las = laspy.read(str(p))
    except Exception as exc:  # laspy raises its own and OS errors alike
        raise CloudFileError(f"not a readable LAS/LAZ file ({exc})", p) from None
    points = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1).astype(np.float64)
    colors = None
    if "red" in las.point_format.dimension_names:
        rgb = np.stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)], axis=1)
        colors = (rgb // 257).astype(np.uint8)
    return Cloud(points, colors)
