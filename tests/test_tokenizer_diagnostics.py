"""Diagnostics (EE error by FK, held-out splits) and the SYNTHETIC robot-domain generator."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.embodiment import load_primeu
from h2h.synthetic.robot_domain import make_synthetic_robot_episode, make_synthetic_robot_episodes
from h2h.tokenizer.diagnostics import SITES, diagnose, ee_error_mm, load_episodes, split_windows


@pytest.fixture(scope="module")
def emb():
    return load_primeu()


@pytest.fixture(scope="module")
def robot_eps(emb):
    return make_synthetic_robot_episodes(6, seconds=3.0, seed=1, emb=emb)


def _mujoco_palms(emb, q: np.ndarray) -> np.ndarray:
    """(T, 2, 3) palm site positions from MuJoCo (qpos mapped by joint name)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(emb.mjcf_path))
    d = mujoco.MjData(m)
    adr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in emb.action_order]
    sid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in SITES]
    out = np.empty((len(q), len(SITES), 3))
    for t, qt in enumerate(q):
        d.qpos[adr] = qt
        mujoco.mj_kinematics(m, d)
        out[t] = d.site_xpos[sid]
    return out


def test_ee_error_zero_for_identical_and_grows_with_perturbation(emb, robot_eps):
    fk = emb.fk(sites=SITES)
    x = np.stack([e.q[:40] for e in robot_eps])  # (N, 40, 60)
    assert np.all(ee_error_mm(fk, x, x) == 0.0)
    rng = np.random.default_rng(0)
    noise = rng.standard_normal(x.shape)
    errs = [ee_error_mm(fk, x, x + s * noise).mean() for s in (1e-4, 1e-3, 1e-2)]
    assert 0 < errs[0] < errs[1] < errs[2]
    assert errs[2] / errs[1] == pytest.approx(10.0, rel=0.1)  # first order in the perturbation
    # cross-check with MuJoCo's site positions (norms are frame-independent)
    x1 = x[:1] + 1e-2 * noise[:1]
    p0, p1 = _mujoco_palms(emb, x[0]), _mujoco_palms(emb, x1[0])
    mj = 1000.0 * np.linalg.norm(p0 - p1, axis=-1).mean()
    assert ee_error_mm(fk, x[:1], x1)[0] == pytest.approx(mj, rel=1e-6)


def test_split_windows_hold_out(robot_eps):
    eps = [e.q for e in robot_eps]
    fit, ev = split_windows(eps, 40, 30, seed=0)
    assert len(ev.chunks) == 30 and set(ev.episode).isdisjoint(set(fit.episode))
    for c, e, s in zip(ev.chunks, ev.episode, ev.start, strict=True):
        np.testing.assert_array_equal(c, eps[e][s:s + 40])
    # one episode: fit windows share no frame with any evaluation window
    long = np.concatenate(eps)  # (T, 60), one long episode
    fit1, ev1 = split_windows([long], 40, 5, seed=0)
    assert len(ev1.start) == 5 and len(fit1.start) > 0
    assert fit1.start.max() + 40 <= ev1.start.min()


def test_synthetic_robot_domain_limits_and_targets(emb):
    fk = emb.fk(sites=SITES)
    for motion in ("reach", "grasp", "pour"):
        ep = make_synthetic_robot_episode(motion, seconds=3.0, seed=2, emb=emb)
        assert ep.instruction.startswith("synthetic robot")
        assert np.all(ep.q >= emb.lower - 1e-12) and np.all(ep.q <= emb.upper + 1e-12)
        vel = np.abs(np.diff(ep.q, axis=0)) * ep.fps
        assert np.all(vel <= np.asarray(emb.velocity_limit) + 1e-9)
        pos, _ = fk.site_poses(ep.q)
        err_mm = 1000 * np.linalg.norm(pos - ep.palm_target_m, axis=-1)
        assert np.median(err_mm) < 5.0, motion  # IK tracks the scripted palm targets
    # robot-side: the waist never moves (unlike human-derived labels)
    waist = emb.group_indices("waist")
    assert np.ptp(ep.q[:, waist], axis=0).max() == 0.0


def test_diagnose_settings_and_exactness(emb, robot_eps):
    eps = [e.q for e in robot_eps]
    res = diagnose(eps[:3], eps[3:], num_windows=20, emb=emb, fit_stride=4)
    names = [r["setting"] for r in res["settings"]]
    assert names == ["human_only", "robot_only", "robot_human"]
    for r in res["settings"]:
        f = r["fast"]
        assert r["eval_windows"] == 20 and f["malformed_decode_rate"] == 0.0
        assert f["ee_error_mm"]["p95"] >= f["ee_error_mm"]["mean"] * 0.5
        assert f["tokens_per_chunk"]["mean"] < r["binning"]["tokens_per_chunk"]["mean"] == 40 * 60
    only = diagnose(eps, None, num_windows=10, emb=emb)
    assert [r["setting"] for r in only["settings"]] == ["human_only"]
    assert "held out" in only["settings"][0]["eval"]


def test_load_episodes_round_trip(tmp_path, emb):
    from h2h.synthetic.robot_domain import write_synthetic_robot_dataset

    write_synthetic_robot_dataset(tmp_path / "robot", num_episodes=2, seconds=2.0, seed=3, emb=emb)
    back = load_episodes(tmp_path / "robot", emb)
    ref = make_synthetic_robot_episodes(2, seconds=2.0, seed=3, emb=emb)
    assert len(back) == 2
    for b, r in zip(back, ref, strict=True):
        np.testing.assert_array_equal(b, r.q.astype(np.float32).astype(np.float64))
