"""A YOLO-style ONNX object detector run through OpenCV's dnn module.

The image is letterboxed into the network's square (or W x H) input: scaled by
``g = min(W_in / w, H_in / h)``, centred, padded with grey (114), and given to
the network as RGB in [0, 1], NCHW. The single output tensor is decoded in one
of the two layouts exported YOLO models use:

* ``"v5"``: (1, N, 5 + C), rows ``cx, cy, w, h, objectness, p_1 .. p_C``
  (YOLOv5, v7 and others with an objectness column); score
  ``objectness * max_c p_c``.
* ``"v8"``: (1, 4 + C, N), columns ``cx, cy, w, h, p_1 .. p_C`` (YOLOv8,
  v11: no objectness); score ``max_c p_c``.

Box coordinates are in input pixels; they are mapped back to the image by
``x = (x_in - pad_x) / g`` and clipped to it. Candidates with a score below
the confidence threshold are dropped, then non-maximum suppression is applied
per class (``cv2.dnn.NMSBoxesBatched``). Raw grid outputs such as YOLOv2's
(1, A (5 + C), S, S) are not supported and are refused at load.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from pbrcli.data import Detections, Image
from pbrcli.errors import PbrmapError

FloatArray = NDArray[np.float64]
Layout = Literal["auto", "v5", "v8"]

_PAD_VALUE = 114


class DetectorError(PbrmapError):
    """An ONNX file that cannot be loaded or is not a detector of a supported output shape."""


def letterbox_params(width: int, height: int, input_w: int, input_h: int) -> tuple[float, int, int, int, int]:
    """Scale and placement of a ``width x height`` image letterboxed into ``input_w x input_h``.

    Returns ``(g, new_w, new_h, pad_x, pad_y)``: the image is resized by
    ``g = min(input_w / width, input_h / height)`` to ``new_w x new_h`` px and
    placed with its top-left corner at ``(pad_x, pad_y)``, centred.
    """
    g = min(input_w / width, input_h / height)
    new_w = min(input_w, max(1, int(round(width * g))))
    new_h = min(input_h, max(1, int(round(height * g))))
    return g, new_w, new_h, (input_w - new_w) // 2, (input_h - new_h) // 2


def resolve_layout(shape: tuple[int, ...], layout: Layout) -> Literal["v5", "v8"]:
    """Which decoding an output of ``shape`` gets, or why it cannot be decoded.

    ``"auto"`` takes the longer of the two last axes as the candidate axis:
    (1, N, K) with N >= K is "v5", (1, K, N) with N > K is "v8" (real models
    have thousands of candidates and tens of channels). Raises ``ValueError``
    for any shape that is not (1, A, B) with enough channels.
    """
    if len(shape) != 3 or shape[0] != 1:
        raise ValueError(f"output shape {shape} is not (1, N, 5+C) or (1, 4+C, N)")
    if layout == "auto":
        layout = "v5" if shape[1] >= shape[2] else "v8"
    channels = shape[2] if layout == "v5" else shape[1]
    need = 6 if layout == "v5" else 5
    if channels < need:
        raise ValueError(f"output shape {shape} has {channels} channels per candidate; "
                         f"layout {layout} needs at least {need}")
    return layout


def decode(output: NDArray[np.floating], layout: Literal["v5", "v8"]) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
    """Decode a YOLO output tensor into corner boxes (input px), scores and class ids.

    Parameters
    ----------
    output : (1, N, 5 + C) for "v5" or (1, 4 + C, N) for "v8"
    layout : "v5" or "v8"

    Returns
    -------
    boxes : (N, 4) float64, ``xmin, ymin, xmax, ymax`` in input pixels
    scores : (N,) float64, ``objectness * max p_c`` (v5) or ``max p_c`` (v8)
    classes : (N,) int64, ``argmax p_c``
    """
    rows = np.asarray(output[0], dtype=np.float64)
    if layout == "v8":
        rows = rows.T
        probs = rows[:, 4:]
        objectness = None
    else:
        probs = rows[:, 5:]
        objectness = rows[:, 4]
    classes = np.argmax(probs, axis=1).astype(np.int64)
    scores = probs[np.arange(rows.shape[0]), classes]
    if objectness is not None:
        scores = scores * objectness
    half = rows[:, 2:4] / 2.0
    boxes = np.hstack((rows[:, 0:2] - half, rows[:, 0:2] + half))
    return boxes, scores, classes


class OnnxDetector:
    """A YOLO-style ONNX detector: RGB image in, :class:`~pbrcli.data.Detections` out.

    Parameters
    ----------
    model_path : path of the ``.onnx`` file
    conf_threshold : float
        Candidates scoring below this are dropped (score in [0, 1]).
    nms_threshold : float
        Non-maximum suppression IoU threshold (per class).
    input_size : int or (width, height)
        The network's input size in pixels.
    layout : "auto", "v5" or "v8"
        Output layout (see the module docstring); "auto" decides from the shape.
    class_names : names of the classes, for ``Detections.labels`` (default: the class index).

    Raises
    ------
    DetectorError
        When the file is missing, not a loadable ONNX network, or its output is
        not of a supported detector shape (checked with one forward pass on a
        blank input).
    """

    def __init__(
        self,
        model_path: str | Path,
        conf_threshold: float = 0.25,
        nms_threshold: float = 0.45,
        input_size: int | tuple[int, int] = 640,
        layout: Layout = "auto",
        class_names: Sequence[str] | None = None,
    ) -> None:
        self.path = Path(model_path)
        if not self.path.is_file():
            raise DetectorError("no such ONNX model file", self.path)
        w, h = (input_size, input_size) if isinstance(input_size, int) else input_size
        if w < 1 or h < 1:
            raise ValueError(f"input size must be positive, got {input_size}")
        self.input_w, self.input_h = int(w), int(h)
        self.conf_threshold = float(conf_threshold)
        self.nms_threshold = float(nms_threshold)
        self.class_names = tuple(class_names) if class_names is not None else None
        try:
            self._net = cv2.dnn.readNetFromONNX(str(self.path))
        except cv2.error as exc:
            raise DetectorError(f"not a loadable ONNX network ({_short(exc)})", self.path) from exc
        probe = self._forward(np.full((self.input_h, self.input_w, 3), _PAD_VALUE, np.uint8))
        try:
            self.layout = resolve_layout(tuple(int(s) for s in probe.shape), layout)
        except ValueError as exc:
            raise DetectorError(f"not a YOLO detector: {exc}", self.path) from exc
        if self.class_names is not None:
            n_classes = probe.shape[2] - 5 if self.layout == "v5" else probe.shape[1] - 4
            if len(self.class_names) != n_classes:
                raise DetectorError(f"{len(self.class_names)} class names given, the model has "
                                    f"{n_classes} classes", self.path)

    def _forward(self, letterboxed: NDArray[np.uint8]) -> NDArray[np.floating]:
        blob = cv2.dnn.blobFromImage(letterboxed, scalefactor=1.0 / 255.0, swapRB=False)
        try:
            self._net.setInput(blob)
            out = self._net.forward()
        except cv2.error as exc:
            raise DetectorError(f"forward pass failed with input {self.input_w}x{self.input_h} "
                                f"({_short(exc)})", self.path) from exc
        return np.asarray(out)

    def detect(self, rgb: NDArray[np.uint8], t: float = 0.0) -> Detections:
        """Detect objects in an RGB image (H, W, 3) uint8; ``t`` is the image stamp (s)."""
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) RGB image, got shape {rgb.shape}")
        height, width = rgb.shape[:2]
        g, new_w, new_h, pad_x, pad_y = letterbox_params(width, height, self.input_w, self.input_h)
        canvas = np.full((self.input_h, self.input_w, 3), _PAD_VALUE, np.uint8)
        interp = cv2.INTER_AREA if g < 1.0 else cv2.INTER_LINEAR
        canvas[pad_y : pad_y + new_h, pad_x : pad_x + new_w] = cv2.resize(
            np.ascontiguousarray(rgb), (new_w, new_h), interpolation=interp)
        boxes, scores, classes = decode(self._forward(canvas), self.layout)

        keep = scores >= self.conf_threshold
        boxes, scores, classes = boxes[keep], scores[keep], classes[keep]
        boxes -= (pad_x, pad_y, pad_x, pad_y)
        boxes /= g
        np.clip(boxes, 0.0, (width, height, width, height), out=boxes)
        if boxes.shape[0]:
            xywh = np.hstack((boxes[:, 0:2], boxes[:, 2:4] - boxes[:, 0:2]))
            idx = cv2.dnn.NMSBoxesBatched(xywh.tolist(), scores.tolist(), classes.tolist(),
                                          self.conf_threshold, self.nms_threshold)
            order = np.asarray(idx, dtype=np.int64).reshape(-1)
            # Highest score first, whatever order OpenCV returns.
            order = order[np.argsort(-scores[order], kind="stable")]
            boxes, scores, classes = boxes[order], scores[order], classes[order]
        names = self.class_names
        labels = tuple(names[c] if names is not None else str(c) for c in classes.tolist())
        return Detections(t=t, boxes=boxes, scores=scores, labels=labels)

    def step(self, image: Image) -> Detections:
        """Detect objects in a decoded colour :class:`~pbrcli.data.Image` (stamp carried over)."""
        if image.is_depth:
            raise ValueError("the detector needs a colour image, got a depth image")
        return self.detect(np.asarray(image.pixels, dtype=np.uint8), t=image.t)


def _short(exc: Exception) -> str:
    """The last line of an OpenCV error, which carries its message."""
    lines = str(exc).strip().splitlines()
    text = lines[-1].strip() if lines else type(exc).__name__
    # "OpenCV(x) file:line: error: (-210:...) message in function 'f'" -> the message.
    if "error: " in text:
        text = text.split("error: ", 1)[1]
    return text.split(" in function ", 1)[0]
