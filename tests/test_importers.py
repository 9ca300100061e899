"""Importers (EgoDex, SMPL-X/H, MANO, DexYCB, Ego-Exo4D): fixtures built from each format's documented
layout out of a known synthetic motion, imported back and compared; malformed files are refused."""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import shutil
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from h2h.artifacts import KEYPOINT_NAMES, Labels, Session, Skeleton, hand_slice
from h2h.artifacts.skeleton import points_finite
from h2h.capture.video import encode_mp4
from h2h.cli.main import main
from h2h.convert.pipeline import convert_session, robot_model
from h2h.dataset.lerobot_v3 import read_info
from h2h.embodiment import load_primeu
from h2h.errors import H2HError, ImportFormatError, SessionError
from h2h.importers import FORMATS, discover, import_source, provenance_of
from h2h.importers import smpl as smpl_mod
from h2h.retarget import convention as cv
from h2h.retarget.hand_only import HAND_ONLY_REASON
from h2h.retarget.model import RobotModel
from h2h.synthetic import importer_files as fx
from h2h.synthetic.capture import synthetic_keypoints

DEXYCB = (
    Path(__file__).resolve().parents[1]
    / ".."
    / ".."
    / "shared"
    / "data"
    / "dexycb-grasp"
    / "dexycb_motion.pkl"
)
T = 12
FPS = 30.0
IDX = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
ARMS_HANDS = [
    n for n in KEYPOINT_NAMES if "_" in n and n.split("_")[1] in ("shoulder", "elbow", "wrist", "hand")
]


@pytest.fixture(scope="module")
def gt() -> np.ndarray:
    """(T, 57, 3) ground-truth keypoints [m], Z up (the synthetic demonstrator, SYNTHETIC)."""
    return synthetic_keypoints("grasp", np.arange(T) / FPS, seed=3)


def _close(skel: Skeleton, gt: np.ndarray, names, tol=1e-9) -> None:
    k = [IDX[n] for n in names]
    assert skel.valid[:, k].all()
    np.testing.assert_allclose(skel.positions_m[:, k], gt[:, k], atol=tol)


def _pose(p: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), (len(p), 1, 1))
    out[:, :3, 3] = p
    return out


# ----------------------------------------------------------------------------- EgoDex
def _write_egodex(path: Path, gt: np.ndarray, description: str | None = "pick up the cup", drop=()) -> None:
    fx.write_egodex(path, gt, description, drop=drop)


def test_egodex_round_trip_with_ego_video(tmp_path, gt):
    _write_egodex(tmp_path / "0.hdf5", gt)
    frames = [np.full((48, 64, 3), 10 * i, np.uint8) for i in range(T)]
    encode_mp4(tmp_path / "0.mp4", iter(frames), FPS, preset="ultrafast")
    res = import_source("egodex", tmp_path / "0.hdf5", tmp_path / "out")
    skel = Skeleton.load(res.skeleton_path)
    assert skel.source == "egodex" and skel.num_frames == T and skel.fps == FPS
    _close(skel, gt, ARMS_HANDS)
    np.testing.assert_allclose(skel.confidence[:, IDX["left_elbow"]], 0.9, atol=1e-6)
    # hips from the pelvis pose (its -x axis points left here) at the nominal 0.18 m separation
    _close(skel, gt, ["left_hip", "right_hip"])
    # face keypoints are placed from the camera: the head frame is the ground truth's
    names = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
    R_gt = cv.head_frame(*(gt[:, IDX[n]] for n in names)).R
    R_im = cv.head_frame(*(skel.positions_m[:, IDX[n]] for n in names)).R
    np.testing.assert_allclose(R_im, R_gt, atol=1e-9)
    assert (skel.frame_status == "ok").all()
    np.testing.assert_array_equal(skel.ego_frame_index, np.arange(T))
    sess = yaml.safe_load(res.session_path.read_text())
    assert sess["instruction"] == "pick up the cup" and sess["skeleton"] == "skeleton.npz"
    assert Path(sess["ego"]["path"]) == (tmp_path / "0.mp4").resolve()
    prov = provenance_of(skel)
    assert prov["format"] == "egodex" and prov["ego_frames"] == T and prov["hip_axis"] == "-x"
    assert {"left_hip", "nose"} <= set(prov["derived_keypoints"])
    assert json.loads((tmp_path / "out" / "import.json").read_text())["frame_status"]["ok"] == T
    assert discover("egodex", tmp_path) == [tmp_path / "0.hdf5"]


def test_egodex_missing_joint_is_partial_and_low_confidence_unknown(tmp_path, gt):
    _write_egodex(tmp_path / "1.hdf5", gt, drop=("rightLittleFingerTip",))
    res = import_source("egodex", tmp_path / "1.hdf5", tmp_path / "out", min_confidence=0.95)
    skel = res.skeleton
    assert not skel.valid[:, IDX["left_elbow"]].any()  # 0.9 < 0.95
    assert (skel.frame_status == "partial").all()
    assert "rightLittleFingerTip" in res.provenance["joints_missing"]
    res = import_source("egodex", tmp_path / "1.hdf5", tmp_path / "out2")
    assert not res.skeleton.valid[:, IDX["right_hand_pinky_tip"]].any()
    assert set(res.skeleton.frame_status_reason) == {"missing: right hand"}
    # a pelvis orientation unrelated to the shoulders: the hips stay unknown, and it says so
    rng = np.random.default_rng(0)
    with h5py.File(tmp_path / "1.hdf5", "a") as f:
        poses = f["transforms/hip"][()]
        poses[:, :3, :3] = np.linalg.qr(rng.normal(size=(T, 3, 3)))[0]
        f["transforms/hip"][...] = poses
    res = import_source("egodex", tmp_path / "1.hdf5", tmp_path / "out3")
    assert not res.skeleton.valid[:, [IDX["left_hip"], IDX["right_hip"]]].any()
    assert res.provenance["hips"].startswith("unknown")


def test_egodex_float32_compressed_datasets_read_as_written(tmp_path, gt):
    """Datasets stored as float32 with gzip chunks (as recorders may write them) are read to the
    same float64 values h5py's high-level reads give."""
    _write_egodex(tmp_path / "0.hdf5", gt)
    with h5py.File(tmp_path / "0.hdf5", "r") as src, h5py.File(tmp_path / "c.hdf5", "w") as dst:
        for key, value in src.attrs.items():
            dst.attrs[key] = value
        for group in ("transforms", "confidences", "camera"):
            for name, ds in src[group].items():
                dst.create_dataset(f"{group}/{name}", data=ds[()].astype(np.float32), compression="gzip")
    a = import_source("egodex", tmp_path / "c.hdf5", tmp_path / "a").skeleton
    with h5py.File(tmp_path / "c.hdf5", "r") as f:
        hand = f["transforms/leftHand"][()].astype(np.float64)
    expect = hand[:, :3, 3] @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T  # ARKit Y up -> Z up
    wrist = a.positions_m[:, IDX["left_hand_wrist"]]
    np.testing.assert_array_equal(wrist, expect)
    np.testing.assert_allclose(wrist, gt[:, IDX["left_hand_wrist"]], atol=1e-6)


def test_points_finite_is_isfinite_over_the_last_axis():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(40, 7, 3))
    p[rng.random(p.shape) < 0.1] = np.nan
    p[rng.random(p.shape) < 0.05] = np.inf
    p[rng.random(p.shape) < 0.05] = -np.inf
    np.testing.assert_array_equal(points_finite(p), np.isfinite(p).all(axis=-1))
    assert points_finite(p[0]).shape == (7,)


def test_egodex_malformed(tmp_path, gt):
    bad = tmp_path / "x.hdf5"
    bad.write_text("not hdf5")
    with pytest.raises(ImportFormatError, match="not an HDF5 file"):
        import_source("egodex", bad, tmp_path / "o")
    with h5py.File(tmp_path / "empty.hdf5", "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(ImportFormatError, match="no /transforms group"):
        import_source("egodex", tmp_path / "empty.hdf5", tmp_path / "o")
    with h5py.File(tmp_path / "shape.hdf5", "w") as f:
        f["transforms/leftHand"] = np.zeros((T, 3, 4))
    with pytest.raises(ImportFormatError, match=r"leftHand has shape \(12, 3, 4\)"):
        import_source("egodex", tmp_path / "shape.hdf5", tmp_path / "o")
    with h5py.File(tmp_path / "group.hdf5", "w") as f:  # a group where a joint's poses belong
        f.create_group("transforms/leftHand")
    with pytest.raises(ImportFormatError, match="leftHand is not a readable dataset"):
        import_source("egodex", tmp_path / "group.hdf5", tmp_path / "o")
    with h5py.File(tmp_path / "text.hdf5", "w") as f:
        f["transforms/leftHand"] = np.array([b"a", b"b"])
    with pytest.raises(ImportFormatError, match="leftHand is not numeric"):
        import_source("egodex", tmp_path / "text.hdf5", tmp_path / "o")
    _write_egodex(tmp_path / "nodesc.hdf5", gt, description=None)
    with pytest.raises(ImportFormatError, match="llm_description"):
        import_source("egodex", tmp_path / "nodesc.hdf5", tmp_path / "o")
    assert import_source("egodex", tmp_path / "nodesc.hdf5", tmp_path / "o", instruction="wipe").skeleton
    with pytest.raises(H2HError, match="does not take"):
        import_source("egodex", tmp_path / "nodesc.hdf5", tmp_path / "o", up_axis="z")
    assert not (tmp_path / "o" / "skeleton.npz").exists() or (tmp_path / "o" / "session.yaml").exists()


# ----------------------------------------------------------------------------- SMPL family
def _smpl_joints(gt: np.ndarray, model: str, J: int, up: str, side: str | None = None) -> np.ndarray:
    return fx.smpl_joints(gt, model, J, up, side)


@pytest.mark.parametrize("model,J", [("smplx", 127), ("smplx", 144), ("smplh", 73), ("smplh", 52)])
def test_smpl_body_round_trip(tmp_path, gt, model, J):
    joints = _smpl_joints(gt, model, J, "y")
    np.savez(
        tmp_path / "m.npz",
        joints=joints,
        fps=np.array(FPS),
        up_axis=np.array("y"),
        instruction=np.array("stir the pot"),
    )
    skel = import_source(model, tmp_path / "m.npz", tmp_path / "out").skeleton
    tips = [
        f"{s}_hand_{f}_tip" for s in ("left", "right") for f in ("thumb", "index", "middle", "ring", "pinky")
    ]
    body = ["left_shoulder", "right_elbow", "left_wrist", "left_hip", "right_hip"]
    hands = [n for n in ARMS_HANDS if n not in tips]
    _close(skel, gt, body + hands)
    if J in (127, 144, 73):  # output joints: + face keypoints and vertex-based fingertips
        _close(skel, gt, tips + ["nose", "left_eye", "right_ear"])
        assert (skel.frame_status == "ok").all()
    else:  # model joints only: no vertex-based fingertips
        assert not skel.valid[:, [IDX[n] for n in tips]].any()
        assert (skel.frame_status == "partial").all()
    assert not skel.valid[:, IDX["mouth_left"]].any()
    assert skel.source == model


def test_smplx_joint_names_match_the_smplx_layout():
    names = smpl_mod.SMPLX_JOINT_NAMES
    assert len(names) == 76 and len(set(names)) == 76
    assert names[20:25] == ("left_wrist", "right_wrist", "jaw", "left_eye_smplhf", "right_eye_smplhf")
    assert names[25] == "left_index1" and names[39] == "left_thumb3" and names[54] == "right_thumb3"
    assert names[55:60] == ("nose", "right_eye", "left_eye", "right_ear", "left_ear")
    assert names[66] == "left_thumb" and names[75] == "right_pinky"
    assert len(smpl_mod.SMPLH_JOINT_NAMES) == 73 and len(smpl_mod.MANO_JOINT_NAMES) == 21


def test_mano_one_hand_npy_with_options(tmp_path, gt):
    joints = _smpl_joints(gt, "mano", 21, "z", side="left")
    np.save(tmp_path / "hand.npy", joints)
    with pytest.raises(ImportFormatError, match="frame rate"):
        import_source("mano", tmp_path / "hand.npy", tmp_path / "out", up_axis="z", instruction="x")
    with pytest.raises(ImportFormatError, match="up axis"):
        import_source("mano", tmp_path / "hand.npy", tmp_path / "out", fps=30, instruction="x")
    with pytest.raises(ImportFormatError, match="side"):
        import_source("mano", tmp_path / "hand.npy", tmp_path / "out", fps=30, up_axis="z", instruction="x")
    skel = import_source(
        "mano", tmp_path / "hand.npy", tmp_path / "out", fps=30, up_axis="z", instruction="pinch", side="left"
    ).skeleton
    _close(skel, gt, [n for n in KEYPOINT_NAMES if n.startswith("left_hand_")])
    assert not skel.valid[:, hand_slice("right")].any() and not skel.valid[:, IDX["left_shoulder"]].any()


def test_smpl_malformed(tmp_path, gt):
    np.savez(tmp_path / "wrong_j.npz", joints=np.zeros((T, 73, 3)), fps=30.0, up_axis="y", instruction="x")
    with pytest.raises(ImportFormatError, match="that is a smplh joint count"):
        import_source("smplx", tmp_path / "wrong_j.npz", tmp_path / "o")
    np.savez(tmp_path / "nokey.npz", poses=np.zeros((T, 10)))
    with pytest.raises(ImportFormatError, match="no 'joints' array"):
        import_source("smplx", tmp_path / "nokey.npz", tmp_path / "o")
    mm = _smpl_joints(gt, "smplx", 127, "y") * 1000.0
    np.savez(tmp_path / "mm.npz", joints=mm, fps=30.0, up_axis="y", instruction="x")
    with pytest.raises(H2HError, match="millimetres"):
        import_source("smplx", tmp_path / "mm.npz", tmp_path / "o")
    np.savez(tmp_path / "up.npz", joints=mm / 1000, fps=30.0, up_axis="w", instruction="x")
    with pytest.raises(ImportFormatError, match="unknown up axis"):
        import_source("smplx", tmp_path / "up.npz", tmp_path / "o")
    (tmp_path / "trunc.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(ImportFormatError, match="not a readable numpy file"):
        import_source("smplx", tmp_path / "trunc.npy", tmp_path / "o", fps=30, up_axis="y", instruction="x")


# ----------------------------------------------------------------------------- DexYCB
def test_dexycb_layout_fixture_and_malicious_pickle(tmp_path, gt):
    fx.write_dexycb(tmp_path / "g.pkl", gt, "right")
    skel = import_source("dexycb", tmp_path / "g.pkl", tmp_path / "out").skeleton
    _close(skel, gt, [n for n in KEYPOINT_NAMES if n.startswith("right_hand_")], tol=1e-6)
    assert (skel.frame_status == "partial").all() and skel.source == "dexycb"

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    with open(tmp_path / "evil.pkl", "wb") as fh:
        pickle.dump({"world_hand_joints": Evil()}, fh)
    with pytest.raises(ImportFormatError, match="refusing to unpickle builtins.print"):
        import_source("dexycb", tmp_path / "evil.pkl", tmp_path / "o")
    with open(tmp_path / "shape.pkl", "wb") as fh:
        pickle.dump({"world_hand_joints": np.zeros((T, 20, 3))}, fh)
    with pytest.raises(ImportFormatError, match=r"expected \(T, 21, 3\)"):
        import_source("dexycb", tmp_path / "shape.pkl", tmp_path / "o")


@pytest.mark.skipif(not DEXYCB.is_file(), reason="shared dexycb-grasp sample not present")
def test_dexycb_shared_sample(tmp_path):
    res = import_source("dexycb", DEXYCB, tmp_path / "out")
    skel = Skeleton.load(res.skeleton_path)
    hand = skel.positions_m[:, hand_slice("right")]
    assert skel.num_frames == 74 and skel.valid[:, hand_slice("right")].all()
    L = np.linalg.norm(hand[:, 9] - hand[:, 0], axis=-1)  # wrist -> middle MCP
    assert 0.06 < np.median(L) < 0.12
    assert res.provenance["has_object_poses"]


# ----------------------------------------------------------------------------- Ego-Exo4D
def _egoexo_files(tmp_path: Path, gt: np.ndarray, frames=(0, 3, 6, 12)) -> tuple[Path, Path]:
    return fx.write_egoexo4d(tmp_path, gt, list(frames))


def test_egoexo4d_sparse_frames_and_hand_pairing(tmp_path, gt):
    bp, hp = _egoexo_files(tmp_path, gt)
    assert discover("egoexo4d", tmp_path) == [bp]
    res = import_source("egoexo4d", bp, tmp_path / "out")  # the hand file is found beside the body file
    skel = res.skeleton
    assert skel.num_frames == 5 and skel.fps == 10.0  # frames 0, 3, 6, 9, 12: step 3 of 30 Hz
    np.testing.assert_allclose(skel.timestamps_s, [0, 0.1, 0.2, 0.3, 0.4])
    assert list(skel.frame_status) == ["ok", "ok", "ok", "failed", "ok"]
    assert skel.frame_status_reason[3] == "no annotation for this frame"
    ok = np.array([0, 1, 2, 4])
    k = [IDX[n] for n in ARMS_HANDS + ["left_hip", "nose"]]
    np.testing.assert_allclose(skel.positions_m[ok][:, k], gt[[0, 3, 6, 0]][:, k], atol=1e-9)
    assert res.provenance["annotated_frames"] == 4 and "left_knee" in res.provenance["ignored_joints"]


def test_egoexo4d_malformed(tmp_path, gt):
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(ImportFormatError, match="not valid JSON"):
        import_source("egoexo4d", tmp_path / "a.json", tmp_path / "o")
    (tmp_path / "b.json").write_text(json.dumps({"zero": [{"annotation3D": {}}]}))
    with pytest.raises(ImportFormatError, match="not a frame number"):
        import_source("egoexo4d", tmp_path / "b.json", tmp_path / "o")
    (tmp_path / "c.json").write_text(
        json.dumps({"0": [{"annotation3D": {"nose": {"x": "a", "y": 0, "z": 0}}}]})
    )
    with pytest.raises(ImportFormatError, match="non-numeric"):
        import_source("egoexo4d", tmp_path / "c.json", tmp_path / "o")
    (tmp_path / "d.json").write_text(json.dumps({"0": [{"annotation3D": {"foo": {"x": 0, "y": 0, "z": 0}}}]}))
    with pytest.raises(ImportFormatError, match="no known joint"):
        import_source("egoexo4d", tmp_path / "d.json", tmp_path / "o")


# ----------------------------------------------------------------------------- CLI
def test_cli_import_and_errors(tmp_path, gt, capsys):
    _write_egodex(tmp_path / "0.hdf5", gt)
    assert main(["import", "egodex", str(tmp_path / "0.hdf5"), "-o", str(tmp_path / "out"), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["frames"] == T and payload["ego_video"] is None
    assert main(["import", "egodexx", str(tmp_path / "0.hdf5"), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "unknown import format 'egodexx'" in err and err.count("\n") == 1
    assert main(["import", "smplx", str(tmp_path / "missing.npz"), "-o", str(tmp_path / "o")]) == 1
    assert "not found" in capsys.readouterr().err
    assert set(FORMATS) == {"egodex", "smplx", "smplh", "mano", "dexycb", "egoexo4d"}


# ----------------------------------------------------------------------------- skeleton sessions
def test_skeleton_session_yaml_rules(tmp_path):
    s = Session.from_dict({"instruction": "x", "skeleton": "skeleton.npz"}, root=tmp_path)
    assert s.skeleton == tmp_path / "skeleton.npz" and s.exo == () and s.calibration_path is None
    assert Session.from_dict(s.to_dict(), root=tmp_path) == s
    with pytest.raises(SessionError, match="together or neither"):
        Session.from_dict({"instruction": "x", "skeleton": "s.npz", "exo": ["a.mp4"]}, root=tmp_path)
    with pytest.raises(SessionError, match="calibration"):
        Session.from_dict({"instruction": "x", "exo": ["a.mp4"]}, root=tmp_path)


def test_convert_runs_an_imported_skeleton_session(tmp_path, gt):
    fx.write_egodex(tmp_path / "0.hdf5", gt)
    encode_mp4(
        tmp_path / "0.mp4",
        (np.full((48, 64, 3), 10 * i, np.uint8) for i in range(T)),
        FPS,
        preset="ultrafast",
    )
    imp = import_source("egodex", tmp_path / "0.hdf5", tmp_path / "imp")
    res = convert_session(
        imp.session_path, tmp_path / "conv", stages=("recover", "retarget", "export", "recording")
    )
    s = res.summary
    assert s["run"] == "completed" and s["skeleton_source"] == "egodex" and s["frames"] == T
    assert s["label_verdict"]["verdict"] in ("ok", "degraded", "failed")
    assert s["skeleton_provenance"]["format"] == "egodex"
    assert s["skipped"]["recording"].startswith("no exo videos")
    np.testing.assert_array_equal(Skeleton.load(res.paths["skeleton"]).positions_m, imp.skeleton.positions_m)
    info = read_info(res.paths["dataset"])
    assert info["total_frames"] == T and "observation.images.ego" in info["features"]
    # recover hands its skeleton to retarget in memory; read back from disk (recover a cache
    # hit, retarget run again) the labels are the same to the bit
    a = Labels.load(res.paths["labels"])
    (tmp_path / "conv" / "labels.npz").unlink()
    for entry in (tmp_path / "conv" / ".cache").glob("retarget@*"):
        shutil.rmtree(entry)
    res2 = convert_session(imp.session_path, tmp_path / "conv", stages=("recover", "retarget"))
    assert [r.cached for r in res2.stages] == [True, False]
    b = Labels.load(res2.paths["labels"])
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.status, b.status)
    # retarget hands its labels to export in memory (save_as_loaded): export from labels read
    # back from disk (retarget a cache hit) writes the same dataset tables
    table = pq.read_table(next(Path(res.paths["dataset"]).rglob("*.parquet")))
    for entry in (tmp_path / "conv" / ".cache").glob("export@*"):
        shutil.rmtree(entry)
    res3 = convert_session(imp.session_path, tmp_path / "conv", stages=("recover", "retarget", "export"))
    assert [r.cached for r in res3.stages] == [True, True, False]
    assert pq.read_table(next(Path(res3.paths["dataset"]).rglob("*.parquet"))).equals(table)


def _assert_same_labels(a: Labels, b: Labels) -> None:
    """Every field of ``a`` and ``b`` equal, arrays with the same dtype."""
    for f in dataclasses.fields(Labels):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, dict):
            assert x.keys() == y.keys(), f.name
            pairs = [(x[k], y[k], f"{f.name}.{k}") for k in x]
        else:
            pairs = [(x, y, f.name)]
        for u, v, name in pairs:
            if isinstance(u, np.ndarray):
                assert u.dtype == v.dtype and u.shape == v.shape, name
                np.testing.assert_array_equal(u, v, err_msg=name)
            else:
                assert u == v, name


def test_an_importers_skeleton_goes_to_convert_in_memory(tmp_path, gt, monkeypatch):
    """``convert_session(skeleton=...)`` (a batch task that imported the source) takes the
    importer's in-memory skeleton instead of reading the file back: the saved skeleton and the
    labels equal those of a run that reads the file, the importer's object stays unstamped,
    and a session without a skeleton file refuses one."""
    for fmt, src in (("egodex", fx.write_egodex(tmp_path / "0.hdf5", gt)),
                     ("smplx", fx.write_smpl(tmp_path / "s.npz", gt, "smplx", 127, "y", FPS))):
        imp = import_source(fmt, src, tmp_path / f"imp_{fmt}")
        with monkeypatch.context() as m:  # the in-memory run reads no skeleton file
            m.setattr(Skeleton, "load", classmethod(lambda cls, path: pytest.fail(f"read {path}")))
            mem = convert_session(imp.session_path, tmp_path / f"mem_{fmt}", stages=("recover", "retarget"),
                                  skeleton=imp.skeleton)
        disk = convert_session(imp.session_path, tmp_path / f"disk_{fmt}", stages=("recover", "retarget"))
        assert imp.skeleton.session_sha256 == ""  # the caller's object is not changed
        a, b = Skeleton.load(mem.paths["skeleton"]), Skeleton.load(disk.paths["skeleton"])
        for f in dataclasses.fields(Skeleton):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype, f.name
                np.testing.assert_array_equal(x, y, err_msg=f.name)
            elif not isinstance(x, dict):
                assert x == y, f.name
        assert a.session_sha256 and a.extra.keys() == b.extra.keys()
        _assert_same_labels(Labels.load(mem.paths["labels"]), Labels.load(disk.paths["labels"]))
    (tmp_path / "video.yaml").write_text("instruction: x\nexo: [cam0.mp4]\ncalibration: calib.toml\n")
    with pytest.raises(H2HError, match="names no skeleton file"):
        convert_session(tmp_path / "video.yaml", tmp_path / "bad", skeleton=imp.skeleton)


def test_labels_save_as_loaded_is_what_load_returns(tmp_path, gt):
    fx.write_egodex(tmp_path / "0.hdf5", gt)
    imp = import_source("egodex", tmp_path / "0.hdf5", tmp_path / "imp")
    res = convert_session(imp.session_path, tmp_path / "conv", stages=("recover", "retarget"))
    lab = Labels.load(res.paths["labels"])
    fresh = lab.save_as_loaded(tmp_path / "again.npz")
    _assert_same_labels(fresh, Labels.load(tmp_path / "again.npz"))
    _assert_same_labels(fresh, lab)


def test_robot_model_is_built_once_per_robot_and_rebuilt_when_it_changes():
    emb = copy.copy(load_primeu())  # load_primeu's own object is shared: never change it
    m = robot_model(emb)
    assert robot_model(emb) is m and m.dof == emb.dof
    emb.velocity_limit = 0.5 * np.asarray(emb.velocity_limit)  # a changed robot: a new model
    m2 = robot_model(emb)
    assert m2 is not m
    np.testing.assert_allclose(m2.velocity_limit, 0.5 * np.asarray(m.velocity_limit))


def test_hand_only_dexycb_converts_with_per_frame_status(tmp_path, gt):
    """A hand-only source (DexYCB: one hand, no body) is retargeted hand by hand through convert:
    the hand joints follow the motion, the body holds home, every frame says why it is not ok."""
    kp = gt.copy()
    kp[5, hand_slice("right")] = np.nan  # the hand is lost in one frame
    fx.write_dexycb(tmp_path / "g.pkl", kp, "right")
    imp = import_source("dexycb", tmp_path / "g.pkl", tmp_path / "imp")
    res = convert_session(imp.session_path, tmp_path / "conv", stages=("recover", "retarget", "export"))
    lab = Labels.load(res.paths["labels"])
    model = RobotModel.from_embodiment(load_primeu())
    right = model.hand_joints(1)
    rest = np.setdiff1d(np.arange(model.dof), right)
    np.testing.assert_array_equal(lab.q[:, rest], np.tile(model.home[rest], (T, 1)))  # body at home
    assert np.ptp(lab.q[:, right], axis=0).max() > 0.05  # the fingers move with the motion
    ok = np.arange(T) != 5
    assert (lab.status[ok] == "degraded").all() and lab.status[5] == "failed"
    assert all(r.startswith(HAND_ONLY_REASON) for r in lab.status_reason[ok])
    assert lab.status_reason[5] == "skeleton frame failed" and "no_torso" in lab.reason_codes[5]
    tips = lab.diagnostics["fingertip_error_mm"]  # (T, 2, 5): no left hand, right hand on target
    assert np.isnan(tips[:, 0]).all() and np.nanmedian(tips[ok, 1]) < lab.thresholds["fingertip_mm"]
    assert res.summary["label_verdict"]["verdict"] == "degraded"
    assert read_info(res.paths["dataset"])["total_frames"] == T
    # a skeleton with neither a torso nor a complete hand is still an error
    kp[:, hand_slice("right")] = np.nan
    kp[0, hand_slice("right")][:5] = gt[0, hand_slice("right")][:5]
    fx.write_dexycb(tmp_path / "none.pkl", kp, "right")
    imp = import_source("dexycb", tmp_path / "none.pkl", tmp_path / "imp2")
    with pytest.raises(H2HError, match="no frame has a torso .* or a complete hand"):
        convert_session(imp.session_path, tmp_path / "conv2", stages=("recover", "retarget"))
