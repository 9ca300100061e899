"""Replay videos and the SYNTHETIC demonstrator renderer: geometry and exact read-back."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.capture.video import VideoReader


def _decode(path):
    with VideoReader(path) as r:
        return [rgb for _, _, rgb in r]


@pytest.fixture(scope="module")
def emb():
    from h2h.embodiment import load_primeu

    return load_primeu()


def _labels(emb, T=6, fps=10.0):
    from h2h.artifacts import Labels

    q = np.tile(np.asarray(emb.keyframes["home"], float), (T, 1))
    j = emb.joint_index("right_shoulder_pitch_joint")
    lo, hi = emb.lower[j], emb.upper[j]
    q[:, j] = np.clip(np.linspace(0.0, -1.2, T), lo, hi)  # raise the right arm over the clip
    status = np.array(["ok"] * (T - 1) + ["degraded"])
    return Labels(joint_names=emb.action_order, timestamps_s=np.arange(T) / fps, q=q, status=status, fps=fps)


def test_replay_video_frames_match_direct_render(tmp_path, emb):
    from h2h.replay.render import SceneRenderer
    from h2h.replay.video import write_replay_video

    lab = _labels(emb)
    calls: list[tuple[int, int]] = []
    res = write_replay_video(lab, tmp_path / "replay.mp4", width=160, height=120, embodiment=emb,
                             progress=lambda d, t: calls.append((d, t)))  # fmt: skip
    frames = _decode(res.path)
    assert res.frames == lab.num_frames == len(frames)
    assert calls == [(t + 1, lab.num_frames) for t in range(lab.num_frames)]  # progress counts frames
    assert frames[0].shape == (120, 320, 3)  # front | side
    assert not list(tmp_path.glob(".*tmp*"))
    with SceneRenderer(emb.scene_path, emb.action_order, 160, 120) as r:
        for t in (0, lab.num_frames - 1):
            direct = np.concatenate([r.render(lab.q[t], "front"), r.render(lab.q[t], "side")], axis=1)
            diff = np.abs(frames[t][40:].astype(int) - direct[40:].astype(int))  # below the burnt-in text
            assert diff.mean() < 4.0, f"frame {t}: replay differs from a direct render ({diff.mean()})"
    # the arm moves: first and last frames differ clearly, in the region of the robot
    moved = np.abs(frames[0][40:].astype(int) - frames[-1][40:].astype(int)).mean()
    assert moved > 1.0


def test_side_by_side_portrait_views_keep_their_width():
    from h2h.replay.video import exo_panel_height

    assert exo_panel_height([(1920, 1080)], 360, 360) == 360  # landscape: the given height
    ph = exo_panel_height([(1080, 1920), (1920, 1080)], 360, 360)  # a portrait view among them
    assert ph == 640 and round(1080 * ph / 1920) == 360  # 360 px wide, not 202
    assert exo_panel_height([(641, 1000)], 10, 10) % 2 == 0  # even (H.264)


def test_match_frames():
    from h2h.capture.timeline import match_frames

    ft = np.arange(10) / 10.0 + 0.05  # a stream with a 50 ms offset
    t = np.array([0.0, 0.05, 0.26, 0.5, 0.999, 2.0])
    idx = match_frames(t, ft, tolerance_s=0.05 + 1e-9)
    assert idx.tolist() == [0, 0, 2, 4, 9, -1]
    assert match_frames(t, np.zeros(0), 0.1).tolist() == [-1] * 6


def test_encode_rejects_size_change(tmp_path):
    from h2h.capture.video import encode_mp4
    from h2h.errors import VideoError

    frames = [np.zeros((20, 30, 3), np.uint8), np.zeros((22, 30, 3), np.uint8)]
    with pytest.raises(VideoError, match="is 30x22"):
        encode_mp4(tmp_path / "x.mp4", frames, 10.0)
    assert not (tmp_path / "x.mp4").exists()
    path, n, size = encode_mp4(tmp_path / "odd.mp4", [np.full((21, 31, 3), 128, np.uint8)] * 3, 10.0)
    assert n == 3 and size == (32, 22) and len(_decode(path)) == 3


def test_demonstrator_render_matches_calibration():
    """Markers rendered by MuJoCo land where CameraCalibration.project puts them (incl. distortion)."""
    from h2h.synthetic.capture import make_synthetic_capture
    from h2h.synthetic.scene_render import EGO, DemonstratorRenderer, ego_camera_from_robot

    cap = make_synthetic_capture("reach", seconds=0.2, fps=10, num_cameras=2, image_size=(640, 360), seed=3)
    rng = np.random.default_rng(1)
    # points around the subject but off the body, spread over the image (distortion is largest at the edges)
    pts = np.array([0.0, 0.0, 1.2]) + rng.uniform(-1, 1, (40, 3)) * [0.2, 1.5, 0.7]
    pts[:, 1] += np.sign(pts[:, 1]) * 0.4
    # and points above the table, in the ego view
    grid = np.stack(np.meshgrid([0.45, 0.6], [-0.25, 0.0, 0.25], [0.86]), -1).reshape(-1, 3)
    pts = np.concatenate([pts, grid])
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = [0.0, 0.0, 0.93]
    ego = ego_camera_from_robot(T_world_base, 320, 240)
    with DemonstratorRenderer(cap, ego, markers_m=pts) as r:
        checked, errs = 0, []
        for cam_name in cap.camera_names:
            cam = cap.calibration[cam_name]
            assert np.abs(cam.dist).max() > 0  # the synthetic cameras are distorted: this is exercised
            seg = r.render_geom_ids(0, cam_name)
            uv = cam.project(pts)
            for k in range(len(pts)):
                vv, uu = np.nonzero(seg == r.geom_id(f"marker_{k}"))
                if len(uu) < 8 or not np.isfinite(uv[k]).all():
                    continue
                if min(uu.min(), vv.min()) == 0 or uu.max() == 639 or vv.max() == 359:
                    continue  # cut by the image border
                err = np.hypot(uu.mean() - uv[k, 0], vv.mean() - uv[k, 1])
                errs.append(err)
                checked += 1
        assert checked >= 10
        # blob centroids of ~12 px spheres: discretisation noise ~0.3 px
        assert np.median(errs) < 0.45 and max(errs) < 1.0, np.round(errs, 2)
        # ego camera: pinhole K with the MuJoCo pose (looks along -z, +y up)
        R_cv = ego.T_world_cam_mj[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # world <- OpenCV camera
        seg = r.render_geom_ids(0, EGO)
        rgb = r.render(0, EGO)
        assert rgb.shape == (240, 320, 3)
        p_cam = (pts - ego.T_world_cam_mj[:3, 3]) @ R_cv  # (M, 3)
        ego_checked = 0
        for k in np.flatnonzero(p_cam[:, 2] > 0.2):
            u = ego.K @ p_cam[k] / p_cam[k, 2]
            vv, uu = np.nonzero(seg == r.geom_id(f"marker_{k}"))
            if len(uu) < 8 or min(uu.min(), vv.min()) == 0 or uu.max() == 319 or vv.max() == 239:
                continue
            assert np.hypot(uu.mean() - u[0], vv.mean() - u[1]) < 0.75
            ego_checked += 1
        assert ego_checked >= 3
        # the demonstrator's head is hidden from the ego view, visible from the exo views
        head = r.geom_id("head")
        assert not (seg == head).any()
        assert (r.render_geom_ids(0, cap.camera_names[0]) == head).any()
