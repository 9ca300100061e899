"""MediaPipe keypoint backends (installed model files only; no download at run time).

Two backends share one hand stage:

- :class:`MediaPipeHolisticBackend` (``"mediapipe_holistic"``, the default): MediaPipe Holistic
  (``model_complexity=1`` by default; 0 and 2 come from ``make pose-models``,
  :mod:`h2h.perception.pose_models`) on the demonstrator crop; a hand Holistic
  misses is then looked for with the MediaPipe Hands model on a high-resolution crop around
  that pose wrist.
- :class:`MediaPipePoseBackend` (``"mediapipe_pose"``): MediaPipe Pose (the same
  ``model_complexity``, the body model inside Holistic) on the crop, then Hands on one crop per
  pose wrist. No face mesh, but the hand model runs for both hands on every frame.

On pose2sim-single both cost about the same per frame; Holistic finds more hands.

Coordinates. MediaPipe returns landmarks normalised to the image it was given. The crop
``roi = (x0, y0, x1, y1)`` is resized isotropically, so a normalised landmark ``(x, y)`` maps
back to full-image pixels as ``u = x0 + x * (x1 - x0)``, ``v = y0 + y * (y1 - y0)``.
Wrist crops are square, side ``s`` px, centred at ``c``: ``u = c_x - s/2 + x * s``.

Handedness. Left/right are the *subject's*: pose landmarks are anatomical (in a front view the
subject's left wrist is on the image's right). The Hands classifier label assumes a mirrored
selfie and cannot tell a left palm from a right back-of-hand in third-person views, so it is
ignored: a hand belongs to the side whose pose wrist its crop was taken around, and is kept only
if its wrist landmark lies within ``hand_max_wrist_dist`` crop sides of that pose wrist.

Confidences. Body keypoints: pose ``visibility`` (0 below ``min_visibility``). Hands have no
per-landmark score: all 21 get the hand detection score (the Hands handedness score).

World landmarks. ``pose_world_landmarks`` are metres, origin at the hip centre, axes aligned
with the camera (x right, y down, z away from the camera). Hand world landmarks are metric
about the hand's centre; they are translated so the hand wrist sits on the pose wrist.
"""

from __future__ import annotations

import time

import numpy as np

from h2h.artifacts import BODY_KEYPOINTS, HAND_KEYPOINTS, KEYPOINT_NAMES, hand_slice
from h2h.errors import PerceptionError
from h2h.native_log import quiet_native_logs
from h2h.perception.backend import Box, Detection, empty_detection
from h2h.perception.pose_models import require_pose_model

#: Side [px] of the square crop MediaPipe's hand landmark model sees (its input size): the hand
#: stage's wrist crops and recovery's second hand pass resize to it.
HAND_INPUT_PX = 224

K = len(KEYPOINT_NAMES)
SIDES = ("left", "right")


def _pose_indices() -> tuple[np.ndarray, dict[str, int]]:
    """Indices into MediaPipe's 33 pose landmarks for our body keypoints (resolved by name)."""
    import mediapipe as mp

    enum = mp.solutions.pose.PoseLandmark
    names = {e.name.lower(): int(e.value) for e in enum}
    idx = np.array([names[n] for n in BODY_KEYPOINTS], np.int64)
    return idx, names


def _hand_indices() -> np.ndarray:
    """Indices into MediaPipe's 21 hand landmarks for :data:`HAND_KEYPOINTS` (resolved by name)."""
    import mediapipe as mp

    names = {e.name.lower().replace("_finger", ""): int(e.value) for e in mp.solutions.hands.HandLandmark}
    return np.array([names[n] for n in HAND_KEYPOINTS], np.int64)


def _landmarks_array(landmarks, with_visibility: bool = True) -> np.ndarray:
    """MediaPipe landmark list -> (N, 4) array ``x, y, z, visibility``."""
    return np.array(
        [(lm.x, lm.y, lm.z, lm.visibility if with_visibility else 1.0) for lm in landmarks], np.float64
    )


def crop_resized(rgb: np.ndarray, roi: Box, max_side_px: int) -> tuple[np.ndarray, Box]:
    """Crop ``roi`` (clipped, integer-aligned) and downscale so its longer side <= ``max_side_px``.

    Downscaling by ``s < 1``: the crop is halved ``n`` times by exact 2x2 box averaging (OpenCV's
    integer-factor ``INTER_AREA`` fast path), ``n`` the largest with ``2^n <= 1/s``; its sides are
    first trimmed to multiples of ``2^n`` (< ``2^n`` px, reflected in ``used_roi``). The remaining
    factor in ``(1/2, 1]`` is bilinear. This anti-aliases like one ``INTER_AREA`` resize but took
    0.4 ms instead of 2.6 ms for a 1100x800 -> 512 crop on this machine.

    Returns:
        ``(crop_rgb, used_roi)``: the (h, w, 3) uint8 crop and the integer box it covers.
    """
    import cv2

    H, W = rgb.shape[:2]
    b = roi.clip(W, H)
    x0, y0, x1, y1 = int(np.floor(b.x0)), int(np.floor(b.y0)), int(np.ceil(b.x1)), int(np.ceil(b.y1))
    if x1 - x0 < 8 or y1 - y0 < 8:
        x0, y0, x1, y1 = 0, 0, W, H
    halvings = 0  # n with 2^n <= 1 / scale: the sides are trimmed to multiples of 2^n (< 2^n px)
    while max_side_px * 2 ** (halvings + 1) <= max(x1 - x0, y1 - y0):
        halvings += 1
    x1 -= (x1 - x0) % 2**halvings
    y1 -= (y1 - y0) % 2**halvings
    crop = rgb[y0:y1, x0:x1]
    for _ in range(halvings):
        h, w = crop.shape[:2]
        crop = cv2.resize(crop, (w // 2, h // 2), interpolation=cv2.INTER_AREA)  # exact 2x2 mean
    scale = max_side_px / max(crop.shape[:2])
    if scale < 1.0:
        h, w = crop.shape[:2]
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        crop = cv2.resize(crop, size, interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(crop), Box(float(x0), float(y0), float(x1), float(y1))


def square_crop(rgb: np.ndarray, center_px: np.ndarray, side_px: float, out_px: int) -> np.ndarray:
    """(out_px, out_px, 3) crop of side ``side_px`` centred at ``center_px``; black outside the image."""
    import cv2

    s = out_px / side_px
    x0 = center_px[0] - 0.5 * side_px
    y0 = center_px[1] - 0.5 * side_px
    # pixel (u, v) of the full image -> s * (u - x0, v - y0); pixel centres follow OpenCV's convention
    M = np.array([[s, 0.0, -s * x0], [0.0, s, -s * y0]], np.float64)
    return cv2.warpAffine(rgb, M, (out_px, out_px), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def _metres_per_pixel(det: Detection) -> float | None:
    """Scale of the pose world landmarks vs image pixels: ``min_b |world_b| / |px_b|`` over bones."""
    bones = (
        ("left_shoulder", "right_shoulder"),
        ("left_shoulder", "left_elbow"),
        ("left_elbow", "left_wrist"),
        ("right_shoulder", "right_elbow"),
        ("right_elbow", "right_wrist"),
        ("left_shoulder", "left_hip"),
        ("right_shoulder", "right_hip"),
    )
    ratios = []
    for a, b in bones:
        ia, ib = BODY_KEYPOINTS.index(a), BODY_KEYPOINTS.index(b)
        if det.confidence[ia] <= 0 or det.confidence[ib] <= 0:
            continue
        px = float(np.linalg.norm(det.uv_px[ia] - det.uv_px[ib]))
        m = float(np.linalg.norm(det.world_landmarks_m[ia] - det.world_landmarks_m[ib]))
        if px > 10.0 and np.isfinite(m) and m > 0:
            ratios.append(m / px)
    return min(ratios) if ratios else None


class HandStage:
    """Hand landmarks on a square crop around each pose wrist (one tracker per side).

    Back-off: after ``backoff_after`` consecutive failures on a side (a hand hidden behind the
    body, out of view), that side is only tried every ``backoff_every`` frames until it is
    found again, which saves the palm detector's cost on frames it would fail anyway.
    """

    def __init__(
        self,
        crop_scale: float = 1.6,
        input_px: int = HAND_INPUT_PX,
        model_complexity: int = 0,
        static: bool = False,
        max_wrist_dist: float = 0.35,
        min_score: float = 0.5,
        backoff_after: int = 3,
        backoff_every: int = 3,
    ):
        import mediapipe as mp

        self.backoff_after = backoff_after
        self.backoff_every = max(1, backoff_every)
        self._misses = dict.fromkeys(SIDES, 0)

        self.crop_scale = crop_scale
        self.input_px = input_px
        self.max_wrist_dist = max_wrist_dist
        self._hand_idx = _hand_indices()
        with quiet_native_logs():  # MediaPipe's C++ log lines (shown with --verbose)
            self._models = {
                side: mp.solutions.hands.Hands(
                    static_image_mode=static,
                    max_num_hands=1,
                    model_complexity=model_complexity,
                    min_detection_confidence=min_score,
                    min_tracking_confidence=min_score,
                )
                for side in SIDES
            }

    def crop_for(self, side: str, uv: np.ndarray, conf: np.ndarray) -> tuple[np.ndarray, float] | None:
        """Centre (2,) and side length (px) of the wrist crop for ``side``, or None without a wrist."""
        names = BODY_KEYPOINTS
        w = names.index(f"{side}_wrist")
        e = names.index(f"{side}_elbow")
        if conf[w] <= 0:
            return None
        sh = [names.index("left_shoulder"), names.index("right_shoulder")]
        shoulder_px = float(np.linalg.norm(uv[sh[0]] - uv[sh[1]])) if (conf[sh] > 0).all() else 0.0
        if conf[e] > 0:
            forearm = uv[w] - uv[e]
            forearm_px = float(np.linalg.norm(forearm))
        else:
            forearm, forearm_px = np.zeros(2), 0.0
        side_px = max(self.crop_scale * forearm_px, 0.9 * shoulder_px, 64.0)
        # the hand extends beyond the wrist along the forearm
        direction = forearm / forearm_px if forearm_px > 1e-6 else np.zeros(2)
        center = uv[w] + 0.25 * side_px * direction
        return center, side_px

    def detect(self, rgb: np.ndarray, det: Detection) -> Detection:
        """Fill the hand keypoints of ``det`` (body already in full-image px) from wrist crops."""
        uv, conf, world = det.uv_px.copy(), det.confidence.copy(), det.world_landmarks_m.copy()
        scores = list(det.hand_scores)
        for i, side in enumerate(SIDES):
            if scores[i] > 0:
                self._misses[side] = 0
                continue  # already found (e.g. by Holistic)
            k = self._misses[side] - self.backoff_after
            self._misses[side] += 1  # reset below when the hand is found
            if k >= 0 and k % self.backoff_every != 0:
                continue
            sl = hand_slice(side)
            crop = self.crop_for(side, uv, conf)
            if crop is None:
                continue
            center, side_px = crop
            img = square_crop(rgb, center, side_px, self.input_px)
            with quiet_native_logs():
                res = self._models[side].process(img)
            if not res.multi_hand_landmarks:
                continue
            lm = _landmarks_array(res.multi_hand_landmarks[0].landmark, with_visibility=False)
            lm = lm[self._hand_idx]  # (21, 4)
            hand_uv = np.stack(
                [
                    center[0] - 0.5 * side_px + lm[:, 0] * side_px,
                    center[1] - 0.5 * side_px + lm[:, 1] * side_px,
                ],
                axis=-1,
            )  # (21, 2)
            w = BODY_KEYPOINTS.index(f"{side}_wrist")
            if np.linalg.norm(hand_uv[0] - uv[w]) > self.max_wrist_dist * side_px:
                continue  # the other hand, or a bystander's
            score = float(res.multi_handedness[0].classification[0].score)
            score = min(max(score, 1e-3), 1.0)
            uv[sl] = hand_uv
            conf[sl] = score
            scores[i] = score
            self._misses[side] = 0
            if res.multi_hand_world_landmarks:
                hw = _landmarks_array(res.multi_hand_world_landmarks[0].landmark, with_visibility=False)
                hw = hw[self._hand_idx, :3]
                if np.isfinite(world[w]).all():
                    world[sl] = hw - hw[0] + world[w]
        return det._replace(uv_px=uv, confidence=conf, world_landmarks_m=world, hand_scores=tuple(scores))

    def close(self) -> None:
        for m in self._models.values():
            with quiet_native_logs():
                m.close()


class MediaPipePoseBackend:
    """MediaPipe Pose on the demonstrator crop + Hands on wrist crops.

    Args:
        pose_input_max_px: longer side of the downscaled crop given to Pose.
        hand_refine: run the hand stage on wrist crops.
        hand_crop_scale: wrist-crop side = this x forearm length (px).
        hand_input_px: side of the resized wrist crop.
        hand_model_complexity: Hands model (0 = lite, 1 = full; both bundled).
        min_visibility: body keypoints with visibility below this are reported missing.
        static: run every frame independently (no MediaPipe tracking); slower, for tests.
        segmentation: also return the model's person segmentation of the crop
            (``Detection.person_mask``), used as the person mask (~1 ms extra).
        model_complexity: pose landmark model (0 lite, 1 full, 2 heavy); its file must be
            installed (:func:`h2h.perception.pose_models.require_pose_model`, else ConfigError).
    """

    name = "mediapipe_pose"

    def __init__(
        self,
        pose_input_max_px: int = 512,
        hand_refine: bool = True,
        hand_crop_scale: float = 1.6,
        hand_input_px: int = HAND_INPUT_PX,
        hand_model_complexity: int = 0,
        min_visibility: float = 0.3,
        static: bool = False,
        segmentation: bool = False,
        model_complexity: int = 1,
    ):
        require_pose_model(model_complexity)  # never let MediaPipe download it at run time
        self.model_complexity = model_complexity
        self.pose_input_max_px = pose_input_max_px
        self.segmentation = segmentation
        self.min_visibility = min_visibility
        self.static = static
        self._body_idx, self._pose_names = _pose_indices()
        self._hand_idx = _hand_indices()
        with quiet_native_logs():  # MediaPipe's C++ log lines (shown with --verbose)
            self._model = self._make_model()
        self._hands = (
            HandStage(hand_crop_scale, hand_input_px, hand_model_complexity, static) if hand_refine else None
        )
        self.last_pose33_px: np.ndarray | None = None  # (33, 3) u, v, visibility of the last frame
        self.timings: dict[str, float] = {"pose": 0.0, "hands": 0.0}  # accumulated seconds

    def _make_model(self):
        import mediapipe as mp

        return mp.solutions.pose.Pose(
            static_image_mode=self.static,
            model_complexity=self.model_complexity,
            smooth_landmarks=False,
            enable_segmentation=self.segmentation,
            smooth_segmentation=False,
        )

    def _run(self, crop: np.ndarray):
        with quiet_native_logs():
            res = self._model.process(crop)
        return res.pose_landmarks, res.pose_world_landmarks, None, res.segmentation_mask

    def detect(self, rgb: np.ndarray, roi: Box | None) -> Detection:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PerceptionError(f"expected an (H, W, 3) uint8 RGB frame, got {rgb.shape} {rgb.dtype}")
        H, W = rgb.shape[:2]
        roi = Box(0.0, 0.0, float(W), float(H)) if roi is None else roi
        t0 = time.perf_counter()
        crop, used = crop_resized(rgb, roi, self.pose_input_max_px)
        pose_lm, pose_world, holistic_hands, seg = self._run(crop)
        self.timings["pose"] += time.perf_counter() - t0
        if pose_lm is None:
            self.last_pose33_px = None
            return empty_detection(K)
        lm = _landmarks_array(pose_lm.landmark)  # (33, 4)
        u = used.x0 + lm[:, 0] * used.width
        v = used.y0 + lm[:, 1] * used.height
        vis = np.clip(lm[:, 3], 0.0, 1.0)
        self.last_pose33_px = np.stack([u, v, vis], axis=-1)  # (33, 3)
        uv = np.full((K, 2), np.nan, np.float32)
        conf = np.zeros(K, np.float32)
        world = np.full((K, 3), np.nan, np.float32)
        nb = len(BODY_KEYPOINTS)
        b = self._body_idx
        ok = vis[b] >= self.min_visibility
        uv[:nb] = np.where(ok[:, None], np.stack([u[b], v[b]], axis=-1), np.nan)
        conf[:nb] = np.where(ok, vis[b], 0.0)
        if pose_world is not None:
            wl = _landmarks_array(pose_world.landmark)[:, :3]  # (33, 3)
            world[:nb] = wl[b]
        seen = vis >= self.min_visibility
        box = None
        if seen.any():
            box = np.array([u[seen].min(), v[seen].min(), u[seen].max(), v[seen].max()], np.float32)
        person_mask = (np.asarray(seg, np.float32), used) if seg is not None else None
        det = Detection(uv, conf, world, True, (0.0, 0.0), box, person_mask)
        if holistic_hands is not None:
            det = self._holistic_hands(det, holistic_hands, used)
        if self._hands is not None and self._need_hands(det):
            t0 = time.perf_counter()
            det = self._hands.detect(rgb, det)
            self.timings["hands"] += time.perf_counter() - t0
        return det

    def _need_hands(self, det: Detection) -> bool:
        return True

    def _holistic_hands(self, det: Detection, hands, used: Box) -> Detection:
        return det

    def reset(self) -> None:
        """Drop MediaPipe's tracking state (restarts the graph; ~0.3 s, only after a track loss)."""
        with quiet_native_logs():
            self._model.reset()

    def close(self) -> None:
        with quiet_native_logs():
            self._model.close()
        if self._hands is not None:
            self._hands.close()


class MediaPipeHolisticBackend(MediaPipePoseBackend):
    """MediaPipe Holistic on the crop; missed hands refined on wrist crops."""

    name = "mediapipe_holistic"

    def _make_model(self):
        import mediapipe as mp

        return mp.solutions.holistic.Holistic(
            static_image_mode=self.static,
            model_complexity=self.model_complexity,
            smooth_landmarks=False,
            enable_segmentation=self.segmentation,
            smooth_segmentation=False,
        )

    def _run(self, crop: np.ndarray):
        with quiet_native_logs():
            res = self._model.process(crop)
        return (
            res.pose_landmarks,
            res.pose_world_landmarks,
            (res.left_hand_landmarks, res.right_hand_landmarks),
            res.segmentation_mask,
        )

    def _holistic_hands(self, det: Detection, hands, used: Box) -> Detection:
        """Holistic's hands, labelled from the pose wrists (the subject's sides).

        A hand whose wrist is farther than ``max(0.6 forearm, 25 px)`` from that side's pose
        wrist is dropped. Confidence: Holistic reports no hand score, so each hand gets the mean
        pose visibility of that side's wrist, pinky, index and thumb landmarks (the hand ROI
        comes from them).
        World landmarks: Holistic gives hand ``z`` in the crop-width scale of ``x``, not metres;
        the hand is placed at the pose wrist, scaled by the metres-per-pixel of the least
        foreshortened arm/torso bone (``min_b |world_b| / |px_b|``).
        """
        uv, conf, world = det.uv_px.copy(), det.confidence.copy(), det.world_landmarks_m.copy()
        scores = list(det.hand_scores)
        idx = self._hand_idx
        pose33 = self.last_pose33_px  # (33, 3) u, v, visibility
        m_per_px = _metres_per_pixel(det)
        for i, (side, lms) in enumerate(zip(SIDES, hands, strict=True)):
            if lms is None:
                continue
            lm = _landmarks_array(lms.landmark, with_visibility=False)[idx]  # (21, 4)
            sl = hand_slice(side)
            hand_uv = np.stack([used.x0 + lm[:, 0] * used.width, used.y0 + lm[:, 1] * used.height], axis=-1)
            names = [f"{side}_{n}" for n in ("wrist", "pinky", "index", "thumb")]
            vis = [pose33[self._pose_names[n], 2] for n in names] if pose33 is not None else [1.0]
            if pose33 is not None:  # the hand must sit on this side's pose wrist
                pw, pe = (
                    pose33[self._pose_names[f"{side}_wrist"], :2],
                    pose33[self._pose_names[f"{side}_elbow"], :2],
                )
                if np.linalg.norm(hand_uv[0] - pw) > max(0.6 * np.linalg.norm(pw - pe), 25.0):
                    continue
            score = float(np.clip(np.mean(vis), 1e-3, 1.0))
            uv[sl] = hand_uv
            conf[sl] = score
            scores[i] = score
            w = BODY_KEYPOINTS.index(f"{side}_wrist")
            if m_per_px is not None and np.isfinite(world[w]).all():
                rel_px = np.concatenate([hand_uv - hand_uv[:1], (lm[:, 2:3] - lm[0, 2]) * used.width], axis=1)
                world[sl] = world[w] + m_per_px * rel_px  # (21, 3)
        return det._replace(uv_px=uv, confidence=conf, world_landmarks_m=world, hand_scores=tuple(scores))

    def _need_hands(self, det: Detection) -> bool:
        return min(det.hand_scores) <= 0.0
