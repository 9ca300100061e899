"""The robot as the retargeter sees it: hand, arm, neck and waist chains, resolved once by name.

Built from an embodiment's **groups and sites** (no robot's joint names appear here). Chains
(from KIN's :class:`h2h.kinematics.KinematicModel`, ``emb.model``, so the robot is parsed once;
its sites count as fixed child links named as the site):

==========  =========================================  ===========================================
chain       base link -> points                        joints (variables)
==========  =========================================  ===========================================
finger      link of site ``{side}_wrist`` (the hand    the actuated joints on the path (a subset
            root) -> finger points, site               of group ``{side}_hand``; mimic joints
            ``{side}_{finger}_tip``                    follow them)
arm         parent of the first ``{side}_arm`` joint   group ``{side}_arm``
            (torso) -> hand root, sites ``{side}_wrist``,
            ``{side}_elbow``, ``{side}_shoulder``
neck        torso -> site ``head``                     group ``neck`` (none: an empty chain, the
                                                       head residual is skipped, see ``notes``)
waist       parent of the first ``waist`` joint         group ``waist``
            (pelvis) -> torso link
==========  =========================================  ===========================================

The body stack puts [left arm, right arm, neck, waist] in one :class:`ChainStack` (padded to the
longest) so that arms, neck and waist are solved in the same batched LM calls; each chain's first
point is its orientation target (hand root / head / torso link).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from h2h.errors import RetargetError, UnknownNameError
from h2h.retarget.chain import (
    Chain,
    ChainStack,
    URDFJoint,
    chain_from_urdf,
    joints_from_model,
    read_urdf_joints,
)
from h2h.retarget.convention import torso_frame
from h2h.retarget.stages.arm import arm_bone_lengths_m
from h2h.retarget.stages.hand import ROBOT_FINGERS, HandModel

SIDES = ("left", "right")
#: Body stack element order (per frame).
BODY_CHAINS = ("left_arm", "right_arm", "neck", "waist")
NO_NECK_NOTE = "robot has no neck group: head orientation residual skipped"


@dataclass(frozen=True)
class RobotModel:
    """Everything the stages need, with index maps into the action-order vector.

    Attributes:
        name: robot name.
        action_order: the J joint names.
        lower, upper, velocity_limit, acceleration_limit: ``(J,)`` limits [rad, rad/s, rad/s^2].
        hands: left and right :class:`HandModel`.
        body_chains: [left arm, right arm, neck, waist] :class:`Chain` (neck/waist may be empty).
        hand_index: ``(2, 5 nv)`` action indices of the hand variables, finger-major with each
            finger padded to ``nv`` (-1 for padding; :attr:`HandModel.finger_var`).
        body_index: ``(4, nb)`` action indices of the body chain joints, -1 for padding.
        shoulder_pos: ``(2, 3)`` robot shoulder points in the torso frame [m].
        arm_length_m: ``(2,)`` shoulder->elbow + elbow->wrist at rest [m].
        R_torso_kp: ``(3, 3)`` the convention's torso keypoint frame in torso-link coordinates.
        home: ``(J,)`` rest posture used for missing parts.
        notes: what the robot cannot do that retargeting skips (e.g. :data:`NO_NECK_NOTE`).
    """

    name: str
    action_order: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    hands: tuple[HandModel, HandModel]
    body_chains: tuple[Chain, ...]
    hand_index: np.ndarray
    body_index: np.ndarray
    shoulder_pos: np.ndarray
    arm_length_m: np.ndarray
    R_torso_kp: np.ndarray
    home: np.ndarray
    notes: tuple[str, ...] = ()

    @property
    def dof(self) -> int:
        return len(self.action_order)

    @property
    def has_neck(self) -> bool:
        return self.body_chains[2].n > 0

    @functools.cached_property
    def hand_kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Both hands' constants stacked (left, right) for the compiled kernels, built once:
        ``kp_index (2, 5, P)``, ``R_off (2, 3, 3)``, ``wrist_pos (2, 3)``."""
        hm = self.hands
        out = (
            np.ascontiguousarray(np.stack([h.kp_index for h in hm]), dtype=np.int64),
            np.stack([h.R_off for h in hm]).astype(float),
            np.stack([h.wrist_pos for h in hm]).astype(float),
        )
        for a in out:
            a.flags.writeable = False
        return out

    def hand_q(self, q: np.ndarray, j: int) -> np.ndarray:
        """``(..., 5, nv)`` hand ``j``'s finger variables from ``q (..., J)`` (padding 0)."""
        idx = self.hand_index[j]
        v = np.where(idx >= 0, q[..., np.maximum(idx, 0)], 0.0)
        return v.reshape(q.shape[:-1] + (5, -1))

    def set_hand_q(self, q: np.ndarray, j: int, qh: np.ndarray) -> None:
        """Write ``qh (..., 5, nv)`` into ``q (..., J)`` (padding dropped)."""
        idx = self.hand_index[j]
        m = idx >= 0
        q[..., idx[m]] = qh.reshape(qh.shape[:-2] + (-1,))[..., m]

    def body_joints(self, b: int) -> np.ndarray:
        """Action indices of body chain ``b``'s joints (no padding)."""
        idx = self.body_index[b]
        return idx[idx >= 0]

    def hand_joints(self, j: int) -> np.ndarray:
        """Action indices of hand ``j``'s joints (no padding)."""
        idx = self.hand_index[j]
        return idx[idx >= 0]

    def limits(self, cols: np.ndarray) -> dict[str, np.ndarray]:
        """The position, velocity and acceleration limits of the action columns ``cols``, as the
        keyword arguments of :func:`h2h.retarget.hand_only.retarget_hand_keypoints`."""
        return {
            "lower": self.lower[cols],
            "upper": self.upper[cols],
            "velocity_limit": self.velocity_limit[cols],
            "acceleration_limit": self.acceleration_limit[cols],
        }

    def index(self, name: str) -> int:
        if name not in self.action_order:
            raise UnknownNameError("joint", name, self.action_order)
        return self.action_order.index(name)

    @classmethod
    def from_embodiment(cls, emb) -> RobotModel:  # noqa: ANN001 - h2h.embodiment.Embodiment
        """Resolve the chains of an :class:`h2h.embodiment.Embodiment` from its groups and sites."""
        home = emb.keyframes.get("home") if hasattr(emb, "keyframes") else None
        return cls.from_joints(
            joints_from_model(emb.model),
            emb.action_order,
            emb.groups,
            emb.velocity_limit,
            emb.acceleration_limit,
            name=emb.name,
            home=home,
        )

    @classmethod
    def from_urdf(
        cls,
        urdf_path: str | os.PathLike,
        action_order: Sequence[str],
        groups: Mapping[str, Sequence[str]],
        velocity_limit: np.ndarray,
        acceleration_limit: np.ndarray,
        name: str | None = None,
        home: np.ndarray | None = None,
    ) -> RobotModel:
        """Build from a URDF whose sites are fixed leaf links named as the sites."""
        return cls.from_joints(
            read_urdf_joints(urdf_path), action_order, groups, velocity_limit, acceleration_limit,
            name or os.path.splitext(os.path.basename(str(urdf_path)))[0], home,
        )  # fmt: skip

    @classmethod
    def from_joints(
        cls,
        joints: dict[str, URDFJoint],
        action_order: Sequence[str],
        groups: Mapping[str, Sequence[str]],
        velocity_limit: np.ndarray,
        acceleration_limit: np.ndarray,
        name: str = "robot",
        home: np.ndarray | None = None,
    ) -> RobotModel:
        """Build from joints keyed by child link (:func:`h2h.retarget.chain.joints_from_model` of
        KIN's :class:`h2h.kinematics.KinematicModel`, whose sites count as links) and the
        embodiment's groups (``{side}_arm``, ``{side}_hand``, optional ``neck``, ``waist``).

        Raises:
            RetargetError: a group or site the retargeter needs is missing, or a chain's joints
                differ from its group.
        """
        by_name = {j.name: j for j in joints.values()}
        order = tuple(action_order)
        missing = [n for n in order if n not in by_name]
        if missing:
            raise UnknownNameError("joint", missing[0], sorted(by_name))
        links = set(joints) | {j.parent for j in joints.values()}
        I = np.eye(4)

        def need_link(n: str) -> str:
            if n not in links:
                raise UnknownNameError("site", n, sorted(links))
            return n

        def group(g: str) -> tuple[str, ...]:
            if g not in groups:
                raise RetargetError(f"robot {name!r} has no joint group {g!r} (groups: {sorted(groups)})")
            return tuple(groups[g])

        hands, chains = [], []
        for s in SIDES:
            wrist = need_link(f"{s}_wrist")
            root = joints[wrist].parent  # the wrist site's link is the hand root
            tips = [(need_link(f"{s}_{f}_tip"), I) for f in ROBOT_FINGERS]
            hm = HandModel.from_tips(joints, s, root, tips, (wrist, I))
            if set(hm.joint_names) != set(group(f"{s}_hand")):
                raise RetargetError(
                    f"{s} finger chains move {sorted(hm.joint_names)}, but group {s}_hand is "
                    f"{sorted(group(f'{s}_hand'))}"
                )
            hands.append(hm)
            arm = group(f"{s}_arm")
            pts = {
                "hand": (root, I),
                "wrist": (wrist, I),
                "elbow": (need_link(f"{s}_elbow"), I),
                "shoulder": (need_link(f"{s}_shoulder"), I),
            }
            chains.append(_group_chain(joints, by_name[arm[0]].parent, pts, arm, f"{s}_arm"))
        torso = chains[0].base_link
        if chains[1].base_link != torso:
            raise RetargetError(
                f"both arms must hang from one torso link, got {torso!r}, {chains[1].base_link!r}"
            )
        notes: list[str] = []
        if "neck" in groups and groups["neck"]:
            chains.append(
                _group_chain(joints, torso, {"head": (need_link("head"), I)}, group("neck"), "neck")
            )
        else:
            head = "head" if "head" in links else torso
            chains.append(chain_from_urdf(joints, torso, {"head": (head, I)}))
            notes.append(NO_NECK_NOTE)
        if "waist" in groups and groups["waist"]:
            waist = group("waist")
            chains.append(
                _group_chain(joints, by_name[waist[0]].parent, {"torso": (torso, I)}, waist, "waist")
            )
        else:
            chains.append(chain_from_urdf(joints, torso, {"torso": (torso, I)}))
            notes.append("robot has no waist group: torso orientation residual skipped")
        if chains[2].n and chains[2].n != 3 or chains[3].n and chains[3].n != 3:
            raise RetargetError("neck/waist chains must have 3 joints (or none); check the robot's groups")
        lower = np.array([by_name[n].lower for n in order])
        upper = np.array([by_name[n].upper for n in order])
        nv = max(h.nv for h in hands)
        hand_index = -np.ones((2, 5, nv), np.int64)  # finger-major, each finger padded to nv
        for j, h in enumerate(hands):
            for f, k in zip(*np.nonzero(h.finger_var >= 0), strict=True):
                hand_index[j, f, k] = order.index(h.joint_names[h.finger_var[f, k]])
        hand_index = hand_index.reshape(2, 5 * nv)
        body_index = -np.ones((4, max(c.n for c in chains)), np.int64)
        for b, c in enumerate(chains):
            body_index[b, : c.n] = [order.index(n) for n in c.joint_names]
        stack = ChainStack(chains)
        rest = stack.fk(np.zeros((4, stack.n)))
        shoulder = rest.pos[:2, 3]  # (2, 3) in torso frame
        arm_len = arm_bone_lengths_m(rest.pos[:2]).sum(axis=-1)  # (2,)
        # torso keypoint frame of the robot: shoulders + waist centre as "mid-hip" (torso coordinates)
        T_pelvis_torso = np.eye(4)
        T_pelvis_torso[:3, :3], T_pelvis_torso[:3, 3] = rest.rot[3, 0], rest.pos[3, 0]
        centre = axes_centre(chains[3])[0] if chains[3].nj else np.zeros(3)
        waist_c = np.linalg.inv(T_pelvis_torso) @ np.append(centre, 1.0)
        mid_hip = np.broadcast_to(waist_c[:3], (1, 3))
        R_kp = torso_frame(shoulder[None, 0], shoulder[None, 1], mid_hip, mid_hip).R[0]
        home_q = np.clip(np.zeros(len(order)) if home is None else np.asarray(home, float), lower, upper)
        return cls(
            name,
            order,
            lower,
            upper,
            np.asarray(velocity_limit, float),
            np.asarray(acceleration_limit, float),
            tuple(hands),
            tuple(chains),
            hand_index,
            body_index,
            shoulder,
            arm_len,
            R_kp,
            home_q,
            tuple(notes),
        )

    def waist_centre_pelvis(self) -> np.ndarray:
        """Waist joint centre in the pelvis frame [m] (the robot's "mid-hip" point):
        :func:`axes_centre` of the waist joints."""
        c = self.body_chains[3]
        return axes_centre(c)[0] if c.nj else np.zeros(3)

    @functools.cached_property
    def arm_bones_rigid(self) -> bool:
        """Whether the shoulder->elbow and elbow->wrist distances of both arm chains are the
        same in every posture (within 1e-6 m over 64 seeded configurations inside the limits).

        A human-like arm (spherical shoulder, elbow on the axis line, wrist point past no joint)
        is; an arm whose shoulder axes do not meet, or whose wrist site lies past wrist joints
        that do not meet, is not: its keypoint arm length depends on the posture
        (:func:`h2h.retarget.calibration.refine_arm_scale`)."""
        rng = np.random.default_rng(0)
        for c in self.body_chains[:2]:
            lo, hi = np.clip(c.lower, -np.pi, np.pi), np.clip(c.upper, -np.pi, np.pi)  # continuous: +-inf
            q = np.vstack([np.zeros(c.n), rng.uniform(lo, hi, (64, c.n))])
            p = ChainStack([c], repeat=len(q)).fk(q).pos  # (65, M, 3): hand, wrist, elbow, shoulder
            bones = arm_bone_lengths_m(p)  # (65, 2)
            if np.abs(bones - bones[0]).max() > 1e-6:
                return False
        return True


def axes_centre(chain: Chain) -> tuple[np.ndarray, float]:
    """The point [chain base frame, m] nearest to the chain's joint axes at rest, and the largest
    distance from it to an axis [m].

    Each axis is weighted by its joint's range squared: a point at distance ``d`` from an axis
    turned by ``theta`` moves ``~ d theta`` against the link, so this point moves least with the
    chain over its range. Where every axis passes within 1e-9 m of the first joint's origin (a
    spherical joint, e.g. a human-like waist), that origin is returned as it is.
    """
    T = np.eye(4)
    pts, dirs = [], []
    for i in range(chain.nj):
        T = T @ chain.T_fixed[i]  # joint i's frame at rest (all joints at 0)
        pts.append(T[:3, 3].copy())
        dirs.append(T[:3, :3] @ chain.axis[i])
    P, A = np.array(pts), np.array(dirs) / np.linalg.norm(dirs, axis=-1, keepdims=True)  # (nj, 3)

    def dist(x: np.ndarray) -> np.ndarray:  # (nj,) distance from x to each axis
        r = x - P
        return np.linalg.norm(r - (r * A).sum(-1, keepdims=True) * A, axis=-1)

    if dist(P[0]).max() <= 1e-9:
        return P[0], float(dist(P[0]).max())
    var = chain.joint_var if chain.joint_var is not None else np.arange(chain.nj)
    w = (chain.upper - chain.lower)[var] ** 2
    w = np.where(np.isfinite(w), w, 4 * np.pi**2)  # continuous joints: one full turn
    proj = np.eye(3)[None] - A[:, :, None] * A[:, None, :]  # (nj, 3, 3) onto each axis' normal plane
    M = (w[:, None, None] * proj).sum(0)
    b = np.einsum("n,nij,nj->i", w, proj, P)
    x = np.linalg.lstsq(M, b, rcond=None)[0]
    return x, float(dist(x).max())


def _group_chain(joints, base: str, points: dict, names: tuple[str, ...], what: str) -> Chain:  # noqa: ANN001
    """A chain whose variables must be exactly the group ``names`` (in order)."""
    c = chain_from_urdf(joints, base, points)
    if c.joint_names != tuple(names):
        raise RetargetError(
            f"the {what} chain moves {list(c.joint_names)}, but group {what} is {list(names)}"
        )
    return c
