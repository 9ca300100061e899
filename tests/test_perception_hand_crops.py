"""The first pass's crops of missed hands (:class:`h2h.perception.hand_landmarks.HandCrops`).

The second hand pass runs the landmark model on these crops instead of decoding the frames again,
so a crop must give the model the same input as the whole frame, to the bit, and the cache must
say "not here" whenever it cannot (box outside the crop, no pose wrist, budget spent).
"""

from __future__ import annotations

import numpy as np

from h2h.artifacts import BODY_KEYPOINTS, KEYPOINT_NAMES, hand_slice
from h2h.perception.hand_landmarks import HandBox, HandCrops, box_footprint, warp_box

W, H = 640, 480
NUM_KEYPOINTS = len(KEYPOINT_NAMES)


def _image(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3), np.uint8)


def _detection(wrist_px=(300.0, 200.0), hands=(), wrists=("left", "right")):
    """(uv (57, 2), conf (57,)): shoulders 120 px apart, both elbows 60 px above the wrist."""
    uv = np.full((NUM_KEYPOINTS, 2), np.nan)
    conf = np.zeros(NUM_KEYPOINTS)
    for name, xy in (("left_shoulder", (240.0, 100.0)), ("right_shoulder", (360.0, 100.0))):
        uv[BODY_KEYPOINTS.index(name)] = xy
        conf[BODY_KEYPOINTS.index(name)] = 0.9
    for side in wrists:
        uv[BODY_KEYPOINTS.index(f"{side}_wrist")] = wrist_px
        uv[BODY_KEYPOINTS.index(f"{side}_elbow")] = (wrist_px[0], wrist_px[1] - 60.0)
        conf[[BODY_KEYPOINTS.index(f"{side}_wrist"), BODY_KEYPOINTS.index(f"{side}_elbow")]] = 0.9
    for side in hands:
        conf[hand_slice(side)] = 0.8
    return uv, conf


def test_a_crop_holding_the_footprint_warps_like_the_whole_frame():
    rng = np.random.default_rng(1)
    img = _image()
    tested = 0
    for _ in range(300):
        box = HandBox(rng.uniform([-40, -40], [W + 40, H + 40]), float(rng.uniform(10, 300)),
                      float(rng.uniform(-np.pi, np.pi)))
        full, M = warp_box(img, box, 64)
        lo, hi = box_footprint(box, 64)
        x0, y0 = (int(max(v - rng.integers(0, 30), 0)) for v in lo)
        x1, y1 = int(min(hi[0] + 1 + rng.integers(0, 30), W)), int(min(hi[1] + 1 + rng.integers(0, 30), H))
        if x1 <= x0 or y1 <= y0:
            continue
        part, M2 = warp_box(img[y0:y1, x0:x1], box, 64, (x0, y0))
        np.testing.assert_array_equal(part, full)
        np.testing.assert_array_equal(M2, M)
        tested += 1
    assert tested > 200


def test_the_footprint_holds_every_sampled_pixel():
    """Pixels outside the footprint do not change the warp; one inside it does."""
    img = _image()
    box = HandBox(np.array([320.0, 240.0]), 150.0, 0.4)
    lo, hi = box_footprint(box, 64)
    outside = img.copy()
    mask = np.ones((H, W), bool)
    mask[int(lo[1]):int(hi[1]) + 1, int(lo[0]):int(hi[0]) + 1] = False
    outside[mask] = 0
    np.testing.assert_array_equal(warp_box(outside, box, 64)[0], warp_box(img, box, 64)[0])
    centre = img.copy()
    centre[230:250, 310:330] = 255 - centre[230:250, 310:330]
    assert not np.array_equal(warp_box(centre, box, 64)[0], warp_box(img, box, 64)[0])


def test_crops_are_kept_only_for_missed_hands_with_a_pose_wrist():
    crops = HandCrops()
    img = _image()
    crops.keep(0, img, *_detection(hands=("left",)))  # left found: only the right is kept
    crops.keep(1, img, *_detection(wrists=("left",)))  # no right wrist: only the left
    uv, conf = _detection()
    uv[BODY_KEYPOINTS.index("left_wrist")] = np.nan  # a wrist without a position is no wrist
    crops.keep(2, img, uv, conf)
    assert sorted(crops.crops) == [(0, "right"), (1, "left"), (2, "right")]
    (x0, y0), crop = crops.crops[(0, "right")]
    reach = max(2.0 * 60.0, 1.25 * 120.0, 96.0)  # forearms, shoulder widths, floor
    assert (x0, y0) == (int(300 - reach), int(200 - reach))
    np.testing.assert_array_equal(crop, img[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]])
    assert crop.shape[:2] == (2 * reach + 1, 2 * reach + 1)
    assert crops.nbytes == 3 * crop.nbytes


def test_region_is_none_unless_the_crop_holds_the_box():
    crops = HandCrops()
    img = _image()
    crops.keep(5, img, *_detection(wrist_px=(300.0, 200.0)))
    near = HandBox(np.array([310.0, 210.0]), 80.0, 0.3)
    kept = crops.region(5, "left", near, 64)
    assert kept is not None
    np.testing.assert_array_equal(warp_box(kept[0], near, 64, kept[1])[0], warp_box(img, near, 64)[0])
    assert crops.region(5, "left", HandBox(np.array([520.0, 200.0]), 80.0, 0.3), 64) is None  # past the crop
    assert crops.region(6, "left", near, 64) is None  # no crop of that frame


def test_a_crop_cut_by_the_image_edge_serves_boxes_past_that_edge():
    crops = HandCrops()
    img = _image()
    crops.keep(0, img, *_detection(wrist_px=(30.0, 300.0)))
    (x0, _), _ = crops.crops[(0, "left")]
    assert x0 == 0
    box = HandBox(np.array([10.0, 300.0]), 120.0, 0.2)  # reaches past the left edge
    kept = crops.region(0, "left", box, 64)
    assert kept is not None
    np.testing.assert_array_equal(warp_box(kept[0], box, 64, kept[1])[0], warp_box(img, box, 64)[0])


def test_the_budget_stops_keeping_and_counts_what_it_left_out():
    img = _image()
    one = HandCrops()
    one.keep(0, img, *_detection(wrists=("left",)))
    budget = HandCrops(budget_mb=2.5 * one.nbytes / 2**20)
    for i in range(4):
        budget.keep(i, img, *_detection(wrists=("left",)))
    assert sorted(budget.crops) == [(0, "left"), (1, "left")] and budget.dropped == 2
    assert budget.nbytes <= budget.budget_bytes
    none = HandCrops(budget_mb=0)
    none.keep(0, img, *_detection())
    assert not none.crops and none.dropped == 2


def test_found_hands_are_not_kept():
    crops = HandCrops()
    crops.keep(0, _image(), *_detection(hands=("left", "right")))
    assert not crops.crops
