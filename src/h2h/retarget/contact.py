"""Object-aware fingertip targets: the fingertips the human had in contact touch the object.

Optional input to retargeting: :class:`h2h.artifacts.objects.ObjectTrack` values (a rigid mesh,
its pose per frame and per-keypoint contact flags, in the keypoints' world frame). Before the
hand targets are built (:func:`h2h.retarget.stages.hand.hand_targets`), each fingertip keypoint
``x`` is replaced, at frame ``t``, by

- the nearest point of the posed object surface ``S_t`` when the source flags it in contact
  with that object and ``dist(x, S_t) <= max_shift_m`` (the contact term: a contact the
  keypoints place 7 mm off the surface becomes a contact on it);
- the nearest surface point too when it is *inside* the object (generalised winding number
  ``> 0.5``) without a contact flag (no penetration);
- itself otherwise (bit for bit: without objects, or with objects that nothing touches, the
  labels are unchanged).

The hand stage then tracks the moved tips (tip rows dominate its residual), and the similarity
``T_{h->r}`` carries them to the robot: the robot fingertip, mapped back by the inverse
similarity, lies on the surface as closely as the solve tracks its target. Only fingertips are
moved (they are the hand stage's position targets); contact flags on other keypoints are carried
and ignored. The hand length and calibration come from the unmoved keypoints.

The object geometry is never scaled: in whole-body retargeting the arm scale moves the robot
hand, so the contact holds in the hand's own frame (the object as the hand sees it), not in
the robot's world.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from h2h.artifacts import HAND_KEYPOINTS
from h2h.artifacts.objects import ObjectTrack
from h2h.errors import RetargetError
from h2h.retarget.stages.hand import FINGER_KEYPOINTS, FINGERS

#: A contact tip farther than this from the surface is not moved (the flag and the keypoints
#: disagree by more than a fingertip's size).
MAX_SHIFT_M = 0.03
#: The fingertip keypoints moved by the contact term, by hand keypoint name (thumb..pinky).
TIP_KEYPOINTS: tuple[str, ...] = tuple(FINGER_KEYPOINTS[f][-1] for f in FINGERS)


class MeshGeometry(NamedTuple):
    """A triangle mesh prepared for nearest-point queries (object frame).

    ``A, B, C (F, 3)`` triangle corners, ``centre (F, 3)`` and ``radius (F,)`` of a bounding
    sphere per triangle, ``lo, hi (3,)`` the mesh's bounding box, ``V (N, 3)`` vertices.
    """

    V: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def mesh_geometry(vertices_m: np.ndarray, faces: np.ndarray) -> MeshGeometry:
    """Prepare ``(V (N, 3), F (M, 3))`` for :func:`closest_points` and :func:`winding_number`."""
    V = np.asarray(vertices_m, float)
    F = np.asarray(faces, np.int64)
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    centre = (A + B + C) / 3.0
    radius = np.sqrt(np.max([((X - centre) ** 2).sum(-1) for X in (A, B, C)], axis=0))
    return MeshGeometry(V, A, B, C, centre, radius, V.min(0), V.max(0))


def closest_point_triangles(p: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The closest point of each triangle ``(A, B, C) (M, 3)`` to ``p (3,)``: ``(M, 3)``.

    Ericson, *Real-Time Collision Detection* 5.1.5: the Voronoi region of ``p`` (a vertex, an
    edge or the face) picks the formula.
    """
    ab, ac = B - A, C - A
    ap, bp, cp = p - A, p - B, p - C
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        den = va + vb + vc
        v, w = vb / den, vc / den
    regions = [
        (d1 <= 0) & (d2 <= 0),  # vertex A
        (d3 >= 0) & (d4 <= d3),  # vertex B
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge AB
        (d6 >= 0) & (d5 <= d6),  # vertex C
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge AC
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),  # edge BC
    ]
    points = [A, B, A + ab * t_ab[:, None], C, A + ac * t_ac[:, None], B + (C - B) * t_bc[:, None]]
    out = A + ab * v[:, None] + ac * w[:, None]  # the face
    for mask, q in zip(regions[::-1], points[::-1], strict=True):  # first region wins
        out = np.where(mask[:, None], q, out)
    return out


def closest_points(p: np.ndarray, mesh: MeshGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest surface point ``(Q, 3)`` and distance ``(Q,)`` [m] for queries ``p (Q, 3)``.

    Triangles whose bounding sphere is farther than the nearest vertex are skipped (they cannot
    hold the nearest point), so a query costs one pass over the vertices and centres plus the
    few triangles near it.
    """
    out, dist = np.empty_like(p), np.empty(len(p))
    for i, x in enumerate(p):
        ub = np.sqrt(((mesh.V - x) ** 2).sum(-1).min())
        lb = np.sqrt(((mesh.centre - x) ** 2).sum(-1)) - mesh.radius
        k = np.flatnonzero(lb <= ub + 1e-12)
        q = closest_point_triangles(x, mesh.A[k], mesh.B[k], mesh.C[k])
        d = np.sqrt(((q - x) ** 2).sum(-1))
        d = np.where(np.isfinite(d), d, np.inf)
        j = int(np.argmin(d))
        out[i], dist[i] = q[j], d[j]
    return out, dist


def winding_number(p: np.ndarray, mesh: MeshGeometry) -> np.ndarray:
    """Generalised winding number ``(Q,)`` of the mesh at ``p (Q, 3)`` (Jacobson et al. 2013):
    about +-1 inside a closed mesh, 0 outside, a fraction near holes. Solid angles by Van
    Oosterom and Strackee; queries outside the bounding box are 0 without a pass."""
    w = np.zeros(len(p))
    box = np.all((p >= mesh.lo) & (p <= mesh.hi), axis=1)
    for i in np.flatnonzero(box):
        a, b, c = mesh.A - p[i], mesh.B - p[i], mesh.C - p[i]
        la, lb, lc = (np.sqrt((x * x).sum(-1)) for x in (a, b, c))
        num = (a * np.cross(b, c)).sum(-1)
        den = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
        w[i] = np.arctan2(num, den).sum() / (2 * np.pi)
    return w


def _index(names: Sequence[str]) -> dict[str, int]:
    return {str(n): i for i, n in enumerate(names)}


def apply_contacts(
    positions_m: np.ndarray,
    keypoint_names: Sequence[str],
    objects: Sequence[ObjectTrack] | None,
    max_shift_m: float = MAX_SHIFT_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Move fingertip keypoints onto the objects' surfaces (module docstring).

    Args:
        positions_m: ``(T, K, 3)`` keypoints [m] (NaN = missing), in the objects' world frame.
        keypoint_names: ``(K,)`` their names (``{side}_hand_{finger}_tip`` are moved).
        objects: the objects; ``None`` or empty leaves ``positions_m`` as it is.
        max_shift_m: a flagged contact farther than this from the surface is not moved.

    Returns:
        ``(positions (T, K, 3), shift_m (T, K))``: the moved keypoints (a copy when anything
        moved) and how far each moved [m] (0 where it did not).
    """
    T, K = positions_m.shape[:2]
    shift = np.zeros((T, K))
    if not objects:
        return positions_m, shift
    idx = _index(keypoint_names)
    tips = np.array([idx[f"{s}_hand_{n}"] for s in ("left", "right") for n in TIP_KEYPOINTS
                     if f"{s}_hand_{n}" in idx], np.int64)  # fmt: skip
    out = positions_m.copy()
    for obj in objects:
        if obj.num_frames != T:
            raise RetargetError(f"object {obj.name!r} has {obj.num_frames} poses for {T} frames of keypoints")
        mesh = mesh_geometry(obj.vertices_m, obj.faces)
        cidx = _index(obj.contact_keypoints)
        col = np.array([cidx.get(str(keypoint_names[k]), -1) for k in tips], np.int64)
        for t in range(T):
            P = obj.T_world_obj[t]
            x = out[t, tips]  # (n, 3) world
            ok = np.isfinite(x).all(-1)
            if not np.isfinite(P).all() or not ok.any():
                continue
            R, p0 = P[:3, :3], P[:3, 3]
            x_obj = (x[ok] - p0) @ R  # world -> object frame (rigid: distances are kept)
            touch = np.array([c >= 0 and bool(obj.contact[t, c]) for c in col[ok]])
            q_obj, d = closest_points(x_obj, mesh)
            inside = np.abs(winding_number(x_obj, mesh)) > 0.5
            move = (touch & (d <= max_shift_m)) | inside
            if not move.any():
                continue
            k = tips[ok][move]
            out[t, k] = q_obj[move] @ R.T + p0
            shift[t, k] = d[move]
    return out, shift


def hand_keypoint_names(side: str) -> tuple[str, ...]:
    """The skeleton names ``{side}_hand_{name}`` of a bare ``(T, 21, 3)`` hand clip's keypoints."""
    return tuple(f"{side}_hand_{n}" for n in HAND_KEYPOINTS)
