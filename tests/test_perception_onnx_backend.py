"""The ONNX SimCC backend on a small ONNX graph with RTMPose's interface (no RTMPose weights here).

The test model "finds" the brightest spot: simcc_x = softmax over the (2x subdivided) column sums
of the normalised image, simcc_y the same over rows, for every one of N keypoints. So every
keypoint must decode to the spot's full-image position, through the real crop, normalisation,
ONNX Runtime session, SimCC decoding and inverse affine.
"""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from h2h.artifacts import KEYPOINT_NAMES, hand_slice  # noqa: E402
from h2h.errors import ConfigError, PerceptionError  # noqa: E402
from h2h.perception.backend import Box  # noqa: E402
from h2h.perception.config import PerceptionConfig  # noqa: E402
from h2h.perception.onnx_backend import decode_simcc, roi_affine  # noqa: E402
from h2h.perception.registry import make_backend  # noqa: E402

W_IN, H_IN = 192, 256


def _spot_model(path, n: int, split: int = 2, wrong_y: bool = False) -> str:
    from onnx import TensorProto, helper, numpy_helper

    def up(length: int) -> np.ndarray:  # (L, split L): each input px -> `split` equal bins
        m = np.zeros((length, split * length), np.float32)
        for i in range(length):
            m[i, split * i:split * (i + 1)] = 1.0
        return m

    ly = H_IN + 1 if wrong_y else H_IN
    inits = [
        numpy_helper.from_array(np.array([2], np.int64), "ax2"),
        numpy_helper.from_array(np.array([3], np.int64), "ax3"),
        numpy_helper.from_array(np.array([1, 1, W_IN], np.int64), "shape_x"),
        numpy_helper.from_array(np.array([1, 1, H_IN], np.int64), "shape_y"),
        numpy_helper.from_array(up(W_IN), "up_x"),
        numpy_helper.from_array(np.zeros((H_IN, split * ly), np.float32) if wrong_y else up(H_IN), "up_y"),
        numpy_helper.from_array(np.array([1, n, split * W_IN], np.int64), "out_x"),
        numpy_helper.from_array(np.array([1, n, split * ly], np.int64), "out_y"),
        numpy_helper.from_array(np.array(10.0, np.float32), "gain"),
    ]
    nodes = [
        helper.make_node("ReduceMean", ["input"], ["gray"], axes=[1], keepdims=1),  # (1, 1, H, W)
        helper.make_node("ReduceSum", ["gray", "ax2"], ["cols"], keepdims=1),  # (1, 1, 1, W)
        helper.make_node("Reshape", ["cols", "shape_x"], ["cols3"]),
        helper.make_node("MatMul", ["cols3", "up_x"], ["cols_up"]),  # (1, 1, 2W)
        helper.make_node("Mul", ["cols_up", "gain"], ["cols_hot"]),
        helper.make_node("Softmax", ["cols_hot"], ["px"], axis=-1),
        helper.make_node("Expand", ["px", "out_x"], ["simcc_x"]),  # (1, N, 2W)
        helper.make_node("ReduceSum", ["gray", "ax3"], ["rows"], keepdims=1),  # (1, 1, H, 1)
        helper.make_node("Reshape", ["rows", "shape_y"], ["rows3"]),
        helper.make_node("MatMul", ["rows3", "up_y"], ["rows_up"]),
        helper.make_node("Mul", ["rows_up", "gain"], ["rows_hot"]),
        helper.make_node("Softmax", ["rows_hot"], ["py"], axis=-1),
        helper.make_node("Expand", ["py", "out_y"], ["simcc_y"]),
    ]
    graph = helper.make_graph(
        nodes, "spot", [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, H_IN, W_IN])],
        [helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [1, n, split * W_IN]),
         helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, [1, n, split * ly])],
        initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)


def _frame(u: int, v: int, half: int = 0, w: int = 640, h: int = 480) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[v - half:v + half + 1, u - half:u + half + 1] = 255  # white square centred at (u, v)
    return img


@pytest.mark.parametrize("n", [17, 133])
def test_every_keypoint_decodes_to_the_spot(tmp_path, n):
    model = _spot_model(tmp_path / "spot.onnx", n)
    be = make_backend("onnx_simcc", model_path=model, hand_refine=False)
    try:
        assert be.input_wh == (W_IN, H_IN) and be.split_ratio == 2.0 and be.num_model_keypoints == n
        # (ROI, spot half-size, tolerance px): 1 and 2 image px per input px
        cases = [(Box(200.0, 100.0, 392.0, 356.0), 0, 0.01), (Box(100.0, 0.0, 484.0, 512.0), 1, 2.0)]
        for roi, half, tol in cases:
            for u, v in [(300, 200), (372, 118)]:  # on the 2x sampling grid too
                det = be.detect(_frame(u, v, half), roi)
                assert det.found and det.world_landmarks_m.shape == (len(KEYPOINT_NAMES), 3)
                ok = det.confidence > 0
                assert np.abs(det.uv_px[ok] - [u, v]).max() <= tol, det.uv_px[ok][:3]
            names_ok = {KEYPOINT_NAMES[k] for k in np.flatnonzero(ok)}
            assert {"left_elbow", "right_wrist", "nose"} <= names_ok
            if n == 17:  # COCO body: no mouth corners, no hands
                assert "mouth_left" not in names_ok and det.hand_scores == (0.0, 0.0)
                assert np.isnan(det.uv_px[hand_slice("left")]).all()
            else:
                assert "mouth_left" in names_ok and min(det.hand_scores) > 0
        assert be.timings["pose"] > 0
    finally:
        be.close()


def test_low_scores_are_missing_not_guessed(tmp_path):
    be = make_backend("onnx_simcc", model_path=_spot_model(tmp_path / "spot.onnx", 17), hand_refine=False,
                      min_score=0.9)  # a 2x-subdivided softmax peaks at <= 0.5
    try:
        det = be.detect(_frame(300, 200), Box(200.0, 60.0, 440.0, 420.0))
        assert not det.found and (det.confidence == 0).all() and np.isnan(det.uv_px).all()
    finally:
        be.close()


def test_affine_and_decode_maths():
    A = roi_affine(Box(100.0, 50.0, 300.0, 250.0), (192, 256))  # a square ROI is widened to 3:4 in height
    # the ROI centre maps to the input centre, and the scale keeps the aspect ratio
    assert A @ np.array([200.0, 150.0, 1.0]) == pytest.approx([96.0, 128.0])
    assert A[0, 0] == A[1, 1] == pytest.approx(192 / 200.0)
    sx = np.zeros((2, 384))
    sy = np.zeros((2, 512))
    sx[0, 10], sy[0, 20], sx[1, 383], sy[1, 0] = 0.8, 0.6, 0.4, 0.9
    loc, score = decode_simcc(sx, sy, 2.0)
    assert loc.tolist() == [[5.0, 10.0], [191.5, 0.0]] and score.tolist() == [0.6, 0.4]


def test_bad_models_and_configs_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="backend_model"):
        PerceptionConfig(backend="onnx_simcc")
    with pytest.raises(ConfigError, match="not found"):
        make_backend("onnx_simcc", model_path=tmp_path / "missing.onnx")
    bad = _spot_model(tmp_path / "bad.onnx", 17, wrong_y=True)
    with pytest.raises(PerceptionError, match="do not match its input"):
        make_backend("onnx_simcc", model_path=bad, hand_refine=False)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(PerceptionError, match="cannot load"):
        make_backend("onnx_simcc", model_path=junk, hand_refine=False)
    # the pipeline passes its options through to the backend
    from h2h.perception.registry import backend_options

    cfg = PerceptionConfig(backend="onnx_simcc", backend_model="m.onnx", min_visibility=0.4)
    opts = backend_options(cfg)
    assert opts["model_path"] == "m.onnx" and opts["min_score"] == 0.4 and "segmentation" not in opts
