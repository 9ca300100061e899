"""Person masks around the demonstrator, and rejection of keypoints outside them.

Two mask sources (``PerceptionConfig.mask_source``):

- ``"pose"`` (default): the body model's own person segmentation of the demonstrator crop
  (MediaPipe Holistic/Pose ``enable_segmentation``), every frame, ~1 ms; built with
  :func:`mask_from_probability`.
- ``"selfie"``: :class:`PersonMasker` runs MediaPipe selfie segmentation on the demonstrator
  crop (downscaled to ``input_px``) every ``every_n`` frames. In between, the last
  :class:`PersonMask` is reused and *propagated* by the motion of the torso: a full-image point
  ``p`` at frame ``t`` is looked up at ``p - (c_t - c_m)`` in the mask computed at frame ``m``,
  where ``c`` is the mean of the detected shoulders and hips.

Either mask is dilated by ``max(dilate_px, dilate_frac * person_height_px)`` full-image pixels
so keypoints on the silhouette's edge (fingertips, elbows) are kept, while keypoints that
jumped to the background or to another person are not.

:func:`reject_outside_mask` then zeroes the confidence of keypoints outside the mask. Body
keypoints are tested one by one. A hand is rejected whole: with its pose wrist when that wrist
was detected (the hand model ran on a crop around it), else by its centroid. If most detected
torso keypoints (shoulders, hips) are outside, the whole frame is ``rejected_by_mask``.

Measured on pose2sim-single: selfie segmentation (made for selfies) misses extended arms, the
swimming cap and whole shaded torsos against the cluttered lab (cam04 frame 60: the upper body
is missing), so it rejected correct wrists and hands; the pose model's segmentation covers the
whole body there. The selfie defaults are therefore generous (threshold 0.1, dilation 12% of
the person's height).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from h2h.artifacts import BODY_KEYPOINTS, hand_slice
from h2h.native_log import quiet_native_logs
from h2h.perception.backend import Box, Detection
from h2h.perception.mediapipe_backend import crop_resized


@dataclass(frozen=True)
class PersonMask:
    """A binary person mask over a crop of the full image.

    Attributes:
        mask: (h, w) bool, True = person (already dilated), covering ``roi`` at scale
            ``mask.shape[1] / roi.width`` px per full-image px.
        roi: full-image box the mask covers.
        anchor: demonstrator box centre (px) when the mask was computed.
        frame: frame number the mask was computed at.
    """

    mask: np.ndarray
    roi: Box
    anchor: tuple[float, float]
    frame: int

    def contains(self, uv_px: np.ndarray, anchor_now: tuple[float, float] | None = None) -> np.ndarray:
        """Whether full-image points lie inside the (propagated) mask.

        Args:
            uv_px: (N, 2) full-image pixels; NaN rows give False.
            anchor_now: current demonstrator box centre; the mask is shifted by
                ``anchor_now - anchor``. None: no shift.

        Returns:
            (N,) bool; points outside the mask's ROI are outside.
        """
        uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
        if anchor_now is not None:
            uv = uv - (np.asarray(anchor_now) - np.asarray(self.anchor))
        h, w = self.mask.shape
        sx, sy = w / max(self.roi.width, 1e-9), h / max(self.roi.height, 1e-9)
        with np.errstate(invalid="ignore"):
            col = np.floor((uv[:, 0] - self.roi.x0) * sx)
            row = np.floor((uv[:, 1] - self.roi.y0) * sy)
            inside = np.isfinite(col) & np.isfinite(row) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        out = np.zeros(len(uv), bool)
        out[inside] = self.mask[row[inside].astype(np.int64), col[inside].astype(np.int64)]
        return out


def mask_from_probability(
    prob: np.ndarray,
    roi: Box,
    threshold: float,
    dilate_px: float,
    anchor: tuple[float, float],
    frame: int,
    max_side_px: int = 192,
) -> PersonMask:
    """Threshold a (h, w) person probability over ``roi`` and dilate it by ``dilate_px`` full-image px.

    The probability map is first downscaled so its longer side is at most ``max_side_px``.
    """
    import cv2

    prob = np.asarray(prob, np.float32)
    if max(prob.shape) > max_side_px:  # dilating a small mask is much cheaper; px precision is not needed
        scale = max_side_px / max(prob.shape)
        prob = cv2.resize(
            prob,
            (max(1, round(prob.shape[1] * scale)), max(1, round(prob.shape[0] * scale))),
            interpolation=cv2.INTER_AREA,
        )
    mask = (prob > threshold).astype(np.uint8)
    r = max(1, int(round(dilate_px * mask.shape[1] / max(roi.width, 1.0))))
    mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return PersonMask(mask.astype(bool), roi, anchor, frame)


class PersonMasker:
    """MediaPipe selfie segmentation on the demonstrator crop, every ``every_n`` frames.

    Args:
        every_n: recompute the mask every N frames (1 = every frame).
        input_px: longer side of the crop given to the segmentation model.
        threshold: probability above which a pixel is the person.
        dilate_px: minimum dilation radius in full-image pixels.
        dilate_frac: dilation radius as a fraction of the person's box height (px).
    """

    def __init__(
        self,
        every_n: int = 5,
        input_px: int = 256,
        threshold: float = 0.1,
        dilate_px: int = 25,
        dilate_frac: float = 0.12,
    ):
        import mediapipe as mp

        self.every_n = max(1, int(every_n))
        self.input_px = input_px
        self.threshold = threshold
        self.dilate_px = dilate_px
        self.dilate_frac = dilate_frac
        with quiet_native_logs():  # MediaPipe's C++ log lines (shown with --verbose)
            self._seg = mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0)
        self.current: PersonMask | None = None
        self._count = 0

    def update(
        self,
        frame: int,
        rgb: np.ndarray,
        roi: Box,
        anchor: tuple[float, float],
        person_height_px: float = 0.0,
    ) -> PersonMask:
        """The mask for this frame: recomputed every ``every_n`` calls, else the last one."""
        if self.current is None or self._count % self.every_n == 0:
            self.current = self.compute(frame, rgb, roi, anchor, person_height_px)
        self._count += 1
        return self.current

    def compute(
        self,
        frame: int,
        rgb: np.ndarray,
        roi: Box,
        anchor: tuple[float, float],
        person_height_px: float = 0.0,
    ) -> PersonMask:
        """Run segmentation on ``roi`` now."""

        crop, used = crop_resized(rgb, roi, self.input_px)
        with quiet_native_logs():
            prob = self._seg.process(crop).segmentation_mask  # (h, w) float32 in [0, 1]
        r_px = max(self.dilate_px, self.dilate_frac * person_height_px)  # full-image px
        return mask_from_probability(prob, used, self.threshold, r_px, anchor, frame)

    def close(self) -> None:
        with quiet_native_logs():
            self._seg.close()


class MaskCheck(NamedTuple):
    """Result of :func:`reject_outside_mask`."""

    detection: Detection
    rejected: np.ndarray  # (K,) bool: detected but outside the mask
    frame_rejected: bool


def reject_outside_mask(
    det: Detection,
    mask: PersonMask,
    anchor_now: tuple[float, float] | None = None,
    max_outside_fraction: float = 0.5,
) -> MaskCheck:
    """Zero the confidence (uv -> NaN) of detected keypoints outside ``mask``.

    Args:
        det: the detection (full-image px).
        mask: the person mask (propagated with ``anchor_now``).
        anchor_now: current demonstrator box centre, px.
        max_outside_fraction: if more than this fraction of the detected torso keypoints
            (shoulders, hips) is outside, every keypoint is rejected and ``frame_rejected`` is True.

    Returns:
        :class:`MaskCheck` with the cleaned detection and the per-keypoint rejection flags.
    """
    uv, conf = det.uv_px.copy(), det.confidence.copy()
    K = len(conf)
    detected = conf > 0
    rejected = np.zeros(K, bool)
    nb = len(BODY_KEYPOINTS)
    inside_body = mask.contains(uv[:nb], anchor_now)
    rejected[:nb] = detected[:nb] & ~inside_body
    for side in ("left", "right"):
        sl = hand_slice(side)
        if not detected[sl].any():
            continue
        wrist = BODY_KEYPOINTS.index(f"{side}_wrist")
        if detected[wrist]:
            # the hand was found on a crop around this pose wrist: it stands or falls with it
            outside = rejected[wrist]
        else:
            centroid = np.nanmean(uv[sl][detected[sl]], axis=0, keepdims=True)  # (1, 2)
            outside = not mask.contains(centroid, anchor_now)[0]
        if outside:
            rejected[sl] = detected[sl]
    torso = [BODY_KEYPOINTS.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")]
    n_torso = int(detected[torso].sum())
    frame_rejected = n_torso > 0 and rejected[torso].sum() > max_outside_fraction * n_torso
    if frame_rejected:
        rejected = detected.copy()
    conf[rejected] = 0.0
    uv[rejected] = np.nan
    scores = tuple(
        0.0 if rejected[hand_slice(s)].any() else det.hand_scores[i] for i, s in enumerate(("left", "right"))
    )
    return MaskCheck(
        det._replace(uv_px=uv, confidence=conf, found=det.found and not frame_rejected, hand_scores=scores),
        rejected,
        bool(frame_rejected),
    )
