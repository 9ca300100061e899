"""Object-aware retargeting (h2h.retarget.contact): contact fingertips touch the object surface.

Synthetic cases with a known answer: a box whose face sits a known distance beyond a fingertip
(flagged in contact), a box a fingertip penetrates (not flagged), and a box nothing touches
(results bit-identical to no object); plus the mesh queries against closed forms, the
``objects.npz`` artifact, the DexYCB importer writing it, and the shared DexYCB grasp.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from conftest import shared_path
from h2h.artifacts import HAND_KEYPOINTS, KEYPOINT_NAMES, Skeleton, hand_slice
from h2h.artifacts.objects import ObjectTrack, load_objects, save_objects
from h2h.cli.main import main
from h2h.errors import ObjectsFormatError
from h2h.importers.dexycb import import_dexycb, object_track, read_pickle
from h2h.retarget import contact
from h2h.retarget.chain import ChainStack
from h2h.retarget.hand_only import retarget_hand_keypoints
from h2h.retarget.retargeter import retarget_skeleton
from h2h.retarget.stages.hand import HAND_INDEX, hand_palm_frame
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

FPS = 30.0
T = 24
CONTACT = slice(6, 18)  # frames with the contact flag


def box_mesh(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed box ``(8, 3)`` vertices, ``(12, 3)`` outward-facing triangles, centred at 0."""
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half
    F = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    return V, F


def _frame_along(n: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is the unit vector ``n``."""
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, n)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(n, x), n], axis=1)


def box_beyond(
    kp: np.ndarray, tip: str, gap_m: float, half: np.ndarray, names, flagged: slice
) -> ObjectTrack:
    """A box whose -z face is ``gap_m`` beyond keypoint ``tip`` along its finger's last segment
    (negative: the tip is inside by ``-gap_m``), following the hand; contact flagged on ``flagged``."""
    x = kp[:, HAND_INDEX[tip]]
    d = x - kp[:, HAND_INDEX[tip.replace("tip", "dip" if "thumb" not in tip else "ip")]]
    poses = np.tile(np.eye(4), (len(kp), 1, 1))
    for t in range(len(kp)):
        n = d[t] / np.linalg.norm(d[t])
        poses[t, :3, :3] = _frame_along(n)
        poses[t, :3, 3] = x[t] + n * (gap_m + half[2])
    V, F = box_mesh(half)
    c = np.zeros((len(kp), len(names)), bool)
    c[flagged, list(names).index(names[HAND_INDEX[tip]])] = True
    return ObjectTrack("box", V, F, poses, names, c)


_MESHES: dict[int, contact.MeshGeometry] = {}


def surface_distance(p: np.ndarray, obj: ObjectTrack, t: int) -> tuple[float, float]:
    """(distance to the surface [m], winding number) of world point ``p`` at frame ``t``."""
    P = obj.T_world_obj[t]
    x = (p[None] - P[:3, 3]) @ P[:3, :3]
    mesh = _MESHES.setdefault(id(obj.vertices_m), contact.mesh_geometry(obj.vertices_m, obj.faces))
    return float(contact.closest_points(x, mesh)[1][0]), float(contact.winding_number(x, mesh)[0])


@pytest.fixture(scope="module")
def clip():
    m = primeu_model()
    q = synthetic_robot_trajectory(m, T, FPS, seed=3)
    skel = synthetic_skeleton_from_robot(m, q, FPS, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    return m, skel, skel.positions_m[:, hand_slice("right")].copy()


def _robot_tips_in_kp_frame(m, kp: np.ndarray, res) -> np.ndarray:  # noqa: ANN001
    """The robot's fingertips mapped back by the inverse similarity into ``kp``'s frame."""
    hm = m.hands[1]
    n = len(kp)
    tips = (
        ChainStack(list(hm.chains), repeat=n).fk(hm.unflat(res.q).reshape(n * 5, hm.nv)).pos[:, hm.tip_point]
    )
    M = hand_palm_frame(kp, "right").R @ hm.R_off.T
    return kp[:, :1] + np.einsum("tij,tkj->tki", M, tips.reshape(n, 5, 3) - hm.wrist_pos) / res.hand_scale


def test_mesh_queries_match_closed_forms():
    half = np.array([0.02, 0.03, 0.04])
    mesh = contact.mesh_geometry(*box_mesh(half))
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.08, 0.08, (200, 3))
    q, d = contact.closest_points(p, mesh)
    outside = np.linalg.norm(np.maximum(np.abs(p) - half, 0), axis=1)
    inside = np.all(np.abs(p) < half, axis=1)
    depth = np.min(half - np.abs(p), axis=1)
    np.testing.assert_allclose(d, np.where(inside, depth, outside), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=1), d, atol=1e-12)
    w = contact.winding_number(p, mesh)
    np.testing.assert_allclose(w, inside.astype(float), atol=1e-9)


def test_contact_fingertip_lands_on_a_box_6mm_beyond_it(clip):
    m, _, kp = clip
    names = contact.hand_keypoint_names("right")
    obj = box_beyond(kp, "index_tip", 0.006, np.array([0.006, 0.006, 0.01]), names, CONTACT)
    hm, idx = m.hands[1], m.hand_index[1]
    kw = dict(fps=FPS, **m.limits(idx))
    plain = retarget_hand_keypoints(kp, hm, **kw)
    res = retarget_hand_keypoints(kp, hm, objects=(obj,), **kw)
    p0, p1 = _robot_tips_in_kp_frame(m, kp, plain), _robot_tips_in_kp_frame(m, kp, res)
    before = [surface_distance(p0[t, 1], obj, t)[0] for t in range(T)[CONTACT]]
    after = [surface_distance(p1[t, 1], obj, t)[0] for t in range(T)[CONTACT]]
    assert np.min(before) > 0.005  # the human's tip is 6 mm off, and the plain robot copies it
    assert np.max(after) < 1e-3  # with the contact term the robot tip is on the face
    np.testing.assert_allclose(res.contact_shift_mm[CONTACT, 1], 6.0, atol=1e-6)
    assert np.all(res.contact_shift_mm[:, [0, 2, 3, 4]] == 0)
    assert np.all(res.contact_shift_mm[: CONTACT.start] == 0)
    # the other fingers keep their targets
    assert np.abs(p1[:, [0, 2, 3, 4]] - p0[:, [0, 2, 3, 4]]).max() < 1e-3
    assert np.all(res.status == "ok")


def test_a_penetrating_fingertip_is_pushed_out_without_a_contact_flag(clip):
    m, _, kp = clip
    names = contact.hand_keypoint_names("right")
    obj = box_beyond(kp, "thumb_tip", -0.004, np.array([0.01, 0.01, 0.01]), names, slice(0, 0))
    hm = m.hands[1]
    res = retarget_hand_keypoints(kp, hm, fps=FPS, objects=(obj,))
    p = _robot_tips_in_kp_frame(m, kp, res)
    for t in range(T):
        d_human, w_human = surface_distance(kp[t, HAND_INDEX["thumb_tip"]], obj, t)
        assert w_human > 0.99 and d_human > 0.0039  # the human thumb tip is 4 mm inside
        d, w = surface_distance(p[t, 0], obj, t)
        assert d < 5e-4 or w < 0.5  # the robot's is on the surface or outside
    np.testing.assert_allclose(res.contact_shift_mm[:, 0], 4.0, atol=1e-6)


def test_no_object_or_an_untouched_object_changes_nothing(clip):
    m, skel, kp = clip
    far = ObjectTrack(
        "far",
        *box_mesh(np.full(3, 0.05)),
        np.tile(np.eye(4), (T, 1, 1)) + np.pad(np.full((T, 3, 1), 5.0), ((0, 0), (0, 1), (3, 0))),
        KEYPOINT_NAMES,
        np.zeros((T, len(KEYPOINT_NAMES)), bool),
    )
    a = retarget_skeleton(skel, m)
    b = retarget_skeleton(skel, m, objects=(far,))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.status, b.status)
    assert np.all(b.diagnostics["contact_shift_mm"] == 0)
    assert "contact_shift_mm" not in a.diagnostics
    hm = m.hands[1]
    np.testing.assert_array_equal(
        retarget_hand_keypoints(kp, hm).q, retarget_hand_keypoints(kp, hm, objects=()).q
    )


def test_whole_body_contact_moves_the_fingertip_target(clip):
    m, skel, kp = clip
    o = box_beyond(
        kp, "middle_tip", 0.005, np.array([0.006, 0.006, 0.01]), contact.hand_keypoint_names("right"), CONTACT
    )
    names = list(KEYPOINT_NAMES)
    cols = [names.index(n) for n in o.contact_keypoints]
    c = np.zeros((T, len(names)), bool)
    c[:, cols] = o.contact
    obj = ObjectTrack("box", o.vertices_m, o.faces, o.T_world_obj, KEYPOINT_NAMES, c)
    lab = retarget_skeleton(skel, m, objects=(obj,))
    shift = lab.diagnostics["contact_shift_mm"]  # (T, 2, 5)
    np.testing.assert_allclose(shift[CONTACT, 1, 2], 5.0, atol=1e-4)
    assert np.count_nonzero(shift) == CONTACT.stop - CONTACT.start
    assert np.nanmax(lab.diagnostics["fingertip_error_mm"][CONTACT, 1]) < 15.0  # tracked, not degraded


def test_objects_npz_round_trip_and_bad_input(tmp_path):
    V, F = box_mesh(np.full(3, 0.02))
    names = contact.hand_keypoint_names("left")
    obj = ObjectTrack("mug", V, F, np.tile(np.eye(4), (5, 1, 1)), names, np.eye(5, 21, dtype=bool))
    back = load_objects(save_objects(tmp_path / "objects.npz", [obj]))
    assert back[0].name == "mug" and back[0].contact_keypoints == names
    np.testing.assert_array_equal(back[0].contact, obj.contact)
    with pytest.raises(ObjectsFormatError, match="millimetres"):
        ObjectTrack("mug", V * 1000, F, obj.T_world_obj, names, obj.contact)
    with pytest.raises(ObjectsFormatError, match="indices"):
        ObjectTrack("mug", V, F + 8, obj.T_world_obj, names, obj.contact)
    with pytest.raises(ObjectsFormatError, match="unknown contact keypoints"):
        ObjectTrack("mug", V, F, obj.T_world_obj, ("left_hand_sixth_tip",), np.zeros((5, 1), bool))


def test_dexycb_importer_writes_the_object_in_the_skeleton_frame(clip, tmp_path):
    _, _, kp = clip
    V, F = box_mesh(np.full(3, 0.02))
    poses = np.tile(np.eye(4), (T, 1, 1))
    poses[:, :3, 3] = kp[:, 0] + [0.0, 0.05, 0.0]
    src = {
        "world_hand_joints": kp.astype(np.float32),
        "object_mesh_vertices": V,
        "object_mesh_faces": F.astype(float),
        "object_poses": poses,
        "contact_joint_indices": [[8, 12]] * T,
    }
    with open(tmp_path / "g.pkl", "wb") as fh:
        pickle.dump(src, fh)
    res = import_dexycb(tmp_path / "g.pkl", tmp_path / "out", side="right", up_axis="-y")
    (obj,) = load_objects(tmp_path / "out" / "objects.npz")
    skel = Skeleton.load(res.skeleton_path)
    wrist = skel.positions_m[:, KEYPOINT_NAMES.index("right_hand_wrist")]
    np.testing.assert_allclose(
        obj.T_world_obj[:, :3, 3] - wrist, np.tile([0, 0, -0.05], (T, 1)), atol=1e-6
    )  # +y is down
    assert (
        obj.contact[:, [HAND_INDEX["index_tip"], HAND_INDEX["middle_tip"]]].all()
        and obj.contact.sum() == 2 * T
    )
    assert obj.contact_keypoints[0] == "right_hand_" + HAND_KEYPOINTS[0]


def test_shared_dexycb_contact_fingertips_touch_the_object():
    path = shared_path("dexycb-grasp", "dexycb_motion.pkl")
    d = read_pickle(path)
    kp = np.asarray(d["world_hand_joints"], float)
    obj = object_track(d, "right", up_axis="z")
    m = primeu_model()
    hm, idx = m.hands[1], m.hand_index[1]
    res = retarget_hand_keypoints(
        kp,
        hm,
        fps=FPS,
        **m.limits(idx),
        objects=(obj,),
    )
    p = _robot_tips_in_kp_frame(m, kp, res)
    tips = [HAND_INDEX[n] for n in contact.TIP_KEYPOINTS]
    dist = [
        surface_distance(p[t, f], obj, t)[0]
        for t in range(len(kp))
        for f in range(5)
        if obj.contact[t, tips[f]]
    ]
    assert len(dist) > 100
    assert np.median(dist) < 5e-4  # the human's own tips: 7 mm median
    assert np.all(res.status == "ok")


def test_cli_retarget_hand_keypoints_with_objects(clip, tmp_path, capsys):
    _, _, kp = clip
    obj = box_beyond(
        kp, "index_tip", 0.006, np.array([0.006, 0.006, 0.01]), contact.hand_keypoint_names("right"), CONTACT
    )
    np.save(tmp_path / "kp.npy", kp)
    save_objects(tmp_path / "objects.npz", [obj])
    out = tmp_path / "hand.npz"
    args = ["retarget", "--hand-keypoints", str(tmp_path / "kp.npy"), "-o", str(out), "--json"]
    assert main([*args, "--objects", str(tmp_path / "objects.npz")]) == 0
    with np.load(out) as z:
        np.testing.assert_allclose(z["contact_shift_mm"][CONTACT, 1], 6.0, atol=1e-4)
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    assert main([*args, "--objects", str(tmp_path / "bad.npz")]) == 1
    assert "objects" in capsys.readouterr().err
