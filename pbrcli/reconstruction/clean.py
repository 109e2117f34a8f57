"""Clean a fused cloud: crop to the b-cylinder, drop outliers, downsample.

The crop keeps ``{|(x, y) - c| <= r + margin, z_min - margin <= z <= z_max + margin}``
so that a ring of terrain around the base survives: the base contact is found
from rock and ground together. Statistical outlier removal drops a point whose
mean distance to its k nearest neighbours exceeds the cloud's mean of that
quantity by more than ``std_ratio`` standard deviations. The compact cloud
keeps one point (the centroid, with the mean colour) per occupied voxel.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.io.clouds import Cloud

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BCylinder:
    """The vertical b-cylinder: axis through ``centre`` (x, y) m, ``z_min`` to ``z_max`` m, ``radius`` m."""

    centre: tuple[float, float]
    z_min: float
    z_max: float
    radius: float

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BCylinder:
        """From the ``b_cylinder`` object of targets.json."""
        c = d["centre"]
        return cls((float(c[0]), float(c[1])), float(d["z_min"]), float(d["z_max"]), float(d["radius"]))

    def enlarged(self, margin: float) -> BCylinder:
        """The cylinder grown by ``margin`` (m) in radius and at both ends."""
        return BCylinder(self.centre, self.z_min - margin, self.z_max + margin, self.radius + margin)

    def contains(self, points: FloatArray) -> NDArray[np.bool_]:
        """Mask of the (N, 3) points inside the cylinder (boundary included)."""
        dx = points[:, 0] - self.centre[0]
        dy = points[:, 1] - self.centre[1]
        return np.asarray((dx * dx + dy * dy <= self.radius ** 2)
                          & (points[:, 2] >= self.z_min) & (points[:, 2] <= self.z_max))


def select(cloud: Cloud, mask: NDArray[np.bool_]) -> Cloud:
    """The points of ``cloud`` where ``mask`` holds."""
    return Cloud(cloud.points[mask], None if cloud.colors is None else cloud.colors[mask])


def crop(cloud: Cloud, cylinder: BCylinder, margin: float) -> Cloud:
    """Points inside the b-cylinder enlarged by ``margin`` (m)."""
    return select(cloud, cylinder.enlarged(margin).contains(cloud.points))


def outlier_mask(points: FloatArray, neighbours: int, std_ratio: float) -> NDArray[np.bool_]:
    """Inliers of the statistical outlier filter (k = ``neighbours``, threshold mean + std_ratio * std).

    Computed with a k-d tree (scipy), vectorised over points.
    """
    n = len(points)
    if n <= neighbours:
        return np.ones(n, dtype=bool)
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(points).query(points, k=neighbours + 1, workers=1)
    mean_d = dist[:, 1:].mean(axis=1)  # column 0 is the point itself
    thr = mean_d.mean() + std_ratio * mean_d.std()
    return np.asarray(mean_d <= thr)


def voxel_downsample(cloud: Cloud, voxel: float) -> Cloud:
    """One point per occupied voxel of edge ``voxel`` (m): the centroid of its points, with their mean colour."""
    if len(cloud) == 0:
        return cloud
    keys = np.floor(cloud.points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    m = len(counts)
    pts = np.zeros((m, 3))
    np.add.at(pts, inverse, cloud.points)
    pts /= counts[:, None]
    colors = None
    if cloud.colors is not None:
        acc = np.zeros((m, 3))
        np.add.at(acc, inverse, cloud.colors.astype(np.float64))
        colors = np.clip(np.rint(acc / counts[:, None]), 0, 255).astype(np.uint8)
    return Cloud(pts, colors)


@dataclass(frozen=True)
class CleanResult:
    """Dense (cropped, outliers removed) and compact (voxel downsampled) clouds, and what each step kept."""

    dense: Cloud
    compact: Cloud
    n_fused: int
    n_cropped: int
    n_outliers: int


class CloudCleaner:
    """Crop to the enlarged b-cylinder, remove statistical outliers, downsample to the compact voxel."""

    def __init__(self, margin: float, neighbours: int, std_ratio: float, compact_voxel: float) -> None:
        self.margin = margin
        self.neighbours = neighbours
        self.std_ratio = std_ratio
        self.compact_voxel = compact_voxel

    def step(self, cloud: Cloud, cylinder: BCylinder) -> CleanResult:
        """Clean one fused cloud for the target whose b-cylinder is ``cylinder``."""
        cropped = crop(cloud, cylinder, self.margin)
        keep = outlier_mask(cropped.points, self.neighbours, self.std_ratio)
        dense = select(cropped, keep)
        return CleanResult(dense, voxel_downsample(dense, self.compact_voxel),
                           len(cloud), len(cropped), int(np.count_nonzero(~keep)))
