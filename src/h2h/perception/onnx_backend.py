"""Top-down SimCC keypoint backend on ONNX Runtime, for RTMPose-style models (``"onnx_simcc"``).

Any exported model with one image input ``(1, 3, H, W)`` and two outputs, ``simcc_x`` of shape
``(1, N, s W)`` and ``simcc_y`` of shape ``(1, N, s H)`` (SimCC: one 1-D classification over
``s``-times-subdivided input columns and one over rows per keypoint), works: RTMPose body models
(``N = 17``, COCO order) and whole-body models such as RTMW or DWPose (``N = 133``,
COCO-WholeBody order, :mod:`h2h.perception.importers`). The layout follows from ``N``.

Weights are never downloaded: give the path of an ``.onnx`` file
(``PerceptionConfig(backend="onnx_simcc", backend_model="rtmpose-m.onnx")`` or
``h2h recover --backend onnx_simcc --backend-model rtmpose-m.onnx``). No such weights ship with
h2h or are reachable from this project's machines, so this backend is tested on a small ONNX
graph with the same interface (``tests/test_perception_onnx_backend.py``), not on RTMPose itself.

Per frame (the demonstrator ROI comes from the tracker, already padded by ``crop_scale``)::

    c, (w, h) = ROI centre and size x bbox_padding, widened to the model's aspect W / H
    A        = [[k, 0, W/2 - k c_x], [0, k, H/2 - k c_y]],  k = W / w   (image px -> input px)
    x_in     = (warpAffine(rgb, A) - mean) / std              (1, 3, H, W), RGB, float32
    i, j     = argmax simcc_x, argmax simcc_y                  per keypoint
    u, v     = A^-1 (i / s, j / s)                             full-image px
    score    = min(max simcc_x, max simcc_y)                   missing below ``min_score``

``mean`` / ``std`` default to RTMPose's ImageNet values in RGB order. Hands: a body-only model
has none, so the MediaPipe hand stage runs on wrist crops (as in the MediaPipe backends); with
a whole-body model the stage only fills a hand the model scored below ``min_score``. World
landmarks are not predicted (NaN), so the single-view monocular fallback of the recovery does
not apply to views detected with this backend. The backend makes no person segmentation, so
the perception pipeline masks with its selfie segmentation instead.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from h2h.artifacts import BODY_KEYPOINTS, KEYPOINT_NAMES, hand_slice
from h2h.errors import ConfigError, PerceptionError
from h2h.perception.backend import Box, Detection, empty_detection
from h2h.perception.importers import COCO_BODY, coco_wholebody_index
from h2h.perception.mediapipe_backend import HAND_INPUT_PX, HandStage

K = len(KEYPOINT_NAMES)
#: ImageNet mean / std in RGB order (RTMPose's data preprocessor).
RTMPOSE_MEAN_RGB = (123.675, 116.28, 103.53)
RTMPOSE_STD_RGB = (58.395, 57.12, 57.375)


def layout_index(num_keypoints: int) -> np.ndarray:
    """(K,) index into the model's N keypoints for each of our keypoints, -1 where it has none.

    ``N = 17``: COCO body (no mouth corners, no hands); ``N = 133``: COCO-WholeBody.
    """

    if num_keypoints == 133:
        return coco_wholebody_index()
    if num_keypoints == 17:
        out = np.full(K, -1, np.int64)
        for k, name in enumerate(BODY_KEYPOINTS):
            if name in COCO_BODY:
                out[k] = COCO_BODY.index(name)
        return out
    raise PerceptionError(
        f"SimCC model predicts {num_keypoints} keypoints; supported layouts are COCO body (17) and "
        "COCO-WholeBody (133)"
    )


def roi_affine(roi: Box, input_wh: tuple[int, int], padding: float = 1.0) -> np.ndarray:
    """(2, 3) affine ``A`` mapping full-image px to model-input px (see the module docstring)."""
    W, H = input_wh
    cx, cy = roi.center
    w, h = max(roi.width, 1.0) * padding, max(roi.height, 1.0) * padding
    if w / h > W / H:  # widen the short side to the model's aspect ratio (no distortion)
        h = w * H / W
    else:
        w = h * W / H
    k = W / w
    return np.array([[k, 0.0, 0.5 * W - k * cx], [0.0, k, 0.5 * H - k * cy]])


def decode_simcc(simcc_x: np.ndarray, simcc_y: np.ndarray,
                 split_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, s W), (N, s H) -> input-px locations (N, 2) and scores (N,) = min of the two maxima."""
    ix, iy = simcc_x.argmax(-1), simcc_y.argmax(-1)
    score = np.minimum(simcc_x.max(-1), simcc_y.max(-1))
    return np.stack([ix, iy], axis=-1) / split_ratio, score


class OnnxSimCCBackend:
    """RTMPose-style top-down keypoints from an ONNX file (see the module docstring).

    Args:
        model_path: the exported ``.onnx`` model.
        min_score: keypoints scoring below this are missing (confidence 0).
        bbox_padding: the tracker ROI is scaled by this before the crop (it is already padded).
        mean_rgb, std_rgb: input normalisation, per RGB channel.
        threads: ONNX Runtime intra-op threads (1: one per detection process).
        hand_refine: run the MediaPipe hand stage on wrist crops for hands the model lacks.
        hand_crop_scale, hand_input_px, hand_model_complexity, static: hand-stage options, as in
            :class:`h2h.perception.mediapipe_backend.MediaPipePoseBackend`.
    """

    name = "onnx_simcc"

    def __init__(
        self,
        model_path: str | Path | None = None,
        min_score: float = 0.3,
        bbox_padding: float = 1.0,
        mean_rgb: tuple[float, float, float] = RTMPOSE_MEAN_RGB,
        std_rgb: tuple[float, float, float] = RTMPOSE_STD_RGB,
        threads: int = 1,
        hand_refine: bool = True,
        hand_crop_scale: float = 1.6,
        hand_input_px: int = HAND_INPUT_PX,
        hand_model_complexity: int = 0,
        static: bool = False,
    ):
        if model_path is None:
            raise ConfigError(
                "the onnx_simcc backend needs the path of an exported SimCC model (e.g. RTMPose .onnx): "
                "PerceptionConfig(backend_model=...) or --backend-model; weights are never downloaded"
            )
        path = Path(model_path)
        if not path.is_file():
            raise ConfigError(f"SimCC model {path} not found; give the path of an exported .onnx file")
        try:
            import onnxruntime as ort
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ConfigError("the onnx_simcc backend needs onnxruntime: pip install 'h2h[onnx]'") from exc
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = max(1, int(threads))
        opts.inter_op_num_threads = 1
        try:
            self._session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise PerceptionError(f"cannot load SimCC model {path}: {exc}") from exc
        self._input, self.input_wh, self.split_ratio, n = self._check_interface(path)
        self._index = layout_index(n)
        self.num_model_keypoints = n
        self.min_score = min_score
        self.bbox_padding = bbox_padding
        self._mean = np.asarray(mean_rgb, np.float32)
        self._std = np.asarray(std_rgb, np.float32)
        self._hands = None
        if hand_refine:
            self._hands = HandStage(hand_crop_scale, hand_input_px, hand_model_complexity, static)
        self.timings: dict[str, float] = {"pose": 0.0, "hands": 0.0}  # accumulated seconds

    def _check_interface(self, path: Path) -> tuple[str, tuple[int, int], float, int]:
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        shape = list(inputs[0].shape) if len(inputs) == 1 else []
        if len(shape) != 4 or shape[1] != 3 or not all(isinstance(d, int) for d in shape[2:]):
            raise PerceptionError(
                f"SimCC model {path}: expected one input of shape (1, 3, H, W) with fixed H, W, got "
                f"{[(i.name, i.shape) for i in inputs]}"
            )
        H, W = int(shape[2]), int(shape[3])
        dims = [list(o.shape) for o in outputs]
        if len(dims) != 2 or any(len(d) != 3 for d in dims):
            raise PerceptionError(
                f"SimCC model {path}: expected two outputs simcc_x (1, N, sW) and simcc_y (1, N, sH), got "
                f"{[(o.name, o.shape) for o in outputs]}"
            )
        (_, n, lx), (_, n2, ly) = dims
        s = lx / W if isinstance(lx, int) else None
        if n != n2 or s is None or not isinstance(ly, int) or abs(ly / H - s) > 1e-9 or s < 1:
            raise PerceptionError(
                f"SimCC model {path}: outputs {dims} do not match its input {W}x{H} (need N equal and "
                "lengths s*W, s*H for one split ratio s >= 1)"
            )
        return inputs[0].name, (W, H), float(s), int(n)

    def detect(self, rgb: np.ndarray, roi: Box | None) -> Detection:
        import cv2

        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PerceptionError(f"expected an (H, W, 3) uint8 RGB frame, got {rgb.shape} {rgb.dtype}")
        Himg, Wimg = rgb.shape[:2]
        roi = Box(0.0, 0.0, float(Wimg), float(Himg)) if roi is None else roi
        t0 = time.perf_counter()
        A = roi_affine(roi, self.input_wh, self.bbox_padding)
        crop = cv2.warpAffine(rgb, A, self.input_wh, flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
        x = ((crop.astype(np.float32) - self._mean) / self._std).transpose(2, 0, 1)[None]  # (1, 3, H, W)
        simcc_x, simcc_y = self._session.run(None, {self._input: np.ascontiguousarray(x)})
        loc_in, score = decode_simcc(simcc_x[0], simcc_y[0], self.split_ratio)  # (N, 2), (N,)
        k = A[0, 0]
        loc = (loc_in - A[:, 2]) / k  # (N, 2) full-image px (A is a scaled translation)
        self.timings["pose"] += time.perf_counter() - t0
        ok_model = score >= self.min_score
        if not ok_model.any():
            return empty_detection(K)
        uv = np.full((K, 2), np.nan, np.float32)
        conf = np.zeros(K, np.float32)
        have = self._index >= 0
        src = self._index[have]
        good = ok_model[src]
        rows = np.flatnonzero(have)[good]
        uv[rows] = loc[src[good]]
        conf[rows] = np.clip(score[src[good]], 0.0, 1.0)
        scores = []
        for side in ("left", "right"):  # a hand counts when >= 15 of its 21 keypoints scored
            sl = hand_slice(side)
            found = int((conf[sl] > 0).sum()) >= 15
            scores.append(float(conf[sl][conf[sl] > 0].mean()) if found else 0.0)
            if not found:
                uv[sl], conf[sl] = np.nan, 0.0
        seen = loc[ok_model]
        box = np.array([*seen.min(0), *seen.max(0)], np.float32)
        world = np.full((K, 3), np.nan, np.float32)
        det = Detection(uv, conf, world, True, (scores[0], scores[1]), box, None)
        if self._hands is not None and min(scores) <= 0.0:
            t0 = time.perf_counter()
            det = self._hands.detect(rgb, det)
            self.timings["hands"] += time.perf_counter() - t0
        return det

    def reset(self) -> None:
        """No temporal state: every frame is detected from its ROI alone."""

    def close(self) -> None:
        if self._hands is not None:
            self._hands.close()
