"""An output rate the capture rate is an integer multiple of: every captured frame enters the fit; other
rates keep the output timeline (SYNTHETIC captures).

Recreates pose2sim-single at 30 fps: a hand seen by one view on every second frame of a 60 fps
capture and by all views on the others. Stacking only the output instants (every second frame)
left that hand to one view on consecutive frames; the recovery at 30 fps must be the recovery at
60 fps at the common instants.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from h2h.artifacts import Session, hand_slice
from h2h.errors import H2HError
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.pipeline import (
    evaluate_recovery,
    recover_at_output_rate,
    recover_from_views,
    recover_session,
)
from h2h.recovery.stack import (
    FRAME_EXTRA_AXIS,
    at_output_times,
    capture_fps,
    capture_rate_config,
    stack_views,
)
from h2h.synthetic.capture import make_synthetic_capture, save_synthetic_session

_ONE_VIEW = np.arange(16, 44, 2)  # 60 fps frames where only the first camera sees the left hand


@pytest.fixture(scope="module")
def capture_60():
    cap = make_synthetic_capture("bimanual", seconds=1.0, fps=60.0, num_cameras=4, noise_px=1.0, seed=3,
                                 image_size=(320, 240), hand_dropout=0.0)
    hs = hand_slice("left")
    for name in cap.camera_names[1:]:
        v = cap.keypoints_2d[name]
        v.confidence[_ONE_VIEW, hs] = 0.0
        v.uv_px[_ONE_VIEW, hs] = np.nan
    return cap


def test_output_at_30_fps_is_the_60_fps_recovery_at_its_instants(capture_60):
    cap = capture_60
    r60, _ = recover_at_output_rate(cap.keypoints_2d, cap.calibration, RecoveryConfig())
    r30, _ = recover_at_output_rate(cap.keypoints_2d, cap.calibration, RecoveryConfig(output_fps=30.0),
                                    find=lambda requests, gate: [None] * len(requests))
    s60, s30 = r60.skeleton, r30.skeleton
    assert s60.fps == pytest.approx(60.0) and s30.fps == pytest.approx(30.0)
    assert s30.num_frames == 30 and r30.summary["frames"] == 30 and r30.summary["fit_frames"] == 60
    np.testing.assert_allclose(s30.timestamps_s, s60.timestamps_s[::2], atol=1e-9)
    np.testing.assert_array_equal(s30.positions_m, s60.positions_m[::2])
    np.testing.assert_array_equal(s30.frame_status, s60.frame_status[::2])
    np.testing.assert_array_equal(s30.extra["model_frame_params"], s60.extra["model_frame_params"][::2])
    assert s30.extra["left_right_swapped"].shape == (4, 30) and r30.fit.theta.shape[0] == 30
    for k, v in s60.extra.items():  # each per-frame extra at the output's frames, none left at the fit's
        if k in FRAME_EXTRA_AXIS:
            np.testing.assert_array_equal(s30.extra[k], np.take(v, np.arange(0, 60, 2), FRAME_EXTRA_AXIS[k]))
        else:
            assert 60 not in np.shape(s30.extra[k]), f"{k} has a frame axis: add it to FRAME_EXTRA_AXIS"
    assert sum(r30.summary["frame_status"].values()) == 30 and r30.summary["model"]["frames"] == 30
    # the summary names the fit's timeline for what it is
    assert r30.summary["alignment"]["fps"] == pytest.approx(30.0)
    assert r30.summary["alignment_fit"]["fps"] == pytest.approx(60.0)
    redetection = r30.summary["hand_redetection"]
    assert "fit_frames_recovered" in redetection and "frames_recovered" not in redetection
    # the left hand where the 30 fps instants have one view of it is about as good as where all four
    # see it (fitting the output instants only: 33.8 mm median there against 9.9 mm elsewhere; with
    # every captured frame 11.3 mm against 10.9 mm)
    hs = hand_slice("left")
    err = np.linalg.norm(s30.positions_m[:, hs] - cap.positions_gt_m[::2, hs], axis=-1)  # (30, 21)
    one = np.isin(np.arange(30), _ONE_VIEW // 2)
    assert np.median(err[one]) < 1.5 * np.median(err[~one])
    # leave-one-view-out refits as the skeleton was fitted: at 60 fps on every captured frame (it
    # refitted and scored the 30 fps output rows alone, the one-view hand frames of the old path)
    evaluate_recovery(r60, RecoveryConfig())
    evaluate_recovery(r30, RecoveryConfig(output_fps=30.0))
    assert r30.summary["loo_fps"] == pytest.approx(60.0) and r30.fit_recovery is not None
    for k in ("loo_reprojection_px", "loo_reprojection_px_per_keypoint",
              "loo_reprojection_px_raw_triangulation"):
        assert r30.summary[k] == r60.summary[k], k


def test_recover_session_at_30_fps_fits_every_captured_frame(tmp_path):
    """The session path (what ``h2h recover`` runs): output_fps 30 of a 60 fps capture."""
    cap = make_synthetic_capture("grasp", seconds=0.4, fps=60.0, num_cameras=3, noise_px=1.0, seed=5,
                                 image_size=(320, 240))
    session = Session.load(save_synthetic_session(cap, tmp_path))
    data = session.to_dict(relative_to=tmp_path)
    data["output_fps"] = 30.0
    config = RecoveryConfig(output_fps=30.0, redetect_hands=False, refine_extrinsics=False)
    res = recover_session(Session.from_dict(data, root=tmp_path), tmp_path / "s.npz", workers=1,
                          config=config)
    ref, _ = recover_at_output_rate(cap.keypoints_2d, cap.calibration, config)
    assert res.summary["fps"] == pytest.approx(30.0) and res.summary["fit_fps"] == pytest.approx(60.0)
    np.testing.assert_array_equal(res.skeleton.positions_m, ref.skeleton.positions_m)
    assert "loo_reprojection_px" in res.summary


def test_capture_rate_config_only_for_an_integer_multiple(capture_60):
    views = capture_60.keypoints_2d
    assert capture_fps(views) == pytest.approx(60.0)
    for same in (RecoveryConfig(), RecoveryConfig(output_fps=25.0), RecoveryConfig(output_fps=50.0)):
        assert capture_rate_config(views, same, stack_views(views, same)) is same
    for out_fps in (30.0, 20.0):
        cfg = RecoveryConfig(output_fps=out_fps)
        fine = capture_rate_config(views, cfg, stack_views(views, cfg))
        assert fine.output_fps == pytest.approx(60.0) and fine.tolerance_s is None
    # a user's tolerance: kept where it is tighter than half the capture period, else that
    for tol, kept in ((0.004, 0.004), (0.02, 0.5 / 60.0)):
        cfg = RecoveryConfig(output_fps=30.0, tolerance_s=tol)
        assert capture_rate_config(views, cfg, stack_views(views, cfg)).tolerance_s == pytest.approx(kept)


@pytest.mark.parametrize("ego", [False, True], ids=["output_fps_25", "ego_25_fps"])
def test_output_rate_not_a_divisor_of_the_capture_rate_keeps_the_output_timeline(ego):
    """25 fps of 30 fps views with a 0.04 s offset (the last output instant lies 27 ms past the last
    30 fps instant of the views' common span): the output timeline itself is recovered, as before
    the capture-rate path (which raised an internal error after the whole detection)."""
    cap = make_synthetic_capture("reach", seconds=31 / 30, fps=30.0, num_cameras=2, noise_px=1.0, seed=2,
                                 image_size=(320, 240))
    views = cap.keypoints_2d
    offsets = {cap.camera_names[1]: 0.04}
    ego_ts = np.arange(26) / 25.0 if ego else None
    config = RecoveryConfig(output_fps=None if ego else 25.0, model_fit=False, refine_extrinsics=False)
    rec, _ = recover_at_output_rate(views, cap.calibration, config, offsets, ego_ts)
    ref = recover_from_views(views, cap.calibration, config, offsets, ego_ts, evaluate=False)
    assert rec.skeleton.fps == pytest.approx(25.0) and rec.skeleton.num_frames == 25
    assert "fit_fps" not in rec.summary
    np.testing.assert_array_equal(rec.skeleton.positions_m, ref.skeleton.positions_m)
    # the 30 fps timeline does not cover the 25 fps one: taking its instants is a bug (exit code 3)
    fine = recover_from_views(views, cap.calibration, replace(config, output_fps=30.0), offsets, ego_ts,
                              evaluate=False)
    with pytest.raises(RuntimeError) as err:
        at_output_times(fine, rec.stack)
    assert not isinstance(err.value, H2HError)


def test_at_output_times_takes_the_nearest_capture_frame(capture_60):
    views, cal = capture_60.keypoints_2d, capture_60.calibration
    cfg = RecoveryConfig(model_fit=False, refine_extrinsics=False)
    fine = recover_from_views(views, cal, cfg, evaluate=False, source="synthetic")
    out = stack_views(views, RecoveryConfig(output_fps=25.0))  # not a divisor of 60
    rec = at_output_times(fine, out)
    idx = np.abs(fine.stack.t_out[None] - out.t_out[:, None]).argmin(1)
    assert rec.skeleton.fps == pytest.approx(25.0) and rec.skeleton.num_frames == out.t_out.size
    np.testing.assert_array_equal(rec.skeleton.positions_m, fine.skeleton.positions_m[idx])
    np.testing.assert_array_equal(rec.stack.uv_px, fine.stack.uv_px[:, idx])
    assert np.all(np.abs(fine.stack.t_out[idx] - out.t_out) <= 0.5 / 60.0 + 1e-9)
