"""The keypoint-detector contract: ``KeypointBackend.detect(rgb, roi) -> Detection``.

A backend sees one full RGB frame and a region of interest (the demonstrator's crop) and
returns the demonstrator's 57 keypoints (:data:`h2h.artifacts.keypoints.KEYPOINT_NAMES`) in
**full-image** pixels. Everything else (tracking, masks, hand crops, timing) is the
pipeline's job (:func:`h2h.perception.detect.detect_view`), so adding a stronger detector
means writing one class with ``detect``, ``reset`` and ``close``, then registering it in
:data:`h2h.perception.registry.BACKENDS`.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np


class Box(NamedTuple):
    """Axis-aligned box in full-image pixels, ``x0 <= x1``, ``y0 <= y1`` (x right, y down)."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def center(self) -> tuple[float, float]:
        return (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    @property
    def height(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return max(self.width, 0.0) * max(self.height, 0.0)

    def expand(self, scale: float, min_side_px: float = 0.0) -> Box:
        """Box scaled about its centre by ``scale``, each side at least ``min_side_px``."""
        cx, cy = self.center
        hw = max(0.5 * self.width * scale, 0.5 * min_side_px)
        hh = max(0.5 * self.height * scale, 0.5 * min_side_px)
        return Box(cx - hw, cy - hh, cx + hw, cy + hh)

    def clip(self, width: int, height: int) -> Box:
        """Box clipped to the image ``[0, width] x [0, height]``."""
        return Box(
            min(max(self.x0, 0.0), width),
            min(max(self.y0, 0.0), height),
            min(max(self.x1, 0.0), width),
            min(max(self.y1, 0.0), height),
        )

    def iou(self, other: Box) -> float:
        """Intersection over union with ``other`` (0 when disjoint)."""
        ix = max(0.0, min(self.x1, other.x1) - max(self.x0, other.x0))
        iy = max(0.0, min(self.y1, other.y1) - max(self.y0, other.y0))
        inter = ix * iy
        union = self.area + other.area - inter
        return inter / union if union > 0 else 0.0

    def as_array(self) -> np.ndarray:
        return np.array(self, np.float32)


class Detection(NamedTuple):
    """One person's keypoints in one frame, in full-image pixels.

    Attributes:
        uv_px: (K, 2) pixel coordinates; NaN where not detected.
        confidence: (K,) 0..1; 0 where not detected.
        world_landmarks_m: (K, 3) hip-centred metric landmarks (camera-aligned axes); NaN if
            unknown.
        found: the body was found at all.
        hand_scores: ``(left, right)`` hand detection scores (0 when absent).
        box_xyxy: (4,) box around all the person's landmarks the backend saw (body incl. legs),
            full-image px; None when not found.
        person_mask: optional ``(probability (h, w) float32, roi Box)``: the backend's own
            person segmentation over the crop ``roi`` (full-image px), when it makes one.
    """

    uv_px: np.ndarray
    confidence: np.ndarray
    world_landmarks_m: np.ndarray
    found: bool
    hand_scores: tuple[float, float] = (0.0, 0.0)
    box_xyxy: np.ndarray | None = None
    person_mask: tuple[np.ndarray, Box] | None = None


@runtime_checkable
class KeypointBackend(Protocol):
    """A 2D keypoint detector for one video stream (may keep temporal state)."""

    name: str

    def detect(self, rgb: np.ndarray, roi: Box | None) -> Detection:
        """Detect the demonstrator's keypoints.

        Args:
            rgb: (H, W, 3) uint8 full frame, RGB order.
            roi: region around the demonstrator in full-image pixels, or None for the whole frame.

        Returns:
            The :class:`Detection`, in full-image pixel coordinates.
        """
        ...

    def reset(self) -> None:
        """Forget temporal state (call after a track loss or a cut)."""
        ...

    def close(self) -> None:
        """Release native resources."""
        ...


def empty_detection(num_keypoints: int) -> Detection:
    """A 'nothing found' :class:`Detection` (NaN uv, zero confidence)."""
    K = num_keypoints
    return Detection(
        uv_px=np.full((K, 2), np.nan, np.float32),
        confidence=np.zeros(K, np.float32),
        world_landmarks_m=np.full((K, 3), np.nan, np.float32),
        found=False,
    )
