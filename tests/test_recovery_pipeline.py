"""recover_from_views on synthetic captures: MPJPE targets, monocular fallback, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.artifacts import BODY_KEYPOINTS, KEYPOINT_NAMES
from h2h.errors import CalibrationError, NoPersonFoundError
from h2h.recovery.bones import bone_lengths
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.evaluation import mpjpe_mm
from h2h.recovery.monocular import place_monocular
from h2h.recovery.pipeline import recover_from_views
from h2h.synthetic.capture import make_synthetic_capture


@pytest.fixture(scope="module")
def capture():
    return make_synthetic_capture("bimanual", seconds=2.0, fps=30.0, num_cameras=4, noise_px=2.0, seed=1)


def test_mpjpe_targets_4_and_2_views(capture):
    gt = capture.positions_gt_m
    r4 = recover_from_views(capture.keypoints_2d, capture.calibration, evaluate=False, source="synthetic")
    m4 = mpjpe_mm(r4.skeleton.positions_m, gt, r4.skeleton.valid)
    assert m4["body"] <= 10.0 and m4["hands"] <= 10.0
    assert r4.skeleton.valid.mean() > 0.99 and r4.skeleton.source == "synthetic"
    two = capture.with_cameras(capture.camera_names[1:3])
    r2 = recover_from_views(two.keypoints_2d, two.calibration, evaluate=False)
    m2 = mpjpe_mm(r2.skeleton.positions_m, gt, r2.skeleton.valid)
    assert m2["body"] <= 20.0 and m2["hands"] <= 20.0
    # smoothing must help, not hurt
    raw = recover_from_views(capture.keypoints_2d, capture.calibration, RecoveryConfig(smooth=False),
                             evaluate=False)
    assert m4["all"] < mpjpe_mm(raw.skeleton.positions_m, gt, raw.skeleton.valid)["all"]


def test_summary_has_reprojection_and_loo(capture):
    r = recover_from_views(capture.keypoints_2d, capture.calibration)
    s = r.summary
    assert s["frames"] == 60 and s["views"] == list(capture.camera_names)
    for key in ("reprojection_px", "loo_reprojection_px"):
        for part in ("shoulders", "elbows", "wrists", "left_hand", "right_hand"):
            assert 0.5 < s[key][part] < 8.0, (key, part, s[key][part])  # ~2 px noise
    assert s["loo_reprojection_px"]["wrists"] > s["reprojection_px"]["wrists"]  # held-out is harder
    assert set(s["detection_rate"]) == set(capture.camera_names)


def test_monocular_placement_recovers_depth(capture):
    cam = capture.calibration[capture.camera_names[1]]
    vk = capture.keypoints_2d[cam.name]
    gt = capture.positions_gt_m
    lengths = bone_lengths(gt, np.ones(gt.shape[:2], bool))
    pl = place_monocular(cam, vk.uv_px, vk.confidence, vk.world_landmarks_m, lengths)
    depth_gt = cam.world_to_cam(gt)[..., 2]
    depth = cam.world_to_cam(pl.points_world_m)[..., 2]
    err = np.abs(depth - depth_gt)[pl.valid]
    assert pl.valid.mean() > 0.8
    assert np.median(err) < 0.05  # metres, at ~3 m distance
    # a wrong scale prior moves the body in depth proportionally (depth comes from bone lengths)
    far = place_monocular(cam, vk.uv_px, vk.confidence, vk.world_landmarks_m, lengths * 1.2)
    ratio = np.nanmedian(cam.world_to_cam(far.points_world_m)[..., 2] / depth)
    assert ratio == pytest.approx(1.2, rel=0.03)


def test_person_in_one_view_only_gives_monocular_frames(capture):
    views = dict(capture.keypoints_2d)
    names = list(views)
    T = capture.skeleton_gt.num_frames
    hidden = slice(20, 40)  # in these frames only the first camera sees the person
    for n in names[1:]:
        v = views[n]
        uv, conf, st = v.uv_px.copy(), v.confidence.copy(), v.status.copy()
        uv[hidden], conf[hidden], st[hidden] = np.nan, 0.0, "no_person"
        views[n] = type(v)(camera=v.camera, image_size=v.image_size, frame_index=v.frame_index,
                           timestamps_s=v.timestamps_s, uv_px=uv, confidence=conf,
                           world_landmarks_m=v.world_landmarks_m, box_xyxy=v.box_xyxy, status=st,
                           source="synthetic")
    r = recover_from_views(views, capture.calibration, evaluate=False)
    st = r.skeleton.frame_status
    assert (st[hidden] == "monocular").all()
    assert (st[:15] != "monocular").all()
    nb = len(BODY_KEYPOINTS)
    err = np.linalg.norm(r.skeleton.positions_m[hidden, :nb] - capture.positions_gt_m[hidden, :nb], axis=-1)
    assert np.nanmedian(err) < 0.08
    assert r.skeleton.valid[hidden, :nb].mean() > 0.9
    assert T == len(st)


def test_bad_inputs(capture):
    views = capture.keypoints_2d
    names = list(views)
    with pytest.raises(CalibrationError, match="not calibrated"):
        recover_from_views(views, capture.calibration.subset(names[:3]))
    v = views[names[0]]
    wrong = dict(views)
    wrong[names[0]] = type(v)(camera=v.camera, image_size=(640, 480), frame_index=v.frame_index,
                              timestamps_s=v.timestamps_s, uv_px=v.uv_px, confidence=v.confidence,
                              world_landmarks_m=v.world_landmarks_m, box_xyxy=v.box_xyxy, status=v.status)
    with pytest.raises(CalibrationError, match="image sizes"):
        recover_from_views(wrong, capture.calibration)
    empty = {}
    for n, v in views.items():
        e = type(v).empty(n, v.image_size, v.num_frames)
        e.timestamps_s = v.timestamps_s
        e.status[:] = "no_person"
        empty[n] = e
    with pytest.raises(NoPersonFoundError, match="no person found"):
        recover_from_views(empty, capture.calibration)


def _hide(views, frames, keypoints=slice(None)):
    out = {}
    for n, v in views.items():
        uv, conf = v.uv_px.copy(), v.confidence.copy()
        uv[frames, keypoints], conf[frames, keypoints] = np.nan, 0.0
        out[n] = type(v)(camera=v.camera, image_size=v.image_size, frame_index=v.frame_index,
                         timestamps_s=v.timestamps_s, uv_px=uv, confidence=conf,
                         world_landmarks_m=v.world_landmarks_m, box_xyxy=v.box_xyxy, status=v.status,
                         source="synthetic")
    return out


def test_short_gap_is_interpolated_long_gap_fails(capture):
    views = _hide(capture.keypoints_2d, slice(30, 33))  # 3 frames: nobody detected anywhere
    r = recover_from_views(views, capture.calibration, evaluate=False)
    st = r.skeleton.frame_status
    assert (st[30:33] == "interpolated").all() and r.skeleton.valid[30:33].all()
    err = np.linalg.norm(r.skeleton.positions_m[30:33] - capture.positions_gt_m[30:33], axis=-1)
    assert np.median(err) < 0.02  # metres: linear fill over 0.1 s
    assert (r.skeleton.views_used[30:33] == 0).all()  # filled keypoints claim no view
    views = _hide(capture.keypoints_2d, slice(20, 30))  # 10 frames: too long to fill
    r = recover_from_views(views, capture.calibration, evaluate=False)
    assert (r.skeleton.frame_status[20:30] == "failed").all()
    assert np.isnan(r.skeleton.positions_m[20:30]).all() and not r.skeleton.valid[20:30].any()
    assert "no keypoint" in r.skeleton.frame_status_reason[25]


def test_hand_seen_by_one_view_is_anchored_at_its_wrist(capture):
    from h2h.artifacts import hand_slice

    hs = hand_slice("right")
    names = list(capture.keypoints_2d)
    views = dict(capture.keypoints_2d)
    views.update(_hide({n: views[n] for n in names[1:]}, slice(10, 50), hs))  # only view 0 sees it
    r = recover_from_views(views, capture.calibration, RecoveryConfig(smooth=False), evaluate=False)
    skel = r.skeleton
    seen = capture.keypoints_2d[names[0]].confidence[10:50, hs.start] > 0
    placed = skel.valid[10:50, hs][seen]
    assert placed.mean() > 0.95
    assert (skel.views_used[10:50, hs][seen][placed] == 1).all()  # bit 0 only: monocular hand
    err = np.linalg.norm(skel.positions_m[10:50, hs] - capture.positions_gt_m[10:50, hs], axis=-1)[seen]
    assert np.nanmedian(err) < 0.03  # metres (world landmarks carry 1 cm noise)
    assert np.isnan(skel.reprojection_px[10:50, hs][seen]).all()  # no multi-view reprojection claimed


def test_spike_rejection_removes_single_bad_detections(capture):
    """Two views cannot vote out a bad detection; the temporal spike test must (synthetic)."""
    import copy

    two = capture.with_cameras(capture.camera_names[1:3])
    views = {n: copy.deepcopy(v) for n, v in two.keypoints_2d.items()}
    v = views[two.camera_names[0]]
    rng = np.random.default_rng(7)
    frames = np.array([8, 20, 33, 47])
    body = rng.integers(0, len(BODY_KEYPOINTS), size=(frames.size, 3))
    for f, ks in zip(frames, body, strict=True):
        v.uv_px[f, ks] += np.array([60.0, -45.0])  # 75 px off in one view
    gt = capture.positions_gt_m
    nb = len(BODY_KEYPOINTS)

    def body_err(cfg, spiked=False):
        r = recover_from_views(views, two.calibration, cfg, evaluate=False)
        e = np.linalg.norm(r.skeleton.positions_m[:, :nb] - gt[:, :nb], axis=-1)
        if spiked:  # the spiked samples themselves [mm]
            return 1e3 * np.max([e[f, k] for f, ks in zip(frames, body, strict=True) for k in ks])
        return np.nanpercentile(e, 99) * 1e3, np.nanmean(e) * 1e3

    p99_on, mean_on = body_err(RecoveryConfig(model_fit=False))
    p99_off, mean_off = body_err(RecoveryConfig(spike_threshold_m=None, model_fit=False))
    assert p99_on < 0.6 * p99_off, (p99_on, p99_off)
    assert mean_on < mean_off
    # The articulated fit rejects them on its own (robust reprojection loss), whatever its
    # initialisation, and its robust temporal prior does not drag the clip's fast last 0.25 s
    # (head accelerations ~40 m/s^2): with a Gaussian prior the spikes were fixed but p99 was
    # 27 mm, all of it lag on those frames (measured: 19.7 mm with the robust prior).
    p99_model, mean_model = body_err(RecoveryConfig(spike_threshold_m=None))
    assert p99_model < 0.6 * p99_off and mean_model < mean_off, (p99_model, mean_model)
    assert body_err(RecoveryConfig(spike_threshold_m=None), spiked=True) < 20.0  # 75 px ~ 60 mm


def test_refinement_keeps_the_body_and_hand_models_apart(capture):
    """The rotation refinement fits each detector's own points, so taking the hand model's wrist
    as the body wrist (``wrist_from_hand``) must not change the refined cameras; the LOO wrist
    error is reported per source of the held-out observation."""
    import copy

    views = {n: copy.deepcopy(v) for n, v in capture.keypoints_2d.items()}
    hw = KEYPOINT_NAMES.index("left_hand_wrist")
    views[capture.camera_names[0]].uv_px[:, hw] += np.array([12.0, 0.0])  # the models disagree in one view
    # the per-keypoint path: what is tested is the refinement and the LOO split, not the model fit
    on = recover_from_views(views, capture.calibration,
                            RecoveryConfig(wrist_from_hand=True, model_fit=False)).summary
    off = recover_from_views(views, capture.calibration,
                             RecoveryConfig(wrist_from_hand=False, model_fit=False)).summary
    assert on["extrinsic_refinement"]["applied"]
    rot_on, rot_off = on["extrinsic_refinement"]["rotation_deg"], off["extrinsic_refinement"]["rotation_deg"]
    assert rot_on == pytest.approx(rot_off, abs=1e-12)
    src_on, src_off = on["loo_wrists_px_by_source"], off["loo_wrists_px_by_source"]
    assert src_off["hand_model"] is None and src_off["hand_model_fraction"] == 0.0
    assert src_off["body_model"] == pytest.approx(off["loo_reprojection_px"]["wrists"])
    assert 0.8 < src_on["hand_model_fraction"] <= 1.0
    assert 0.5 < src_on["hand_model"] < 20.0


def test_refine_keypoints_are_names_and_a_typo_is_a_clear_error():
    from h2h.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="left_elbw"):
        RecoveryConfig(refine_keypoints=("left_shoulder", "left_elbw"))
    assert "left_hand_middle_mcp" in RecoveryConfig().refine_keypoints
