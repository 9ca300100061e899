"""The keypoint-backend registry: backend name -> class, and the options each takes from the config.

Adding a detector: write a class with the :class:`h2h.perception.backend.KeypointBackend`
methods, add it to :data:`BACKENDS`, and its options to :func:`backend_options`. The heavy
third-party libraries (MediaPipe, ONNX Runtime) are imported when a backend is built.
"""

from __future__ import annotations

from collections.abc import Callable

from h2h.errors import UnknownNameError
from h2h.perception.backend import KeypointBackend
from h2h.perception.mediapipe_backend import MediaPipeHolisticBackend, MediaPipePoseBackend
from h2h.perception.onnx_backend import OnnxSimCCBackend

#: Registered backends: name -> factory(**options).
BACKENDS: dict[str, Callable[..., KeypointBackend]] = {
    "mediapipe_holistic": MediaPipeHolisticBackend,
    "mediapipe_pose": MediaPipePoseBackend,
    "onnx_simcc": OnnxSimCCBackend,
}


def make_backend(name: str, **options) -> KeypointBackend:
    """Build a registered backend by name; unknown name -> :class:`UnknownNameError`."""
    if name not in BACKENDS:
        raise UnknownNameError("keypoint backend", name, BACKENDS)
    return BACKENDS[name](**options)


def backend_options(cfg) -> dict:
    """The constructor options of ``cfg.backend`` taken from a :class:`PerceptionConfig` ``cfg``."""
    hands = dict(
        hand_refine=cfg.hand_refine,
        hand_crop_scale=cfg.hand_crop_scale,
        hand_input_px=cfg.hand_input_px,
        hand_model_complexity=cfg.hand_model_complexity,
        static=cfg.static,
    )
    if cfg.backend == "onnx_simcc":
        return dict(hands, model_path=cfg.backend_model, min_score=cfg.min_visibility)
    if cfg.backend.startswith("mediapipe"):
        return dict(hands, pose_input_max_px=cfg.pose_input_max_px, min_visibility=cfg.min_visibility,
                    segmentation=cfg.mask and cfg.mask_source == "pose",
                    model_complexity=cfg.pose_model_complexity)
    return {}
