"""The robot as the retargeter sees it: hand, arm, neck and waist chains, resolved once by name.

Chains (built from KIN's :class:`h2h.kinematics.KinematicModel`, ``emb.model``, so the robot is
parsed once; its sites count as fixed child links named as the site):

==========  =========================================  ===========================================
chain       base link -> points                        joints
==========  =========================================  ===========================================
finger      ``{side}_palm_link`` -> joint1/3/4 links,  ``{side}_finger{f}_joint1..4``
            tip link
arm         parent of ``{side}_shoulder_pitch_joint``  the 7 ``{side}_arm`` joints
            (torso) -> hand root, ``{side}_wrist``,
            ``{side}_elbow``, ``{side}_shoulder``
neck        parent of ``neck_yaw_joint`` -> head link  ``neck_*``
waist       parent of ``waist_yaw_joint`` (pelvis)     ``waist_*``
            -> torso link
==========  =========================================  ===========================================

The body stack puts [left arm, right arm, neck, waist] in one :class:`ChainStack` (padded to 7
joints) so that arms, neck and waist are solved in the same batched LM calls; each chain's first
point is its orientation target (hand root / head / torso link).
"""

from __future__ import annotations

import os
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
from h2h.retarget.stages.hand import HandModel

SIDES = ("left", "right")
#: Body stack element order (per frame).
BODY_CHAINS = ("left_arm", "right_arm", "neck", "waist")


@dataclass(frozen=True)
class RobotModel:
    """Everything the stages need, with index maps into the action-order vector.

    Attributes:
        name: robot name.
        action_order: the J joint names.
        lower, upper, velocity_limit, acceleration_limit: ``(J,)`` limits [rad, rad/s, rad/s^2].
        hands: left and right :class:`HandModel`.
        body_chains: [left arm, right arm, neck, waist] :class:`Chain`.
        hand_index: ``(2, 20)`` action indices of the hand joints (HandModel order).
        body_index: ``(4, 7)`` action indices of the body chain joints, -1 for padding.
        shoulder_pos: ``(2, 3)`` robot shoulder points in the torso frame [m].
        arm_length_m: ``(2,)`` shoulder->elbow + elbow->wrist at rest [m].
        R_torso_kp: ``(3, 3)`` the convention's torso keypoint frame in torso-link coordinates.
        home: ``(J,)`` rest posture used for missing parts.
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

    @property
    def dof(self) -> int:
        return len(self.action_order)

    def index(self, name: str) -> int:
        if name not in self.action_order:
            raise UnknownNameError("joint", name, self.action_order)
        return self.action_order.index(name)

    @classmethod
    def from_embodiment(cls, emb) -> RobotModel:  # noqa: ANN001 - h2h.embodiment.Embodiment
        """Resolve chains of an :class:`h2h.embodiment.Embodiment` (PrimeU naming)."""
        home = emb.keyframes.get("home") if hasattr(emb, "keyframes") else None
        return cls.from_joints(
            joints_from_model(emb.model),
            emb.action_order,
            emb.velocity_limit,
            emb.acceleration_limit,
            name=emb.name,
            home=home,
        )

    @classmethod
    def from_urdf(
        cls,
        urdf_path: str | os.PathLike,
        action_order: tuple[str, ...] | list[str],
        velocity_limit: np.ndarray,
        acceleration_limit: np.ndarray,
        name: str = "primeu",
        home: np.ndarray | None = None,
    ) -> RobotModel:
        """Build from a URDF with PrimeU joint/site names and the given action order and limits."""
        return cls.from_joints(
            read_urdf_joints(urdf_path), action_order, velocity_limit, acceleration_limit, name, home
        )

    @classmethod
    def from_joints(
        cls,
        joints: dict[str, URDFJoint],
        action_order: tuple[str, ...] | list[str],
        velocity_limit: np.ndarray,
        acceleration_limit: np.ndarray,
        name: str = "primeu",
        home: np.ndarray | None = None,
    ) -> RobotModel:
        """Build from joints keyed by child link (:func:`h2h.retarget.chain.joints_from_model` of
        KIN's :class:`h2h.kinematics.KinematicModel`, whose sites count as links)."""
        by_name = {j.name: j for j in joints.values()}
        order = tuple(action_order)
        missing = [n for n in order if n not in by_name]
        if missing:
            raise UnknownNameError("joint", missing[0], sorted(by_name))
        links = set(joints) | {j.parent for j in joints.values()}
        I = np.eye(4)

        def need_link(n: str) -> str:
            if n not in links:
                raise UnknownNameError("link/site", n, sorted(links))
            return n

        hands = tuple(HandModel.from_urdf_joints(joints, s) for s in SIDES)
        chains = []
        for s in SIDES:
            base = by_name[f"{s}_shoulder_pitch_joint"].parent
            root = hands[SIDES.index(s)].root_link
            pts = {
                "hand": (root, I),
                "wrist": (need_link(f"{s}_wrist"), I),
                "elbow": (need_link(f"{s}_elbow"), I),
                "shoulder": (need_link(f"{s}_shoulder"), I),
            }
            chains.append(chain_from_urdf(joints, base, pts))
        torso = by_name["neck_yaw_joint"].parent
        head = need_link("head")  # the semantic head site (x forward, z up at rest)
        chains.append(chain_from_urdf(joints, torso, {"head": (head, I)}))
        pelvis = by_name["waist_yaw_joint"].parent
        chains.append(chain_from_urdf(joints, pelvis, {"torso": (torso, I)}))
        if chains[3].n != 3 or chains[2].n != 3:
            raise RetargetError("neck/waist chains do not have 3 joints each; check the robot's naming")
        if chains[0].base_link != torso:
            raise RetargetError(
                f"arms must hang from the neck's parent link {torso!r}, got {chains[0].base_link!r}"
            )
        lower = np.array([by_name[n].lower for n in order])
        upper = np.array([by_name[n].upper for n in order])
        hand_index = np.array([[order.index(n) for n in h.joint_names] for h in hands])
        body_index = -np.ones((4, 7), int)
        for b, c in enumerate(chains):
            body_index[b, : c.n] = [order.index(n) for n in c.joint_names]
        stack = ChainStack(chains)
        rest = stack.fk(np.zeros((4, stack.n)))
        shoulder = rest.pos[:2, 3]  # (2, 3) in torso frame
        arm_len = np.linalg.norm(rest.pos[:2, 2] - shoulder, axis=-1) + np.linalg.norm(
            rest.pos[:2, 1] - rest.pos[:2, 2], axis=-1
        )
        # torso keypoint frame of the robot: shoulders + waist centre as "mid-hip" (torso coordinates)

        T_pelvis_torso = np.eye(4)
        T_pelvis_torso[:3, :3], T_pelvis_torso[:3, 3] = rest.rot[3, 0], rest.pos[3, 0]
        waist_c = np.linalg.inv(T_pelvis_torso) @ np.append(chains[3].T_fixed[0, :3, 3], 1.0)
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
            hands,
            tuple(chains),
            hand_index,
            body_index,
            shoulder,
            arm_len,
            R_kp,
            home_q,
        )

    def waist_centre_pelvis(self) -> np.ndarray:
        """Waist joint centre in the pelvis frame [m] (the robot's "mid-hip" point)."""
        return self.body_chains[3].T_fixed[0, :3, 3].copy()
