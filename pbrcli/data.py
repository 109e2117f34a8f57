"""Plain data passed between layers: what the log readers produce and the stages consume.

Stamps are seconds of log time (the message header stamp, float). Arrays are
numpy; lengths in metres, pixels in the image's own coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PoseStamped:
    """Vehicle (body, FLU) pose in the world (local ENU) frame at stamp ``t``."""

    t: float
    position: FloatArray  # (3,) m
    orientation: FloatArray  # (4,) quaternion x, y, z, w
    frame_id: str = ""


@dataclass(frozen=True)
class GpsFix:
    """A GNSS fix (WGS84 degrees, altitude in metres)."""

    t: float
    latitude: float
    longitude: float
    altitude: float
    status: int = 0


@dataclass(frozen=True)
class RangeReading:
    """A rangefinder reading (``sensor_msgs/Range``): distance (m) along the sensor's axis at stamp ``t``.

    ``range`` follows REP 117: ``+inf`` no return within ``max_range``,
    ``-inf`` closer than ``min_range``; a reading outside ``[min_range,
    max_range]`` measures nothing.
    """

    t: float
    range: float
    min_range: float
    max_range: float
    frame_id: str = ""

    @property
    def valid(self) -> bool:
        """Whether the reading is a distance (finite and within the sensor's limits)."""
        return bool(np.isfinite(self.range) and self.min_range <= self.range <= self.max_range)


@dataclass(frozen=True)
class Transform:
    """A static or dynamic transform ``T_parent_child``."""

    t: float
    parent: str
    child: str
    translation: FloatArray  # (3,) m
    rotation: FloatArray  # (4,) quaternion x, y, z, w


@dataclass(frozen=True)
class Detections:
    """The boxes a detector reported on one image.

    ``boxes`` is (N, 4): xmin, ymin, xmax, ymax in pixels; ``scores`` (N,)
    in [0, 1]; ``labels`` the class names. ``t`` is the stamp of the image
    the boxes were found on (for darknet_ros: ``image_header.stamp``).
    """

    t: float
    boxes: FloatArray
    scores: FloatArray
    labels: tuple[str, ...] = ()
    frame_id: str = ""

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


@dataclass(frozen=True)
class Image:
    """A decoded image. Colour is (H, W, 3) uint8 RGB; depth is (H, W) float32 metres (NaN or 0 = no depth)."""

    t: float
    pixels: NDArray[np.generic]
    is_depth: bool = False
    frame_id: str = ""
    source_encoding: str = ""

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])


@dataclass(frozen=True)
class TopicRoles:
    """Which topic plays each role in a log (None where no topic does)."""

    pose: str | None = None
    camera_info: str | None = None
    color: str | None = None
    depth: str | None = None
    detections: str | None = None
    gps: str | None = None
    tf_static: str | None = None
    tf: str | None = None
    rangefinder: str | None = None
    reasons: dict[str, str] = field(default_factory=dict)
