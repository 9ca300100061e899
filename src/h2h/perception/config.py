"""Options of the per-view perception pipeline (:func:`h2h.perception.detect.detect_view`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from h2h.errors import ConfigError, PerceptionError, UnknownNameError
from h2h.perception.mediapipe_backend import HAND_INPUT_PX
from h2h.perception.pose_models import require_pose_model
from h2h.perception.registry import BACKENDS

#: Person-mask sources -> (default threshold, default dilation as a fraction of the box height).
MASK_SOURCES: dict[str, tuple[float, float]] = {"pose": (0.5, 0.04), "selfie": (0.1, 0.12)}

Frame = tuple[int, float, np.ndarray]  # (frame_index, timestamp_s, rgb (H, W, 3) uint8)


@dataclass(frozen=True)
class PerceptionConfig:
    """Options of :func:`detect_view` (frozen and picklable).

    Attributes:
        subject: ``"body"`` (track the demonstrator, body + hands) or ``"hands"`` (close-range
            hands-only captures: MediaPipe Hands on whole frames, no body;
            :mod:`h2h.perception.hands_only`).
        backend: registered keypoint backend (:data:`h2h.perception.registry.BACKENDS`).
        backend_model: model file of a backend that loads one (``"onnx_simcc"``: an exported
            RTMPose-style ``.onnx``, :mod:`h2h.perception.onnx_backend`); None for MediaPipe.
        pose_input_max_px: the demonstrator crop is downscaled so its longer side is at most
            this many pixels before the body model sees it (speed; MediaPipe works at 256 px).
        crop_scale: the detector crop is the demonstrator box scaled by this about its centre.
        hand_refine: run the hand model on a high-resolution crop around each pose wrist.
        hand_crop_scale: wrist-crop side = this x the pose forearm length (elbow-wrist), px.
        hand_input_px: wrist crops are resized to this side before the hand model.
        mask: reject keypoints outside a person mask of the demonstrator.
        mask_source: ``"pose"``: the body model's own person segmentation of the crop, every
            frame (Holistic/Pose ``enable_segmentation``; ~1 ms); ``"selfie"``: MediaPipe selfie
            segmentation on the crop every ``mask_every_n`` frames, propagated in between. On
            pose2sim-single the selfie model misses arms and whole shaded torsos (it rejected
            correct wrists and hands), so ``"pose"`` is the default.
        mask_every_n: (selfie) recompute the mask every N frames; in between the last one is
            reused, shifted with the torso.
        mask_input_px: (selfie) longer side of the crop given to the segmentation model.
        mask_threshold: mask probability above which a pixel belongs to the person
            (None: 0.5 for ``"pose"``, 0.1 for ``"selfie"``).
        mask_dilate_px: minimum dilation of the mask (full-image px) before testing keypoints
            (keypoints lie on the silhouette's edge, e.g. fingertips).
        mask_dilate_frac: dilation as a fraction of the demonstrator's box height (None: 0.04
            for ``"pose"``, 0.12 for ``"selfie"``, which misses extended arms).
        pose_model_complexity: MediaPipe Pose / Holistic landmark model of the MediaPipe backends
            (0 lite, 1 full, 2 heavy). The wheel ships 1 only; 0 and 2 are installed by
            ``make pose-models`` (part of ``make setup``; :mod:`h2h.perception.pose_models`), and
            choosing one whose file is absent is a :class:`ConfigError` naming that step. The
            person finder (:mod:`h2h.perception.tracking`) always uses 1. Another backend runs its
            own model, and hands-only mode runs none: anything but 1 there is a :class:`ConfigError`
            (it was ignored).
        hand_model_complexity: MediaPipe Hands model for the wrist crops (0 lite, 1 full).
        static: run the detectors on every frame independently (no MediaPipe tracking).
        seed_box_xyxy: if given, the demonstrator is the person overlapping this box in the
            first frames (overrides the automatic choice).
        acquire_window: the first this-many frames are buffered to choose the demonstrator.
        acquire_frames: number of frames (spread over the window) searched for all people.
        finder_tiles: ``(rows, cols)`` tiles the person finder searches after the full frame.
        finder_min_height: people boxes shorter than this fraction of the image height are ignored.
        reacquire_after: after this many frames without the demonstrator, search for them again.
        reacquire_every: while nobody is tracked (or the track stays lost), search the whole
            frame every this-many frames (a search costs ~0.1-0.3 s).
        min_visibility: pose landmark visibility under which a body keypoint counts as missing.
        max_center_jump: a detection whose box centre moves more than this fraction of the
            track box height in one frame is an identity jump (status ``lost``).
    """

    subject: str = "body"
    backend: str = "mediapipe_holistic"
    backend_model: str | None = None
    pose_input_max_px: int = 512
    crop_scale: float = 1.35
    hand_refine: bool = True
    hand_crop_scale: float = 1.6
    hand_input_px: int = HAND_INPUT_PX
    pose_model_complexity: int = 1
    hand_model_complexity: int = 0
    static: bool = False
    mask: bool = True
    mask_source: str = "pose"
    mask_every_n: int = 5
    mask_input_px: int = 256
    mask_threshold: float | None = None
    mask_dilate_px: int = 25
    mask_dilate_frac: float | None = None
    seed_box_xyxy: tuple[float, float, float, float] | None = None
    acquire_window: int = 20
    acquire_frames: int = 2
    finder_tiles: tuple[int, int] = (3, 2)
    finder_min_height: float = 0.08
    reacquire_after: int = 5
    reacquire_every: int = 10
    min_visibility: float = 0.3
    max_center_jump: float = 0.35

    def __post_init__(self) -> None:
        if self.subject not in ("body", "hands"):
            raise UnknownNameError("perception subject", self.subject, ("body", "hands"))
        if self.backend not in BACKENDS:
            raise UnknownNameError("keypoint backend", self.backend, BACKENDS)
        if self.backend == "onnx_simcc" and not self.backend_model:
            raise ConfigError(
                "backend 'onnx_simcc' needs backend_model=PATH of an exported SimCC .onnx model "
                "(e.g. RTMPose); weights are never downloaded"
            )
        if self.backend.startswith("mediapipe") and self.subject == "body":
            require_pose_model(self.pose_model_complexity)  # ConfigError: bad value or file absent
        elif self.pose_model_complexity != 1:  # no MediaPipe pose model runs: the choice would be ignored
            runs = ("hands-only mode runs no pose model" if self.subject == "hands"
                    else f"backend {self.backend!r} runs its own (backend_model)")
            raise ConfigError(f"pose_model_complexity {self.pose_model_complexity} selects a MediaPipe pose "
                              f"model, but {runs}: leave --pose-model-complexity at 1")
        if self.mask_source not in MASK_SOURCES:
            raise UnknownNameError("mask source", self.mask_source, MASK_SOURCES)
        if self.mask_every_n < 1:
            raise ConfigError(f"mask_every_n must be >= 1, got {self.mask_every_n}")
        if self.acquire_window < 1 or self.acquire_frames < 1:
            raise ConfigError("acquire_window and acquire_frames must be >= 1")

    @property
    def mask_threshold_value(self) -> float:
        """The mask threshold in use (the per-source default when ``mask_threshold`` is None)."""
        return self.mask_threshold if self.mask_threshold is not None else MASK_SOURCES[self.mask_source][0]

    @property
    def mask_dilate_frac_value(self) -> float:
        """The dilation fraction in use (the per-source default when ``mask_dilate_frac`` is None)."""
        return (
            self.mask_dilate_frac if self.mask_dilate_frac is not None else MASK_SOURCES[self.mask_source][1]
        )


def check_rgb_frame(rgb: np.ndarray, index: int, camera: str, H: int, W: int) -> None:
    """Raise :class:`PerceptionError` unless ``rgb`` is an ``(H, W, 3)`` uint8 RGB frame."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise PerceptionError(
            f"camera {camera!r} frame {index}: expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}"
        )
    if rgb.shape[1] != W or rgb.shape[0] != H:
        raise PerceptionError(
            f"camera {camera!r} frame {index}: image is {rgb.shape[1]}x{rgb.shape[0]}, "
            f"expected {W}x{H} (width x height); check the calibration's image_size"
        )
