"""Perception containers, importers, masks and tracking logic, without video (fast)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from h2h.artifacts import KEYPOINT_NAMES, ViewKeypoints, hand_slice, keypoint_index
from h2h.artifacts.view_keypoints import NUM_KEYPOINTS
from h2h.errors import KeypointsFormatError, UnknownNameError
from h2h.perception.backend import Box, Detection
from h2h.perception.importers import (
    coco_wholebody_index,
    export_coco_wholebody,
    import_coco_wholebody,
    load_keypoints,
)
from h2h.perception.mask import PersonMask, mask_from_probability, reject_outside_mask
from h2h.perception.registry import make_backend
from h2h.perception.tracking import DemonstratorTracker, choose_demonstrator, prominence


def _random_view(T: int = 6, seed: int = 0) -> ViewKeypoints:
    rng = np.random.default_rng(seed)
    vk = ViewKeypoints.empty("cam_test", (640, 480), T)
    vk.frame_index[:] = np.arange(10, 10 + T)
    vk.timestamps_s[:] = np.arange(T) / 30.0
    conf = rng.uniform(0.3, 1.0, (T, NUM_KEYPOINTS)).astype(np.float32)
    conf[rng.random((T, NUM_KEYPOINTS)) < 0.2] = 0.0
    conf[2] = 0.0  # a frame without anybody
    uv = rng.uniform([0, 0], [639, 479], (T, NUM_KEYPOINTS, 2)).astype(np.float32)
    vk.confidence[:] = conf
    vk.uv_px[:] = np.where(conf[..., None] > 0, uv, np.nan)
    vk.world_landmarks_m[:] = rng.normal(size=(T, NUM_KEYPOINTS, 3))
    vk.box_xyxy[:] = [100, 50, 300, 400]
    vk.box_xyxy[2] = np.nan
    vk.status[:] = "ok"
    vk.status[2] = "no_person"
    vk.validate()
    return vk


# --------------------------------------------------------------------------- own npz format
def test_view_keypoints_npz_round_trip_is_exact(tmp_path):
    vk = _random_view()
    vk.rejected_by_mask[1, 3] = True
    vk.extra["candidate_tracks_xyxy"] = np.ones((2, 5), np.float32)
    path = vk.save(tmp_path / "cam_test.npz")
    back = load_keypoints(path, camera="cam_test", image_size=(640, 480))
    assert back.camera == "cam_test" and back.image_size == (640, 480) and back.source == vk.source
    for key in ("frame_index", "timestamps_s", "uv_px", "confidence", "world_landmarks_m", "box_xyxy",
                "status", "status_reason", "rejected_by_mask"):
        np.testing.assert_array_equal(getattr(back, key), getattr(vk, key), err_msg=key)
    np.testing.assert_array_equal(back.extra["candidate_tracks_xyxy"], vk.extra["candidate_tracks_xyxy"])
    assert back.keypoint_names == KEYPOINT_NAMES


def test_view_keypoints_rejects_bad_content(tmp_path):
    vk = _random_view()
    with pytest.raises(KeypointsFormatError, match="NaN uv_px"):
        ViewKeypoints(vk.camera, vk.image_size, vk.frame_index, vk.timestamps_s,
                      np.zeros_like(vk.uv_px), np.zeros_like(vk.confidence), vk.world_landmarks_m,
                      vk.box_xyxy, vk.status)
    with pytest.raises(KeypointsFormatError, match="status"):
        ViewKeypoints(vk.camera, vk.image_size, vk.frame_index, vk.timestamps_s, vk.uv_px, vk.confidence,
                      vk.world_landmarks_m, vk.box_xyxy, np.full(vk.num_frames, "great"))
    with pytest.raises(KeypointsFormatError, match="camera"):
        load_keypoints(vk.save(tmp_path / "a.npz"), camera="other")
    np.savez(tmp_path / "old.npz", schema_version=np.array("h2h.keypoints2d/0"))
    with pytest.raises(KeypointsFormatError, match="schema version"):
        ViewKeypoints.load(tmp_path / "old.npz")
    with pytest.raises(KeypointsFormatError, match="does not exist"):
        ViewKeypoints.load(tmp_path / "missing.npz")


def test_detection_rate_counts_body_and_each_hand():
    vk = _random_view(T=4)
    vk.confidence[:] = 0.0
    vk.uv_px[:] = np.nan
    ls, rs = keypoint_index("left_shoulder"), keypoint_index("right_shoulder")
    for t in range(3):  # body in 3 of 4 frames
        vk.confidence[t, [ls, rs]] = 0.9
        vk.uv_px[t, [ls, rs]] = 10.0
    lw = hand_slice("left").start
    vk.confidence[0, lw], vk.uv_px[0, lw] = 0.8, 5.0  # left hand in 1 of 4
    vk.validate()
    assert vk.detection_rate() == {"body": 0.75, "left_hand": 0.25, "right_hand": 0.0}


# --------------------------------------------------------------------------- COCO-WholeBody
def test_coco_wholebody_index_maps_known_parts():
    idx = coco_wholebody_index()
    assert idx.shape == (len(KEYPOINT_NAMES),)
    assert idx[keypoint_index("nose")] == 0
    assert idx[keypoint_index("left_shoulder")] == 5 and idx[keypoint_index("right_hip")] == 12
    assert idx[keypoint_index("mouth_right")] == 23 + 48 and idx[keypoint_index("mouth_left")] == 23 + 54
    assert idx[keypoint_index("left_hand_wrist")] == 91 and idx[keypoint_index("right_hand_pinky_tip")] == 132
    assert len(set(idx.tolist())) == len(idx)


def test_coco_wholebody_export_import_round_trip(tmp_path):
    vk = _random_view()
    path = export_coco_wholebody(vk, tmp_path / "kp.json")
    back = import_coco_wholebody(path, "cam_test", (640, 480), timestamps_s=vk.timestamps_s, min_score=0.01)
    np.testing.assert_array_equal(back.confidence, vk.confidence)
    np.testing.assert_array_equal(back.uv_px, vk.uv_px)  # float32 -> JSON double -> float32 is exact
    assert back.source == "coco_wholebody"
    assert back.status[2] == "no_person" and np.isnan(back.box_xyxy[2]).all()
    assert np.isnan(back.world_landmarks_m).all()


def _coco_person(offset: float, scale: float) -> np.ndarray:
    """(133, 3) person whose keypoint i sits at x = offset + scale * i, y = 2 * x, score 0.9."""
    i = np.arange(133, dtype=np.float64)
    x = offset + scale * i
    return np.stack([x, 2 * x, np.full(133, 0.9)], axis=1)


def test_coco_wholebody_openpose_folder_picks_and_follows_the_demonstrator(tmp_path):
    folder = tmp_path / "json"
    folder.mkdir()
    big, small = _coco_person(0.0, 2.0), _coco_person(400.0, 0.5)
    moved = big.copy()
    moved[:, :2] += 3.0
    for t, people in enumerate([[small, big], [moved, small]]):
        frame = {"people": [{"pose_keypoints_2d": p.ravel().tolist()} for p in people]}
        (folder / f"frame_{t:04d}.json").write_text(json.dumps(frame))
    vk = load_keypoints(folder, camera="c", image_size=(1000, 1000), fps=30.0)
    idx = coco_wholebody_index()
    np.testing.assert_allclose(vk.uv_px[0], big[idx, :2].astype(np.float32))
    np.testing.assert_allclose(vk.uv_px[1], moved[idx, :2].astype(np.float32))
    np.testing.assert_allclose(vk.timestamps_s, [0.0, 1 / 30])
    assert list(vk.status) == ["ok", "ok"]


def test_coco_wholebody_mmpose_and_annotation_styles(tmp_path):
    p = _coco_person(10.0, 1.0)
    p[keypoint_index("nose"), 2] = 0.1  # below min_score -> missing
    mm = [[{"keypoints": p[:, :2].tolist(), "keypoint_scores": p[:, 2].tolist()}]]
    (tmp_path / "mm.json").write_text(json.dumps(mm))
    parts = {"keypoints": p[:17], "foot_kpts": p[17:23], "face_kpts": p[23:91], "lefthand_kpts": p[91:112],
             "righthand_kpts": p[112:]}
    coco = {"annotations": [{"image_id": 7, **{k: v.ravel().tolist() for k, v in parts.items()}}]}
    (tmp_path / "coco.json").write_text(json.dumps(coco))
    a = import_coco_wholebody(tmp_path / "mm.json", "c", (500, 500), fps=10.0)
    b = import_coco_wholebody(tmp_path / "coco.json", "c", (500, 500), fps=10.0)
    for vk in (a, b):
        assert vk.confidence[0, keypoint_index("nose")] == 0 and np.isnan(vk.uv_px[0, 0]).all()
        li = keypoint_index("left_hand_index_tip")
        np.testing.assert_allclose(vk.uv_px[0, li], [10.0 + 91 + 8, 2 * (10.0 + 91 + 8)])


def test_coco_wholebody_errors(tmp_path):
    (tmp_path / "bad.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 51}]}))
    with pytest.raises(KeypointsFormatError, match="133"):
        import_coco_wholebody(tmp_path / "bad.json", "c", (10, 10), fps=1.0)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(KeypointsFormatError, match="JSON"):
        import_coco_wholebody(tmp_path / "junk.json", "c", (10, 10), fps=1.0)
    with pytest.raises(KeypointsFormatError, match="fps"):
        import_coco_wholebody(tmp_path / "bad.json", "c", (10, 10))
    with pytest.raises(KeypointsFormatError, match="camera name"):
        load_keypoints(tmp_path / "bad.json")


# --------------------------------------------------------------------------- masks (synthetic)
def _synthetic_detection(uv_body: np.ndarray, hand_center: tuple[float, float]) -> Detection:
    K = NUM_KEYPOINTS
    uv = np.full((K, 2), np.nan, np.float32)
    conf = np.zeros(K, np.float32)
    nb = len(uv_body)
    uv[:nb], conf[:nb] = uv_body, 0.9
    for side in ("left", "right"):
        sl = hand_slice(side)
        uv[sl] = np.asarray(hand_center) + np.linspace(-5, 5, 21)[:, None]
        conf[sl] = 0.8
    return Detection(uv, conf, np.full((K, 3), np.nan, np.float32), True, (0.8, 0.8))


def test_mask_rejects_keypoints_outside_a_synthetic_person_mask():
    # synthetic mask: a 100 x 200 px person rectangle at x 100..200, y 100..300, mask at half resolution
    mask = np.zeros((200, 150), bool)  # covers roi 0..300 x 0..400
    mask[50:150, 50:100] = True
    pm = PersonMask(mask, Box(0, 0, 300, 400), anchor=(150.0, 200.0), frame=0)
    body = np.tile([[150.0, 200.0]], (15, 1))
    body[keypoint_index("nose")] = [250.0, 200.0]  # outside the person
    lw, rw = keypoint_index("left_wrist"), keypoint_index("right_wrist")
    body[rw] = [20.0, 20.0]  # the right pose wrist lies outside, the left one inside
    det = _synthetic_detection(body, hand_center=(20.0, 20.0))  # hands far outside
    det.confidence[lw] = 0.0  # left pose wrist missing: the left hand is tested by its centroid
    det.uv_px[lw] = np.nan
    res = reject_outside_mask(det, pm)
    assert not res.frame_rejected
    nose = keypoint_index("nose")
    assert res.rejected[nose] and res.detection.confidence[nose] == 0
    assert np.isnan(res.detection.uv_px[nose]).all()
    assert res.rejected[hand_slice("left")].all() and res.rejected[hand_slice("right")].all()
    assert res.detection.hand_scores == (0.0, 0.0)
    assert res.rejected[rw] and res.detection.confidence[keypoint_index("left_shoulder")] == 0.9
    assert not np.delete(res.rejected[:15], [nose, rw]).any()
    # a hand on a pose wrist inside the mask is kept, even with its centroid outside
    body[rw] = [150.0, 200.0]
    res3 = reject_outside_mask(_synthetic_detection(body, hand_center=(20.0, 20.0)), pm)
    assert not res3.rejected[hand_slice("right")].any() and not res3.rejected[hand_slice("left")].any()
    # every torso keypoint outside -> the whole frame is rejected
    res2 = reject_outside_mask(_synthetic_detection(np.tile([[280.0, 380.0]], (15, 1)), (150, 200)), pm)
    assert res2.frame_rejected and (res2.detection.confidence == 0).all() and not res2.detection.found


def test_mask_is_propagated_with_the_anchor():
    mask = np.zeros((40, 40), bool)
    mask[10:20, 10:20] = True  # person at px 10..20 (scale 1)
    pm = PersonMask(mask, Box(0, 0, 40, 40), anchor=(15.0, 15.0), frame=0)
    pts = np.array([[15.0, 15.0], [30.0, 15.0], [np.nan, 1.0], [-5.0, 15.0]])
    np.testing.assert_array_equal(pm.contains(pts), [True, False, False, False])
    # the person moved 15 px to the right: the mask follows
    np.testing.assert_array_equal(pm.contains(pts, anchor_now=(30.0, 15.0)), [False, True, False, False])


def test_mask_from_probability_thresholds_and_dilates_in_full_image_pixels():
    prob = np.zeros((400, 200), np.float32)  # over roi x 100..300, y 0..800: 1 mask px = 1 x 2 image px
    prob[100:300, 50:150] = 0.8  # person at x 150..250, y 200..600
    roi = Box(100, 0, 300, 800)
    pm = mask_from_probability(prob, roi, threshold=0.5, dilate_px=20.0, anchor=(0, 0), frame=3)
    assert pm.frame == 3 and max(pm.mask.shape) <= 192
    pts = np.array([[200.0, 400.0], [240.0, 590.0], [262.0, 400.0], [290.0, 400.0], [200.0, 660.0]])
    np.testing.assert_array_equal(pm.contains(pts), [True, True, True, False, False])
    assert not mask_from_probability(prob, roi, 0.9, 20.0, (0, 0), 0).mask.any()


# --------------------------------------------------------------------------- tracking logic
def test_choose_demonstrator_prefers_central_large_person_and_obeys_seed():
    W, H = 1080, 1920
    subject = Box(350, 500, 700, 1300)
    bystander = Box(10, 350, 120, 740)
    frames = [[bystander, subject], [subject.expand(1.02), bystander], [subject]]
    assert prominence(subject, W, H) > prominence(bystander, W, H)
    track, tracks = choose_demonstrator(frames, W, H)
    assert track.boxes[0] == subject and len(tracks) == 2 and len(track.boxes) == 3
    seeded, _ = choose_demonstrator(frames, W, H, seed_box=Box(0, 300, 150, 800))
    assert seeded.boxes[0] == bystander
    none, _ = choose_demonstrator(frames, W, H, seed_box=Box(900, 1700, 1000, 1800))
    assert none is None


def test_tracker_rejects_identity_jumps_and_reacquires_nearest():
    tr = DemonstratorTracker(Box(400, 500, 700, 1300), 1080, 1920)
    assert tr.matches(Box(420, 510, 720, 1310))
    assert not tr.matches(Box(10, 350, 120, 740))  # the bystander
    tr.accept(Box(420, 510, 720, 1310))
    assert tr.box.center == pytest.approx((570.0, 910.0))
    roi = tr.roi()
    assert roi.x0 < tr.box.x0 and roi.x1 > tr.box.x1
    tr.miss()
    assert tr.roi().area > roi.area  # the search region grows while the person is missed
    assert tr.reacquire([Box(10, 350, 120, 740), Box(430, 520, 730, 1330)]) == Box(430, 520, 730, 1330)


def test_unknown_backend_or_mask_source_lists_valid_names():
    from h2h.errors import ConfigError
    from h2h.perception import PerceptionConfig

    with pytest.raises(UnknownNameError, match="mediapipe_holistic"):
        make_backend("openpose_9000")
    with pytest.raises(UnknownNameError, match="mediapipe_pose"):
        PerceptionConfig(backend="openpose_9000")
    with pytest.raises(UnknownNameError, match="selfie"):
        PerceptionConfig(mask_source="sam")
    with pytest.raises(ConfigError, match="mask_every_n"):
        PerceptionConfig(mask_every_n=0)
    import pickle

    cfg = PerceptionConfig(seed_box_xyxy=(1.0, 2.0, 3.0, 4.0))
    assert pickle.loads(pickle.dumps(cfg)) == cfg  # travels to worker processes


@pytest.mark.parametrize(("roi", "max_side"), [((100.3, 200.7, 901.2, 1301.9), 512),  # 1 halving
                                              ((0.0, 0.0, 1080.0, 1920.0), 256),  # 2 halvings
                                              ((10.0, 10.0, 300.0, 400.0), 512)])  # no downscale
def test_crop_resized_maps_pixels_back_and_matches_area_resize(roi, max_side):
    """The fast (2x2 halvings + bilinear) downscale keeps the crop -> image mapping exact and is
    close to a single INTER_AREA resize on a smooth image."""
    import cv2

    from h2h.perception.mediapipe_backend import crop_resized

    H, W = 1920, 1080
    yy, xx = np.mgrid[0:H, 0:W]
    rgb = np.stack([(xx * 255 // W), (yy * 255 // H), ((xx + yy) % 256)], -1).astype(np.uint8)  # (H, W, 3)
    rgb[..., 2] = cv2.GaussianBlur(rgb[..., 2], (0, 0), 6)
    crop, used = crop_resized(rgb, Box(*roi), max_side)
    h, w = crop.shape[:2]
    assert max(h, w) <= max_side
    assert used.x0 <= roi[0] + 1 and used.y0 <= roi[1] + 1 and used.x1 <= W and used.y1 <= H
    # a crop pixel centre maps back into the full image through the used box (isotropic)
    sx, sy = used.width / w, used.height / h
    assert abs(sx - sy) / sx < 0.01
    ref = cv2.resize(rgb[int(used.y0):int(used.y1), int(used.x0):int(used.x1)], (w, h),
                     interpolation=cv2.INTER_AREA)
    diff = np.abs(crop.astype(int) - ref.astype(int))[2:-2, 2:-2]  # borders differ by the filter support
    assert np.median(diff) <= 1 and np.percentile(diff, 99) <= 4
