"""Perception on real pose2sim-single frames (a few frames per view; skipped without the data).

cam01 shows the subject from the front with a bystander at the image's left edge; cam03 shows
the subject from behind. Facts checked: the demonstrator is the lab subject (the bystander is
found but not chosen, and the box never jumps to it), left/right are the subject's, hands sit
on the matching pose wrists, every detected keypoint lies in the image.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path

N_FRAMES = 10


def _frames(name: str, n: int):
    import av

    path = shared_path("pose2sim-single", "videos", f"{name}.mp4")
    out = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for i, frame in enumerate(container.decode(stream)):
            if i >= n:
                break
            out.append((i, float(frame.time), frame.to_ndarray(format="rgb24")))
    return out


@pytest.fixture(scope="module")
def cam01():
    from h2h.perception import PerceptionConfig, detect_view

    frames = _frames("cam01", N_FRAMES)
    H, W = frames[0][2].shape[:2]
    cfg = PerceptionConfig(acquire_window=N_FRAMES, acquire_frames=2)
    timings: dict[str, float] = {}
    vk = detect_view(frames, "cam01", (W, H), cfg, timings=timings)
    return vk, frames, timings


def test_demonstrator_is_the_lab_subject_not_the_bystander(cam01):
    from h2h.perception.backend import Box
    from h2h.perception.tracking import prominence

    vk, frames, _ = cam01
    W, H = vk.image_size
    assert vk.num_frames == N_FRAMES and (vk.status == "ok").mean() >= 0.8
    tracks = vk.extra["candidate_tracks_xyxy"]  # (N, 5) first box + score, best first
    assert len(tracks) >= 2, "the person finder should see the bystander too"
    subject, bystander = Box(*tracks[0, :4]), Box(*tracks[1, :4])
    assert subject.area > bystander.area
    assert prominence(subject, W, H) > prominence(bystander, W, H)
    assert bystander.center[0] < 0.2 * W  # the bystander stands at the image's left edge
    ok = vk.status == "ok"
    centers = 0.5 * (vk.box_xyxy[ok, :2] + vk.box_xyxy[ok, 2:])  # (T_ok, 2)
    heights = vk.box_xyxy[ok, 3] - vk.box_xyxy[ok, 1]
    # stable: the box centre moves little over 10 frames at 60 fps and stays on the subject
    assert np.ptp(centers[:, 0]) < 0.25 * np.median(heights)
    assert all(Box(*b).iou(bystander) == 0.0 for b in vk.box_xyxy[ok])
    assert all(Box(*b).iou(subject) > 0.5 for b in vk.box_xyxy[ok])


def test_uv_in_image_and_confidence_semantics(cam01):
    vk, _, _ = cam01
    W, H = vk.image_size
    det = vk.confidence > 0
    assert det.any()
    u, v = vk.uv_px[..., 0][det], vk.uv_px[..., 1][det]
    assert (u >= 0).all() and (u <= W - 1).all() and (v >= 0).all() and (v <= H - 1).all()
    assert np.isnan(vk.uv_px[~det]).all()
    body_rate = vk.detection_rate()["body"]
    assert body_rate >= 0.8
    wl = vk.world_landmarks_m[vk.status == "ok", :15]
    assert np.isfinite(wl).all() and np.abs(wl).max() < 2.0  # hip-centred metres


def test_hand_world_landmarks_sit_on_the_pose_wrist_at_metric_scale(cam01):
    from h2h.artifacts import hand_slice, keypoint_index

    vk, _, _ = cam01
    checked = 0
    for side in ("left", "right"):
        sl = hand_slice(side)
        have = (vk.confidence[:, sl.start] > 0) & np.isfinite(vk.world_landmarks_m[:, sl.start]).all(axis=1)
        if not have.any():
            continue
        wrist = vk.world_landmarks_m[have, keypoint_index(f"{side}_wrist")]
        np.testing.assert_allclose(vk.world_landmarks_m[have, sl.start], wrist, atol=1e-5)
        mcp = vk.world_landmarks_m[have, keypoint_index(f"{side}_hand_middle_mcp")]
        palm_m = np.linalg.norm(mcp - wrist, axis=-1)
        assert 0.03 < np.median(palm_m) < 0.2, f"{side} palm length {np.median(palm_m):.3f} m"
        checked += 1
    assert checked >= 1


def test_handedness_is_the_subjects_in_a_front_view(cam01):
    from h2h.artifacts import hand_slice, keypoint_index

    vk, _, _ = cam01
    ls, rs = keypoint_index("left_shoulder"), keypoint_index("right_shoulder")
    both = (vk.confidence[:, ls] > 0) & (vk.confidence[:, rs] > 0)
    # front view: the subject's left shoulder appears on the image's right
    assert (vk.uv_px[both, ls, 0] > vk.uv_px[both, rs, 0]).mean() >= 0.8
    found_any = False
    for side, other in (("left", "right"), ("right", "left")):
        hw = hand_slice(side).start
        have = vk.confidence[:, hw] > 0
        if not have.any():
            continue
        found_any = True
        own = np.linalg.norm(vk.uv_px[have, hw] - vk.uv_px[have, keypoint_index(f"{side}_wrist")], axis=-1)
        cross = np.linalg.norm(vk.uv_px[have, hw] - vk.uv_px[have, keypoint_index(f"{other}_wrist")], axis=-1)
        assert (own < cross).all(), f"{side} hand is nearer the {other} pose wrist"
        assert np.median(own) < 60.0  # px, at 1080x1920
    assert found_any, "no hand found in 10 frames of cam01"


def test_handedness_in_a_back_view():
    from h2h.artifacts import keypoint_index
    from h2h.perception.registry import make_backend

    backend = make_backend("mediapipe_holistic", hand_refine=False, static=True)
    ls, rs = keypoint_index("left_shoulder"), keypoint_index("right_shoulder")
    try:
        for _, _, rgb in _frames("cam03", 3)[::2]:
            det = backend.detect(rgb, None)
            assert det.found and det.confidence[ls] > 0 and det.confidence[rs] > 0
            # seen from behind, the subject's left shoulder is on the image's left
            assert det.uv_px[ls, 0] < det.uv_px[rs, 0]
    finally:
        backend.close()


def test_seed_box_selects_the_bystander_instead(cam01):
    from h2h.perception.backend import Box
    from h2h.perception.tracking import PersonFinder, choose_demonstrator

    vk, frames, _ = cam01
    W, H = vk.image_size
    finder = PersonFinder()
    try:
        boxes = finder.find(frames[0][2])
    finally:
        finder.close()
    seed = Box(*vk.extra["candidate_tracks_xyxy"][1, :4]).expand(1.1)
    track, _ = choose_demonstrator([boxes], W, H, seed_box=seed)
    assert track is not None and track.boxes[0].center[0] < 0.2 * W


def test_person_finders_share_one_static_graph_with_the_same_results(cam01):
    """The process's static-mode Pose graph keeps nothing from image to image: a finder that runs
    after another one searched other frames finds exactly what it found first."""
    from h2h.perception.tracking import PersonFinder

    _, frames, _ = cam01
    first, second = PersonFinder(), PersonFinder(tiles=(1, 1))
    assert first._pose is second._pose
    before = first.find(frames[0][2])
    second.find(frames[-1][2])
    second.find(frames[len(frames) // 2][2])
    assert before and first.find(frames[0][2]) == before


def test_save_load_and_timings(cam01, tmp_path):
    from h2h.perception import ViewKeypoints

    vk, _, timings = cam01
    back = ViewKeypoints.load(vk.save(tmp_path / "cam01.npz"))
    np.testing.assert_array_equal(back.uv_px, vk.uv_px)
    np.testing.assert_array_equal(back.status, vk.status)
    assert timings["frames"] == N_FRAMES and timings["pose"] > 0 and timings["total"] >= timings["pose"]


def test_wrong_frame_size_is_a_clear_error():
    from h2h.errors import PerceptionError
    from h2h.perception import detect_view

    frames = [(0, 0.0, np.zeros((100, 80, 3), np.uint8))]
    with pytest.raises(PerceptionError, match="expected 1080x1920"):
        detect_view(frames, "cam01", (1080, 1920))


def test_no_person_is_an_error_or_a_status():
    from h2h.errors import NoPersonFoundError
    from h2h.perception import PerceptionConfig, detect_view

    frames = [(i, i / 30, np.full((240, 160, 3), 90, np.uint8)) for i in range(3)]
    cfg = PerceptionConfig(acquire_window=3, acquire_frames=1)
    with pytest.raises(NoPersonFoundError, match="cam_empty"):
        detect_view(frames, "cam_empty", (160, 240), cfg)
    vk = detect_view(frames, "cam_empty", (160, 240), cfg, require_person=False)
    assert list(vk.status) == ["no_person"] * 3 and (vk.confidence == 0).all()


def test_pose_person_mask_keeps_the_subject_and_rejects_shifted_keypoints():
    from h2h.perception.backend import Box
    from h2h.perception.mask import mask_from_probability, reject_outside_mask
    from h2h.perception.registry import make_backend

    _, _, rgb = _frames("cam04", 1)[0]
    backend = make_backend("mediapipe_holistic", hand_refine=False, static=True, segmentation=True)
    try:
        full = backend.detect(rgb, None)
        roi = Box(*full.box_xyxy).expand(1.35)
        det = backend.detect(rgb, roi)
    finally:
        backend.close()
    assert det.found and det.person_mask is not None
    prob, mask_roi = det.person_mask
    height = float(det.box_xyxy[3] - det.box_xyxy[1])
    pm = mask_from_probability(prob, mask_roi, 0.5, 0.04 * height, (0.0, 0.0), 0)
    kept = reject_outside_mask(det, pm)
    n = int((det.confidence > 0).sum())
    assert not kept.frame_rejected and kept.rejected.sum() <= 0.1 * n
    # the same skeleton moved sideways by 0.6 body heights onto the background: rejected
    shifted = det._replace(uv_px=det.uv_px + np.array([0.6 * height, 0.0], np.float32))
    res = reject_outside_mask(shifted, pm)
    assert res.frame_rejected and (res.detection.confidence == 0).all()


def test_track_survives_a_gap_without_the_person():
    from h2h.perception import PerceptionConfig, detect_view

    frames = _frames("cam01", 10)
    rgb0 = frames[0][2]
    grey = np.full_like(rgb0, 110)
    seq = frames[:5] + [(100 + k, 10.0 + k, grey) for k in range(3)] + frames[5:]
    cfg = PerceptionConfig(acquire_window=5, acquire_frames=1, reacquire_after=2)
    vk = detect_view(seq, "cam01", (rgb0.shape[1], rgb0.shape[0]), cfg)
    assert list(vk.frame_index) == [f[0] for f in seq]
    assert (vk.status[:5] == "ok").all()
    assert (vk.status[5:8] == "no_person").all() and (vk.confidence[5:8] == 0).all()
    assert np.isnan(vk.box_xyxy[5:8]).all()
    assert (vk.status[8:] == "ok").sum() >= 4  # found again after the gap
