"""The second hand-detection pass (:mod:`h2h.recovery.redetect`).

SYNTHETIC captures recreate the failure seen on pose2sim-single: on a few frames the first pass
finds a hand in none of the views, so the fit can only place it (model-filled). The finders here
stand in for the detector with the synthetic ground truth (the right hand), or with a wrong hand
(the other one), so the gate and the refit are tested on known answers. The hand landmark model
itself is checked on a real frame against MediaPipe Hands (skipped without the shared data).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from h2h.artifacts import hand_slice
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.laterality import swap_sides
from h2h.recovery.pipeline import recover_from_views, redetect_and_refit
from h2h.recovery.redetect import HandCandidate, insert_detections, missing_hand_requests
from h2h.synthetic.capture import make_synthetic_capture

GAP = (20, 21, 22)  # frames where no view sees the right hand (SYNTHETIC)
RIGHT = hand_slice("right")
SWAPPED_VIEW = "synthetic_cam1"  # its detector swaps left and right on every frame (a view from behind)


def _swap_view(v):
    sw = np.ones((1, v.num_frames), bool)
    return dataclasses.replace(v, uv_px=swap_sides(v.uv_px[None], sw)[0],
                               confidence=swap_sides(v.confidence[None], sw)[0],
                               world_landmarks_m=swap_sides(v.world_landmarks_m[None], sw)[0])


@pytest.fixture(scope="module")
def gap_capture():
    """SYNTHETIC 4-view grasp; the right hand unseen by every view on GAP; one view's labels swapped."""
    cap = make_synthetic_capture("grasp", seconds=1.5, fps=30.0, num_cameras=4, noise_px=2.0, seed=3,
                                 hand_dropout=0.0)
    views = {}
    for name, v in cap.keypoints_2d.items():
        uv, conf = v.uv_px.copy(), v.confidence.copy()
        uv[list(GAP), RIGHT] = np.nan
        conf[list(GAP), RIGHT] = 0.0
        v = dataclasses.replace(v, uv_px=uv, confidence=conf)
        views[name] = _swap_view(v) if name == SWAPPED_VIEW else v
    assert SWAPPED_VIEW in views
    rec = recover_from_views(views, cap.calibration, RecoveryConfig(), evaluate=False, source="synthetic")
    return cap, views, rec


def _truth_finder(cap, side="right", noise_px=1.0):
    """A SYNTHETIC detector: the ground-truth hand of ``side`` projected into the view, with noise."""
    rng = np.random.default_rng(0)

    def find(requests, accept):
        out = []
        for r in requests:
            X = cap.skeleton_gt.positions_m[r.t, hand_slice(side)]
            uv = cap.calibration[r.camera].project(X) + rng.normal(0.0, noise_px, (21, 2))
            out.append(HandCandidate(uv, np.full((21, 3), np.nan), 0.9) if accept(r, uv) else None)
        return out

    return find


def test_requests_cover_the_unseen_hand_in_every_view(gap_capture):
    cap, views, rec = gap_capture
    filled = rec.skeleton.extra["model_filled"]
    assert filled[list(GAP), RIGHT.start + 1:RIGHT.stop].all()  # the failure: placed by the model only
    reqs = missing_hand_requests(rec, views)
    assert {(r.t, r.side) for r in reqs} == {(t, "right") for t in GAP}
    assert len(reqs) == len(GAP) * len(views)
    for r in reqs:  # the view's own label: swapped in the swapped view only
        assert r.slot == ("left" if r.camera == SWAPPED_VIEW else "right")
        truth = cap.calibration[r.camera].project(cap.skeleton_gt.positions_m[r.t, RIGHT])
        # the model's palm is where the hand is (well within the gate of 0.5 palm lengths)
        assert np.median(np.linalg.norm(r.uv_pred_px[[0, 5, 9, 13, 17]] - truth[[0, 5, 9, 13, 17]], axis=1)) \
            < 0.25 * r.palm_px


@pytest.mark.parametrize("window_s", [RecoveryConfig().redetect_refit_window_s, None])  # near the gap; all
def test_redetected_hands_are_fitted_and_no_longer_model_filled(gap_capture, window_s):
    cap, views, rec = gap_capture
    cfg = RecoveryConfig(redetect_refit_window_s=window_s)
    rec2, views2, rep = redetect_and_refit(rec, views, cap.calibration, cfg, _truth_finder(cap),
                                           source="synthetic")
    assert rep["detections_accepted"] == len(GAP) * len(views) and rep["refitted"]
    assert rep["frames_still_unseen"]["right"] == []
    f2 = rec2.skeleton.extra["model_filled"]
    assert not f2[:, RIGHT].any()
    # written into the view's own slot (the swapped view: its "left"), and marked
    sw = views2[SWAPPED_VIEW]
    assert (sw.confidence[list(GAP), hand_slice("left")] > 0).all()
    assert sw.extra["hand_redetected"][list(GAP)].tolist() == [[True, False]] * len(GAP)
    # the hand on the gap is now measured, not guessed: closer to the truth than the model's fill
    gt = cap.skeleton_gt.positions_m[list(GAP), RIGHT]
    before = np.linalg.norm(rec.skeleton.positions_m[list(GAP), RIGHT] - gt, axis=-1).mean()
    after = np.linalg.norm(rec2.skeleton.positions_m[list(GAP), RIGHT] - gt, axis=-1).mean()
    assert after < 0.6 * before and after < 0.01, (before, after)
    theta0, theta2 = (r.skeleton.extra["model_frame_params"] for r in (rec, rec2))
    if window_s is None:
        assert rep["frames_refitted"] == theta0.shape[0]
    else:  # frames farther than the window from the gap keep the first fit's parameters exactly
        m = int(np.ceil(window_s * 30.0 - 1e-9))
        held = np.ones(theta0.shape[0], bool)
        held[GAP[0] - m:GAP[-1] + m + 1] = False
        assert rep["frames_refitted"] == (~held).sum()
        np.testing.assert_array_equal(theta2[held], theta0[held])
        assert not np.array_equal(theta2[~held], theta0[~held])


def test_a_wrong_hand_is_not_taken(gap_capture):
    cap, views, rec = gap_capture
    rec2, views2, rep = redetect_and_refit(rec, views, cap.calibration, RecoveryConfig(),
                                           _truth_finder(cap, side="left"), source="synthetic")
    assert rep["detections_accepted"] == 0 and not rep["refitted"]
    assert rec2 is rec and all(views2[n] is views[n] for n in views)
    assert rep["frames_still_unseen"]["right"] == list(GAP)


def test_insert_detections_leaves_other_rows_and_views_alone(gap_capture):
    cap, views, rec = gap_capture
    reqs = missing_hand_requests(rec, views)[:1]
    uv = reqs[0].uv_pred_px + 1.0
    world = np.zeros((21, 3)) + np.arange(21)[:, None] * 0.01
    out = insert_detections(views, reqs, [HandCandidate(uv, world, 0.7)])
    name, row, sl = reqs[0].camera, reqs[0].row, hand_slice(reqs[0].slot)
    np.testing.assert_allclose(out[name].uv_px[row, sl], uv, atol=1e-4)
    assert np.allclose(out[name].confidence[row, sl], 0.7)
    wrist = out[name].world_landmarks_m[row, sl][0]
    np.testing.assert_allclose(out[name].world_landmarks_m[row, sl] - wrist, world - world[0], atol=1e-6)
    changed = np.zeros(out[name].num_frames, bool)
    changed[row] = True
    np.testing.assert_array_equal(out[name].uv_px[~changed], views[name].uv_px[~changed])
    assert all(out[n] is views[n] for n in views if n != name)


def _shared_video(name: str):
    from pathlib import Path

    p = Path(__file__).resolve().parents[1] / ".." / ".." / "shared" / "data" / name
    if not p.is_file():
        pytest.skip(f"shared data not found: {p}")
    return p


@pytest.mark.parametrize("quarter_turns", [0, 1])
def test_landmark_model_on_a_box_agrees_with_mediapipe_hands(quarter_turns):
    """Real frame (handpose3d-stereo cam0, frame 20): MediaPipe Hands (palm detector + landmarks)
    finds the hand; the landmark model alone on the box built from those landmarks puts them back
    in place (measured: 1.7-2.8 px, palm ~87 px), also with the image turned by 90 degrees (the
    box's rotation)."""
    import mediapipe as mp

    from h2h.capture.video import decode_frames
    from h2h.perception.hand_landmarks import HandLandmarkModel, hand_box_from_keypoints
    from h2h.perception.mediapipe_backend import _hand_indices, _landmarks_array

    _, rgb = next(decode_frames(_shared_video("handpose3d-stereo/videos/cam0.mp4"), [20]))
    rgb = np.ascontiguousarray(np.rot90(rgb, quarter_turns))
    H, W = rgb.shape[:2]
    with mp.solutions.hands.Hands(static_image_mode=True, max_num_hands=1, model_complexity=1) as hands:
        res = hands.process(rgb)
    assert res.multi_hand_landmarks, "MediaPipe Hands found no hand on the test frame"
    ref = _landmarks_array(res.multi_hand_landmarks[0].landmark)[_hand_indices(), :2] * [W, H]  # (21, 2) px
    model = HandLandmarkModel(model_complexity=1)
    try:
        hit = model.detect(rgb, hand_box_from_keypoints(ref))
        miss = model.detect(rgb, hand_box_from_keypoints(ref + [0.45 * W, 0.0] if ref[0, 0] < W / 2
                                                         else ref - [0.45 * W, 0.0]))
    finally:
        model.close()
    assert hit is not None
    uv, world, score = hit
    palm_px = np.linalg.norm(ref[9] - ref[0])
    assert np.median(np.linalg.norm(uv - ref, axis=1)) < 0.15 * palm_px
    assert np.isfinite(world).all() and 0.05 < np.linalg.norm(world[9] - world[0]) < 0.15  # metres
    assert 0.0 < score <= 1.0
    # a box over an empty part of the frame: either nothing, or nothing near the real hand's place
    if miss is not None:
        assert np.median(np.linalg.norm(miss[0] - ref, axis=1)) > 2 * palm_px


@pytest.fixture(scope="module")
def cam0_left_hand():
    """Real frame (handpose3d-stereo cam0, frame 20) whose left hand the first pass missed:
    ``(video, crops, ref, palm_px)``, ``crops`` holding that frame's crop (:class:`HandCrops`, the
    forearm behind the palm), ``ref (21, 2)`` MediaPipe Hands' own landmarks there [px]."""
    import mediapipe as mp  # loaded only by the tests that need it

    from h2h.artifacts import BODY_KEYPOINTS, KEYPOINT_NAMES
    from h2h.capture.video import decode_frames
    from h2h.perception.hand_landmarks import HandCrops
    from h2h.perception.mediapipe_backend import _hand_indices, _landmarks_array

    path = _shared_video("handpose3d-stereo/videos/cam0.mp4")
    _, rgb = next(decode_frames(path, [20]))
    H, W = rgb.shape[:2]
    with mp.solutions.hands.Hands(static_image_mode=True, max_num_hands=1, model_complexity=1) as hands:
        res = hands.process(rgb)
    assert res.multi_hand_landmarks, "MediaPipe Hands found no hand on the test frame"
    ref = _landmarks_array(res.multi_hand_landmarks[0].landmark)[_hand_indices(), :2] * [W, H]  # (21, 2) px
    uv = np.full((len(KEYPOINT_NAMES), 2), np.nan)
    conf = np.zeros(len(KEYPOINT_NAMES))
    wrist, elbow = BODY_KEYPOINTS.index("left_wrist"), BODY_KEYPOINTS.index("left_elbow")
    uv[wrist], uv[elbow] = ref[0], ref[0] + 2.0 * (ref[0] - ref[9])  # the forearm behind the palm
    conf[[wrist, elbow]] = 0.9
    crops = HandCrops()
    crops.keep(20, rgb, uv, conf)  # the first pass missed this hand
    return path, crops, ref, float(np.linalg.norm(ref[9] - ref[0]))


def test_the_finder_on_the_first_pass_crops_finds_what_it_finds_on_the_decoded_frame(cam0_left_hand):
    """A request served from a HandCrops crop gives the same candidate, to the bit, as the same
    request on the re-decoded frame, and decodes nothing."""
    from h2h.recovery.redetect import HandRequest, video_hand_finder

    path, crops, ref, palm_px = cam0_left_hand
    req = HandRequest(0, "cam0", 0, 20, "left", "left", ref + [3.0, -2.0], palm_px)
    results = []
    for kw in ({"crops": {"cam0": crops}}, {}):
        stats: dict = {}
        found = video_hand_finder({"cam0": path}, stats=stats, **kw)([req], lambda r, uv: True)
        results.append((found[0], stats))
    (a, sa), (b, sb) = results
    assert a is not None and b is not None
    assert sa["requests_from_crops"] == 1 and sa["frames_decoded"] == 0
    assert sb["requests_from_crops"] == 0 and sb["frames_decoded"] > 0
    np.testing.assert_array_equal(a.uv_px, b.uv_px)
    np.testing.assert_array_equal(a.world_m, b.world_m)
    assert a.score == b.score


def test_the_finder_in_a_detection_pool_finds_what_it_finds_here(cam0_left_hand):
    """The second hand pass in a DetectionPool process (where MediaPipe is loaded already): the same
    candidates, to the bit, from a first-pass crop and from a decoded frame, with palm_gate's gate
    (it has to pickle) and the same counts."""
    from h2h.perception.worker import DetectionPool
    from h2h.recovery.redetect import HandRequest, palm_gate, video_hand_finder

    path, crops, ref, palm_px = cam0_left_hand
    kept = HandRequest(0, "cam0", 0, 20, "left", "left", ref + [3.0, -2.0], palm_px)
    decoded = HandRequest(0, "cam0", 1, 21, "left", "left", ref + [3.0, -2.0], palm_px)  # no crop: decoded
    gate = palm_gate(0.5)
    here_stats: dict = {}
    here = video_hand_finder({"cam0": path}, stats=here_stats, crops={"cam0": crops})([kept, decoded], gate)
    with DetectionPool(1) as pool:
        pool_stats: dict = {}
        there = video_hand_finder({"cam0": path}, stats=pool_stats, crops={"cam0": crops},
                                  pool=pool)([kept, decoded], gate)
    assert here[0] is not None and here[1] is not None
    for a, b in zip(here, there, strict=True):
        np.testing.assert_array_equal(a.uv_px, b.uv_px)
        np.testing.assert_array_equal(a.world_m, b.world_m)
        assert a.score == b.score
    counts = ("landmark_model_calls", "landmark_model_hands_found", "requests_from_crops", "frames_decoded")
    assert [pool_stats[k] for k in counts] == [here_stats[k] for k in counts]
    assert here_stats["requests_from_crops"] == 1 and here_stats["frames_decoded"] > 0
