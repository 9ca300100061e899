"""``h2h retarget`` end to end: JSON summary, read-back, hand-only mode, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from h2h.artifacts import Labels, Skeleton
from h2h.cli.main import main
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model


@pytest.fixture(scope="module")
def skeleton_path(tmp_path_factory):
    m = primeu_model()
    q = synthetic_robot_trajectory(m, 60, 30.0, seed=2)
    path = tmp_path_factory.mktemp("skel") / "skeleton.npz"
    synthetic_skeleton_from_robot(m, q, 30.0, (0.95, 0.95), (1.02, 1.02)).save(path)
    return path


def test_cli_retarget_skeleton_json(skeleton_path, tmp_path, capsys):
    out = tmp_path / "labels.npz"
    assert main(["retarget", str(skeleton_path), "-o", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["frames"] == 60 and payload["fps"] == 30.0
    for k in (
        "fingertip_error_mm",
        "wrist_error_mm",
        "palm_orientation_error_deg",
        "elbow_error_mm",
        "head_orientation_error_deg",
        "torso_orientation_error_deg",
    ):
        assert set(payload["diagnostics"][k]) == {"median", "p95"}
    labels = Labels.load(out)
    assert labels.q.shape == (60, 60)
    assert np.isclose(
        payload["diagnostics"]["wrist_error_mm"]["median"], np.nanmedian(labels.diagnostics["wrist_error_mm"])
    )
    assert payload["diagnostics"]["wrist_error_mm"]["median"] < 1.0


def _write_bad(path, **override):  # noqa: ANN001, ANN202
    m = primeu_model()
    skel = synthetic_skeleton_from_robot(m, synthetic_robot_trajectory(m, 10, 30.0), 30.0)
    skel.save(path)
    data = dict(np.load(path))
    data.update(override)
    np.savez(path, **data)


@pytest.mark.parametrize("case", ["schema", "millimetres", "centimetres", "empty"])
def test_cli_bad_input_clear_error_nothing_written(case, tmp_path, capsys):
    src = tmp_path / "bad.npz"
    if case == "schema":
        _write_bad(src, schema_version=np.array("h2h.skeleton/0"))
    elif case in ("millimetres", "centimetres"):
        _write_bad(src)
        data = dict(np.load(src))
        data["positions_m"] = data["positions_m"] * (1000.0 if case == "millimetres" else 100.0)
        np.savez(src, **data)
    else:
        _write_bad(src)
        data = dict(np.load(src))
        for k in (
            "timestamps_s",
            "positions_m",
            "valid",
            "confidence",
            "reprojection_px",
            "views_used",
            "frame_status",
            "frame_status_reason",
            "ego_frame_index",
        ):
            data[k] = data[k][:0]
        np.savez(src, **data)
    out = tmp_path / "labels.npz"
    assert main(["retarget", str(src), "-o", str(out), "--json"]) == 1
    err = capsys.readouterr().err
    expect = {
        "schema": "schema version",
        "millimetres": "millimetres",
        "centimetres": "centimetres",
        "empty": "empty",
    }[case]
    assert expect in err and err.count("\n") == 1
    assert not out.exists()
    assert not list(tmp_path.glob(".labels*"))


def test_cli_hand_keypoints_real_data(tmp_path, capsys):
    pkl = shared_path("dex-retargeting-hand", "human_joint_right.pkl")
    out = tmp_path / "hand.npz"
    assert main(["retarget", "--hand-keypoints", str(pkl), "--side", "right", "-o", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["frames"] == 621
    z = np.load(out)
    m = primeu_model()
    idx = m.hand_index[1]
    assert z["q"].shape == (621, 20) and tuple(z["joint_names"]) == tuple(m.action_order[i] for i in idx)
    assert np.all(z["q"] >= m.lower[idx]) and np.all(z["q"] <= m.upper[idx])
    assert payload["diagnostics"]["fingertip_error_mm"]["median"] < 5.0


def test_cli_hand_keypoints_in_millimetres_is_rejected(tmp_path, capsys):
    pkl = shared_path("dex-retargeting-hand", "human_joint_right.pkl")
    kp = np.stack(np.load(pkl, allow_pickle=True)) * 1000.0
    src = tmp_path / "hand_mm.npy"
    np.save(src, kp)
    out = tmp_path / "hand.npz"
    assert main(["retarget", "--hand-keypoints", str(src), "-o", str(out)]) == 1
    assert "millimetres" in capsys.readouterr().err and not out.exists()


def test_skeleton_roundtrip_file_is_synthetic(skeleton_path):
    assert Skeleton.load(skeleton_path).source == "synthetic"


@pytest.mark.parametrize("hands_only", [False, True])
def test_retarget_progress_counts_frames_and_changes_nothing(hands_only):
    """The progress callback is told frames done, monotone up to T, and the labels are the same
    to the bit with and without it (whole body: coarse seed + solve; hands only: hand by hand)."""
    import dataclasses

    from h2h.artifacts import HAND_KEYPOINTS
    from h2h.retarget.retargeter import retarget_skeleton

    m = primeu_model()
    T = 48  # >= 4 x coarse_stride: the coarse-to-fine path
    skel = synthetic_skeleton_from_robot(m, synthetic_robot_trajectory(m, T, 30.0, seed=4), 30.0)
    if hands_only:  # no torso in any frame: retargeted hand by hand
        names = [f"{s}_hand_{n}" for s in ("left", "right") for n in HAND_KEYPOINTS]
        hand = np.isin(skel.keypoint_names, names)
        skel = dataclasses.replace(skel, valid=skel.valid & hand[None])
    seen: list[int] = []
    with_cb = retarget_skeleton(skel, m, progress=seen.append)
    without = retarget_skeleton(skel, m)
    assert seen[-1] == T and all(0 < a < b for a, b in zip(seen, seen[1:], strict=False))
    assert len(seen) >= (3 if hands_only else 4)  # several steps, not 0 -> T
    assert np.array_equal(with_cb.q, without.q) and np.array_equal(with_cb.status, without.status)
    assert with_cb.diagnostics.keys() == without.diagnostics.keys()
    for k, v in with_cb.diagnostics.items():
        assert np.array_equal(v, without.diagnostics[k], equal_nan=True), k
    if hands_only:
        assert all("no_torso" in c for c in with_cb.reason_codes)  # it did take the hand-only path
