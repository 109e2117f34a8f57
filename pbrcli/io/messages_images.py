"""Image conversions: ``sensor_msgs/Image``, ``CompressedImage`` and ``compressedDepth`` to numpy.

Colour comes out as (H, W, 3) uint8 RGB; depth as (H, W) float32 metres, 0
(or NaN) where there is no depth. Raw images honour ``step`` (row padding)
and ``is_bigendian``; the pixel buffer is viewed, not copied, where the
layout allows (rgb8 without padding), because replay converts every frame.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from pbrcli.data import Image
from pbrcli.errors import BadMessage

# encoding -> (channels, numpy dtype, is_depth)
_RAW: dict[str, tuple[int, str, bool]] = {
    "rgb8": (3, "u1", False), "bgr8": (3, "u1", False), "rgba8": (4, "u1", False),
    "bgra8": (4, "u1", False), "mono8": (1, "u1", False), "8uc1": (1, "u1", False),
    "8uc3": (3, "u1", False), "16uc1": (1, "u2", True), "mono16": (1, "u2", True),
    "32fc1": (1, "f4", True),
}
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def stamp_of(header: Any) -> float:
    """A header's stamp in seconds (ROS 1 ``secs/nsecs`` and ROS 2 ``sec/nanosec`` spellings)."""
    st = header.stamp
    sec: Any = getattr(st, "sec", None)
    nsec: Any = getattr(st, "nanosec", None)
    if sec is None:
        sec = getattr(st, "secs", 0)
    if nsec is None:
        nsec = getattr(st, "nsecs", 0)
    return float(sec) + float(nsec) * 1e-9


def frame_of(header: Any) -> str:
    """A header's frame id without the leading ``/`` ROS 1 allowed."""
    return str(getattr(header, "frame_id", "")).lstrip("/")


def to_image(msg: Any, msgtype: str) -> Image:
    """Decode ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` into an :class:`Image`.

    Raw encodings: rgb8, bgr8, rgba8, bgra8, mono8 (colour, replicated to 3
    channels), 16UC1 / mono16 (depth in millimetres -> float32 metres), 32FC1
    (depth in metres). Compressed: JPEG or PNG (through ``cv2.imdecode``) and
    ``compressedDepth`` (see :func:`decode_compressed_depth`). Raises
    BadMessage for an unknown encoding, a buffer too short for
    ``height * step``, or undecodable compressed bytes.
    """
    kind = msgtype.split("/")[-1]
    try:
        header = msg.header
        if kind == "CompressedImage":
            return _compressed(msg, stamp_of(header), frame_of(header))
        if kind == "Image":
            return _raw(msg, stamp_of(header), frame_of(header))
    except AttributeError as exc:
        raise BadMessage(f"{msgtype}: missing field ({exc})") from None
    raise BadMessage(f"{msgtype} is not an image type")


def _raw(msg: Any, t: float, frame: str) -> Image:
    enc = str(msg.encoding)
    spec = _RAW.get(enc.lower())
    if spec is None:
        raise BadMessage(f"image: unsupported encoding {enc!r}")
    channels, code, is_depth = spec
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = int(code[1])
    row = w * channels * itemsize
    buf = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < row or buf.size < h * step:
        raise BadMessage(f"image: {w}x{h} {enc} with step {step} does not fit {buf.size} bytes")
    rows = buf[: h * step].reshape(h, step)
    if step != row:
        rows = rows[:, :row]  # row padding
    dtype = np.dtype(code).newbyteorder(">" if msg.is_bigendian else "<") if itemsize > 1 else np.dtype("u1")
    if step != row and itemsize > 1:
        rows = np.ascontiguousarray(rows)
    pix = rows.view(dtype).reshape(h, w, channels) if channels > 1 else rows.view(dtype).reshape(h, w)
    if is_depth:
        depth = pix.astype(np.float32)
        if code == "u2":
            depth *= np.float32(0.001)
        return Image(t=t, pixels=depth, is_depth=True, frame_id=frame, source_encoding=enc)
    return Image(t=t, pixels=_to_rgb(pix, enc.lower()), frame_id=frame, source_encoding=enc)


def _to_rgb(pix: np.ndarray, enc: str) -> np.ndarray:
    if pix.ndim == 2:
        return np.repeat(pix[:, :, None], 3, axis=2)
    if enc.startswith("bgr") or pix.shape[2] == 4 and enc == "bgra8":
        return np.ascontiguousarray(pix[:, :, 2::-1])
    return pix[:, :, :3]


def decode_compressed_depth(data: bytes | np.ndarray, fmt: str) -> np.ndarray:
    """Depth (float32 m) from image_transport's ``compressedDepth`` payload.

    The payload is a 12-byte header (int32 compression format, float32
    ``depth_quant_a``, ``depth_quant_b``) followed by a PNG (older publishers
    wrote the PNG alone). For 16UC1 the PNG holds the depth in mm. For 32FC1
    it holds quantised inverse depth ``q = a / d + b``, so ``d = a / (q - b)``
    for ``q > 0`` (0 means no depth).
    """
    raw = bytes(data) if not isinstance(data, bytes) else data
    if raw.startswith(_PNG_MAGIC):
        png, a, b = raw, 0.0, 0.0
    elif len(raw) > 12 and raw[12:20] == _PNG_MAGIC:
        _fmt, a, b = struct.unpack("<iff", raw[:12])
        png = raw[12:]
    else:
        raise BadMessage("compressedDepth: no PNG after the 12-byte header")
    img = _imdecode(np.frombuffer(png, dtype=np.uint8))
    if img is None or img.ndim != 2:
        raise BadMessage("compressedDepth: the PNG does not decode to a single-channel image")
    if "32fc1" in fmt.lower():
        q = img.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(q > 0, np.float32(a) / (q - np.float32(b)), np.float32(0.0))
        return np.asarray(depth, dtype=np.float32)
    return img.astype(np.float32) * np.float32(0.001)


def _imdecode(data: np.ndarray) -> np.ndarray | None:
    """cv2.imdecode, or None for bytes it cannot decode (OpenCV raises on an empty buffer)."""
    import cv2

    if data.size == 0:
        return None
    try:
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error:
        return None
    return None if img is None else np.asarray(img)


def _compressed(msg: Any, t: float, frame: str) -> Image:
    fmt = str(msg.format)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if "compresseddepth" in fmt.lower():
        depth = decode_compressed_depth(data.tobytes(), fmt)
        return Image(t=t, pixels=depth, is_depth=True, frame_id=frame, source_encoding=fmt)
    img = _imdecode(data)
    if img is None:
        raise BadMessage(f"compressed image ({fmt!r}) does not decode")
    if img.dtype == np.uint16 and img.ndim == 2:
        return Image(t=t, pixels=img.astype(np.float32) * np.float32(0.001), is_depth=True,
                     frame_id=frame, source_encoding=fmt)
    if img.dtype != np.uint8:
        img = (img / 257).astype(np.uint8) if img.dtype == np.uint16 else img.astype(np.uint8)
    if img.ndim == 2:
        rgb = np.repeat(img[:, :, None], 3, axis=2)
    else:
        rgb = np.ascontiguousarray(img[:, :, 2::-1])  # OpenCV decodes to BGR(A)
    return Image(t=t, pixels=rgb, frame_id=frame, source_encoding=fmt)
