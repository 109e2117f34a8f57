"""The ONNX detector on tiny models whose output is a known constant tensor.

The models are built here with the ``onnx`` package (a test-only dependency):
``output = const + 0 * mean(images)``, so that the decoding, the letterbox
mapping, the confidence threshold and the per-class NMS are checked exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from pbrcli.data import Image
from pbrcli.perception.detector import DetectorError, OnnxDetector, letterbox_params, resolve_layout


def constant_model(path: Path, const: np.ndarray, input_hw: tuple[int, int] = (64, 64)) -> Path:
    """An ONNX model taking (1, 3, H, W) images whose output is always ``const``."""
    const = const.astype(np.float32)
    x = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, *input_hw])
    y = helper.make_tensor_value_info("output", TensorProto.FLOAT, list(const.shape))
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["z", "c"], ["output"]),
    ]
    inits = [numpy_helper.from_array(np.zeros(1, np.float32), "zero"), numpy_helper.from_array(const, "c")]
    model = helper.make_model(helper.make_graph(nodes, "const", [x], [y], initializer=inits),
                              opset_imports=[helper.make_opsetid("", 13)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


# Candidates in 64 x 64 input pixels: cx, cy, w, h, objectness, p(pbr), p(other).
CANDIDATES = np.array([
    [16, 32, 8, 16, 0.9, 0.9, 0.1],   # A: pbr 0.81
    [17, 32, 8, 16, 0.8, 0.8, 0.1],   # B: pbr 0.64, IoU 0.78 with A: suppressed
    [16, 32, 8, 16, 0.9, 0.1, 0.7],   # C: same box as A, class other 0.63: kept (NMS per class)
    [40, 20, 6, 6, 0.2, 0.5, 0.1],    # D: 0.10 < 0.25: dropped
    [48, 30, 10, 10, 1.0, 0.5, 0.2],  # E: pbr 0.5, elsewhere
])
# A 128 x 64 image letterboxed into 64 x 64: g = 0.5, pad_y = 16.
EXPECTED_BOXES = np.array([[24, 16, 40, 48], [24, 16, 40, 48], [86, 18, 106, 38]], dtype=np.float64)


def image() -> np.ndarray:
    return np.zeros((64, 128, 3), np.uint8)


def test_letterbox_params() -> None:
    assert letterbox_params(128, 64, 64, 64) == (0.5, 64, 32, 0, 16)
    assert letterbox_params(640, 480, 640, 640) == (1.0, 640, 480, 0, 80)


def test_v5_layout_decoding_threshold_and_per_class_nms(tmp_path: Path) -> None:
    model = constant_model(tmp_path / "v5.onnx", CANDIDATES[None])
    det = OnnxDetector(model, conf_threshold=0.25, nms_threshold=0.45, input_size=64,
                       layout="v5", class_names=("pbr", "other"))
    out = det.detect(image(), t=12.5)
    assert out.t == 12.5
    np.testing.assert_allclose(out.boxes, EXPECTED_BOXES, atol=1e-4)
    np.testing.assert_allclose(out.scores, [0.81, 0.63, 0.5], atol=1e-6)
    assert out.labels == ("pbr", "other", "pbr")


def test_v8_layout_has_no_objectness(tmp_path: Path) -> None:
    v8 = np.delete(CANDIDATES, 4, axis=1).T[None]  # (1, 4 + C, N)
    det = OnnxDetector(constant_model(tmp_path / "v8.onnx", v8), 0.25, 0.45, 64, layout="v8")
    out = det.detect(image())
    # Scores are max p_c: A 0.9, B 0.8 (suppressed by A), C 0.7, D 0.5, E 0.5.
    np.testing.assert_allclose(out.scores, [0.9, 0.7, 0.5, 0.5], atol=1e-6)
    d_box = [(37 - 0) / 0.5, (17 - 16) / 0.5, 43 / 0.5, (23 - 16) / 0.5]
    got = {tuple(np.round(b, 3)) for b in out.boxes.tolist()}
    assert got == {tuple(b) for b in EXPECTED_BOXES.tolist()} | {tuple(d_box)}
    assert out.labels[:2] == ("0", "1")


def test_boxes_are_clipped_to_the_image(tmp_path: Path) -> None:
    # Input box x -3..7, y 15..25; in the image x -6..14, y (15 - 16) / 0.5 = -2 .. 18.
    cand = np.array([[[2, 20, 10, 10, 1.0, 1.0]]])
    det = OnnxDetector(constant_model(tmp_path / "c.onnx", cand), 0.25, 0.45, 64, layout="v5")
    out = det.detect(image())
    np.testing.assert_allclose(out.boxes, [[0.0, 0.0, 14.0, 18.0]], atol=1e-4)


def test_step_takes_an_image_and_keeps_its_stamp(tmp_path: Path) -> None:
    det = OnnxDetector(constant_model(tmp_path / "v5.onnx", CANDIDATES[None]), 0.25, 0.45, 64, layout="v5")
    out = det.step(Image(t=3.25, pixels=image()))
    assert out.t == 3.25 and len(out) == 3


def test_auto_layout_from_realistic_shapes() -> None:
    assert resolve_layout((1, 25200, 85), "auto") == "v5"
    assert resolve_layout((1, 84, 8400), "auto") == "v8"
    assert resolve_layout((1, 5, 8400), "auto") == "v8"  # one class
    with pytest.raises(ValueError):
        resolve_layout((1, 8400, 5), "v5")


def test_auto_layout_on_a_model(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    many = np.zeros((1, 6, 200), np.float32)  # v8, 2 classes, 200 candidates, all below threshold
    many[0, :4] = rng.uniform(5, 60, (4, 200))
    det = OnnxDetector(constant_model(tmp_path / "a.onnx", many), 0.25, 0.45, 64)
    assert det.layout == "v8" and len(det.detect(image())) == 0


@pytest.mark.parametrize("shape", [(1, 10), (1, 125, 13, 13), (1, 3, 4), (2, 100, 6)])
def test_non_detector_output_is_refused_naming_file_and_shape(tmp_path: Path, shape: tuple[int, ...]) -> None:
    model = constant_model(tmp_path / "classifier.onnx", np.zeros(shape))
    with pytest.raises(DetectorError) as err:
        OnnxDetector(model, input_size=64)
    msg = str(err.value)
    assert str(model) in msg and str(shape) in msg


def test_missing_or_garbage_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DetectorError, match="no such"):
        OnnxDetector(tmp_path / "none.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a protobuf")
    with pytest.raises(DetectorError) as err:
        OnnxDetector(junk, input_size=64)
    assert str(junk) in str(err.value)


def test_wrong_class_names_count_is_refused(tmp_path: Path) -> None:
    model = constant_model(tmp_path / "v5.onnx", CANDIDATES[None])
    with pytest.raises(DetectorError, match="class names"):
        OnnxDetector(model, input_size=64, layout="v5", class_names=("pbr",))
