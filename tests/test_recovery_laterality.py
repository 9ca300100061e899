"""Left/right decided once per view over the clip, in 3D across views (synthetic captures whose
detector swaps a view's left and right on most frames, or on a few)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from h2h.artifacts import KEYPOINT_NAMES, Skeleton
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.laterality import swap_sides
from h2h.recovery.pipeline import recover_from_views
from h2h.synthetic.capture import make_synthetic_capture

FACE = [KEYPOINT_NAMES.index(n) for n in
        ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "mouth_left", "mouth_right")]
ARM_PAIRS = [(KEYPOINT_NAMES.index(f"left_{j}"), KEYPOINT_NAMES.index(f"right_{j}"))
             for j in ("shoulder", "elbow", "wrist")]


@pytest.fixture(scope="module")
def capture():
    return make_synthetic_capture("bimanual", seconds=4.0, fps=30.0, num_cameras=4, noise_px=2.0, seed=5)


def _detector_swaps(views, camera, frames, faceless=None):
    """The views as a detector that swaps ``camera``'s left and right on ``frames`` would give
    them; on ``faceless`` frames no view sees the face."""
    out = {n: copy.deepcopy(v) for n, v in views.items()}
    v = out[camera]
    m = np.asarray(frames)[None]  # (1, T)
    v.uv_px = swap_sides(v.uv_px[None], m)[0]
    v.confidence = swap_sides(v.confidence[None], m)[0]
    v.world_landmarks_m = swap_sides(v.world_landmarks_m[None], m)[0]
    if faceless is not None:
        for w in out.values():
            w.uv_px[faceless][:, FACE] = np.nan
            w.confidence[np.ix_(np.flatnonzero(faceless), FACE)] = 0.0
            w.uv_px[np.ix_(np.flatnonzero(faceless), FACE)] = np.nan
    return out


def _mirrored_frames(skel: Skeleton, gt: np.ndarray) -> np.ndarray:
    """(T,) frames whose recovered arms are nearer the other side's ground truth than their own."""
    P = skel.positions_m
    own = sum(np.linalg.norm(P[:, a] - gt[:, a], axis=-1) + np.linalg.norm(P[:, b] - gt[:, b], axis=-1)
              for a, b in ARM_PAIRS)
    other = sum(np.linalg.norm(P[:, a] - gt[:, b], axis=-1) + np.linalg.norm(P[:, b] - gt[:, a], axis=-1)
                for a, b in ARM_PAIRS)
    return other < own


def test_a_view_swapped_on_most_frames_is_decided_once_for_the_clip(capture):
    """Two views; the reference view's detector swaps left and right on all but a few frames (a view
    from behind), and no view sees the face for a second. A per-frame mirror decision had no
    chirality cue there and mirrored the whole skeleton on ~25 % of the frames (measured)."""
    two = capture.with_cameras(capture.camera_names[2:4])
    T = capture.positions_gt_m.shape[0]
    front = two.camera_names[0]
    swapped = np.ones(T, bool)
    swapped[[30, 31, 32, 33, 90, 91, 92, 93]] = False  # the detector gets it right now and then
    faceless = np.zeros(T, bool)
    faceless[50:80] = True
    views = _detector_swaps(two.keypoints_2d, front, swapped, faceless)
    r = recover_from_views(views, two.calibration, RecoveryConfig(model_fit=False), evaluate=False)
    lr = r.summary["left_right"]
    assert lr["clip_swapped"] == {front: True, two.camera_names[1]: False}
    assert lr["face_forward_m"] > 0.03
    np.testing.assert_array_equal(r.skeleton.extra["left_right_swapped"][0], swapped)
    assert not r.skeleton.extra["left_right_swapped"][1].any()
    assert not _mirrored_frames(r.skeleton, capture.positions_gt_m).any()


@pytest.mark.parametrize("num_views", [4, 2])
def test_a_view_swapped_on_a_few_frames_is_not_swapped_on_the_others(capture, num_views):
    c = capture if num_views == 4 else capture.with_cameras(capture.camera_names[1:3])
    T = capture.positions_gt_m.shape[0]
    cam = c.camera_names[-1]
    swapped = np.isin(np.arange(T), [10, 11, 12, 40, 41, 42, 43, 100, 101, 102])
    views = _detector_swaps(c.keypoints_2d, cam, swapped)
    r = recover_from_views(views, c.calibration, RecoveryConfig(model_fit=False), evaluate=False)
    lr = r.summary["left_right"]
    assert not any(lr["clip_swapped"].values())
    assert lr["frames_departing_from_clip"][cam] == pytest.approx(swapped.mean())
    np.testing.assert_array_equal(r.skeleton.extra["left_right_swapped"][-1], swapped)
    assert not _mirrored_frames(r.skeleton, capture.positions_gt_m).any()
