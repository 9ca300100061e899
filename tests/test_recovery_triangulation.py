"""Triangulation: exactness, outlier-view dropping, vectorized == per-point reference."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.errors import RecoveryError
from h2h.recovery.triangulation import (
    camera_arrays,
    triangulate_normalized,
    triangulate_pixels,
    triangulate_point_reference,
    undistort_views,
)
from h2h.synthetic.capture import make_synthetic_cameras, synthetic_keypoints


@pytest.fixture(scope="module")
def scene():
    calib = make_synthetic_cameras(4, seed=3)
    cams = [calib[n] for n in calib.names]
    ts = np.arange(20) / 30.0
    X = synthetic_keypoints("pour", ts, seed=3)  # (T, K, 3)
    uv = np.stack([c.project(X) for c in cams])  # (C, T, K, 2)
    return cams, X, uv


def test_noiseless_is_exact(scene):
    cams, X, uv = scene
    conf = np.ones(uv.shape[:-1])
    tri = triangulate_pixels(cams, uv, conf)
    assert tri.valid.all()
    np.testing.assert_allclose(tri.points_m, X, atol=1e-7)
    assert np.nanmax(tri.reprojection_px) < 1e-4
    assert (tri.views_used == 0b1111).all() and (tri.num_views == 4).all()


def test_outlier_view_is_dropped(scene):
    cams, X, uv = scene
    rng = np.random.default_rng(0)
    uv_noisy = uv + rng.normal(0, 1.0, uv.shape)
    bad = uv_noisy.copy()
    bad[2, :, :5] += 60.0  # camera 2 is badly off on the first 5 keypoints
    conf = np.ones(uv.shape[:-1])
    plain = triangulate_pixels(cams, bad, conf, drop_outliers=False)
    robust = triangulate_pixels(cams, bad, conf, threshold_px=10.0)
    err_plain = np.linalg.norm(plain.points_m[:, :5] - X[:, :5], axis=-1)
    err_robust = np.linalg.norm(robust.points_m[:, :5] - X[:, :5], axis=-1)
    assert (robust.views_used[:, :5] == 0b1011).all()  # bit 2 cleared
    assert (robust.views_used[:, 5:] == 0b1111).mean() > 0.95  # clean points keep their views
    assert err_robust.max() < 0.01 < err_plain.mean()
    assert np.nanmax(robust.reprojection_px[:, :5]) < 10.0


def test_vectorized_matches_reference(scene):
    cams, X, uv = scene
    rng = np.random.default_rng(1)
    uvn = uv + rng.normal(0, 3.0, uv.shape)
    uvn[1, ::3, ::4] += rng.normal(0, 40.0, uvn[1, ::3, ::4].shape)  # some outliers
    conf = rng.uniform(0.2, 1.0, uv.shape[:-1])
    conf[0, ::5] = 0.0  # missing detections
    uvn[0, ::5] = np.nan
    Rt, f = camera_arrays(cams)
    xy = undistort_views(cams, uvn)
    tri = triangulate_normalized(xy, conf, Rt, f, threshold_px=12.0)
    C, T, K = conf.shape
    for t in range(0, T, 3):
        for k in range(K):
            Xr, bits = triangulate_point_reference(xy[:, t, k], conf[:, t, k], Rt, f, threshold_px=12.0)
            assert bits == tri.views_used[t, k]
            np.testing.assert_allclose(tri.points_m[t, k], Xr, atol=1e-9)


def test_too_few_views_is_invalid_not_nan_silently(scene):
    cams, X, uv = scene
    conf = np.zeros(uv.shape[:-1])
    conf[0] = 1.0  # only one view detects anything
    uv1 = np.where(conf[..., None] > 0, uv, np.nan)
    tri = triangulate_pixels(cams, uv1, conf)
    assert not tri.valid.any()
    assert np.isnan(tri.points_m).all() and (tri.views_used == 0).all()


def test_shape_mismatch_raises(scene):
    cams, X, uv = scene
    Rt, f = camera_arrays(cams)
    with pytest.raises(RecoveryError, match="disagree"):
        triangulate_normalized(np.zeros((3, 5, 2)), np.ones((3, 5)), Rt, f)


def test_left_right_swaps_are_undone():
    from h2h.artifacts import KEYPOINT_NAMES
    from h2h.recovery.laterality import SWAP_PERMUTATION, resolve_left_right, swap_sides

    mirror = SWAP_PERMUTATION[KEYPOINT_NAMES.index("left_hand_thumb_tip")]
    assert KEYPOINT_NAMES[mirror] == "right_hand_thumb_tip"
    calib = make_synthetic_cameras(4, seed=5)
    cams = [calib[n] for n in calib.names]
    X = synthetic_keypoints("bimanual", np.arange(40) / 30.0, seed=5)
    rng = np.random.default_rng(2)
    uv = np.stack([c.project(X) for c in cams]) + rng.normal(0, 2.0, (4, 40, X.shape[1], 2))
    conf = np.ones(uv.shape[:-1])
    clean = resolve_left_right(cams, uv, conf)
    assert not clean.swapped.any()  # no false swaps on consistent labels
    truth = np.zeros((4, 40), bool)
    truth[2] = True  # a view from behind labels everything mirrored
    truth[0, 10:25] = True  # view 0 flips for a while (even the reference view)
    bad_uv = swap_sides(uv, truth)
    lr = resolve_left_right(cams, bad_uv, swap_sides(conf, truth))
    np.testing.assert_array_equal(lr.swapped, truth)
    fixed = swap_sides(bad_uv, lr.swapped)
    np.testing.assert_allclose(fixed, uv)


def test_huber_irls_downweights_a_bad_view(scene):
    cams, X, uv = scene
    rng = np.random.default_rng(4)
    noisy = uv + rng.normal(0, 1.0, uv.shape)
    noisy[2] += np.array([25.0, -20.0])  # one view off by 32 px everywhere
    conf = np.ones(uv.shape[:-1])
    plain = triangulate_pixels(cams, noisy, conf, drop_outliers=False)
    huber = triangulate_pixels(cams, noisy, conf, drop_outliers=False, huber_px=3.0)
    e_plain = np.linalg.norm(plain.points_m - X, axis=-1)
    e_huber = np.linalg.norm(huber.points_m - X, axis=-1)
    assert np.median(e_huber) < 0.5 * np.median(e_plain)
    clean = triangulate_pixels(cams, uv, conf, huber_px=3.0)  # exact data stays exact
    np.testing.assert_allclose(clean.points_m, X, atol=1e-7)
