"""Forward kinematics and Jacobians of the ADARS model with Pinocchio (no simulator).

The IK solvers work on one side at a time: the two arms share no joint, so the
whole-system problem splits into two independent 18-DOF problems (arm 6 + thumb,
index, middle 4 each); the ring finger is held tucked.  The joint order of ``q``
is the model's (every movable joint of the URDF, as Pinocchio lists them).

Model apart from state: the Pinocchio ``Model`` of a URDF is built once per process and never
written; each :class:`Kinematics` has its own ``Data``, which every ``update`` writes.  A
query's :class:`~toolkit.stages.Session` owns one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .description import FINGERS, SIDES
from .urdf import FINGER_JOINT_NUMBERS, UR5_JOINTS, RobotModel

def finger_joint_names(side: str, finger: str) -> list[str]:
    return [f"{side}_joint_{k}.0" for k in FINGER_JOINT_NUMBERS[finger]]


def arm_joint_names(side: str) -> list[str]:
    return [f"{side}_{j}" for j in UR5_JOINTS]


def contact_frame(side: str, finger: str) -> str:
    return f"{side}_{finger}_contact"


def joint_permutation(kin: "Kinematics", model_joint_names) -> np.ndarray:
    """``perm`` with model joint i at kinematics index perm[i]; ConfigError when the two
    models do not have the same joints."""
    names = list(kin.joint_names)
    if sorted(names) != sorted(model_joint_names):
        raise ConfigError("the kinematics model and the robot model disagree on the joint names")
    return np.array([names.index(n) for n in model_joint_names])


class JointOrder:
    """Conversions between the RobotModel joint order (World, JSON) and the kinematics' order
    for a class with a ``perm`` (:func:`joint_permutation`)."""

    perm: np.ndarray

    def to_kin(self, q_model: np.ndarray) -> np.ndarray:
        q = np.empty(len(q_model))
        q[self.perm] = q_model
        return q

    def to_model(self, q_kin: np.ndarray) -> np.ndarray:
        return np.asarray(q_kin)[self.perm]


@lru_cache(maxsize=4)
def _pinocchio_model(urdf: str):
    import pinocchio as pin

    return pin.buildModelFromUrdf(urdf)


class Kinematics:
    """Pinocchio model of the robot URDF (shared, read-only) and this instance's own data:
    contact-frame poses and Jacobians."""

    def __init__(self, urdf: Path | str):
        import pinocchio as pin

        self._pin = pin
        self.urdf = str(urdf)
        self.model = _pinocchio_model(self.urdf)
        self.data = self.model.createData()
        m = self.model
        self.joint_names: tuple[str, ...] = tuple(m.names[1:])
        self.lower = np.asarray(m.lowerPositionLimit, float).copy()
        self.upper = np.asarray(m.upperPositionLimit, float).copy()
        idx = {n: m.joints[m.getJointId(n)].idx_q for n in self.joint_names}
        self.index = idx
        self.side_dofs = {
            s: np.array([idx[n] for n in arm_joint_names(s)] + [idx[n] for f in FINGERS for n in finger_joint_names(s, f)])
            for s in SIDES
        }
        self.arm_dofs = {s: np.array([idx[n] for n in arm_joint_names(s)]) for s in SIDES}
        self.ring_dofs = {s: np.array([idx[n] for n in finger_joint_names(s, "ring")]) for s in SIDES}
        self.finger_dofs = {
            (s, f): np.array([idx[n] for n in finger_joint_names(s, f)]) for s in SIDES for f in FINGERS
        }
        self.frames = {(s, f): m.getFrameId(contact_frame(s, f)) for s in SIDES for f in FINGERS}
        for key, fid in self.frames.items():
            if fid >= m.nframes:
                raise ValueError(f"{self.urdf}: no frame {contact_frame(*key)}")
        self.palm_frames = {s: m.getFrameId(f"{s}_palm_link") for s in SIDES}
        self.wrist_frames = {s: m.getFrameId(f"{s}_wrist_3_link") for s in SIDES}

    @property
    def nq(self) -> int:
        return self.model.nq

    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def update(self, q: np.ndarray, jacobians: bool = False) -> None:
        pin = self._pin
        if jacobians:
            pin.computeJointJacobians(self.model, self.data, q)
        else:
            pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    def frame_pose(self, fid: int) -> tuple[np.ndarray, np.ndarray]:
        M = self.data.oMf[fid]
        return np.array(M.translation), np.array(M.rotation)

    def frame_jacobian(self, fid: int) -> np.ndarray:
        """(6, nq) [linear; angular] in the world frame at the frame origin (after update(q, True))."""
        return self._pin.getFrameJacobian(self.model, self.data, fid, self._pin.LOCAL_WORLD_ALIGNED)

    def contact_poses(self, q: np.ndarray) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
        self.update(q)
        return {k: self.frame_pose(fid) for k, fid in self.frames.items()}

    def pose_of(self, q: np.ndarray, frame_name: str) -> np.ndarray:
        """4x4 world pose of any frame of the model at q."""
        self.update(q)
        p, R = self.frame_pose(self.model.getFrameId(frame_name))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        return T


def load_kinematics(urdf: str | None = None) -> Kinematics:
    """A new :class:`Kinematics` of ``urdf`` (default: the robot's), with data of its own."""
    from .urdf import ROBOT_URDF

    return Kinematics(urdf or ROBOT_URDF)


@dataclass(frozen=True)
class RobotJoints(JointOrder):
    """The robot model's joint order (World, JSON) against the kinematics', and the model
    indices of each arm's joints and of each used finger's (base to tip)."""

    model: RobotModel
    kin: Kinematics
    perm: np.ndarray  # model joint i is kinematics index perm[i]
    arm: dict  # side -> (6,) model indices
    finger: dict  # (side, finger) -> (4,) model indices

    @classmethod
    def create(cls, model: RobotModel, kin: Kinematics) -> "RobotJoints":
        return cls(
            model, kin, joint_permutation(kin, model.joint_names),
            {s: model.indices(model.arm_joints[s]) for s in SIDES},
            {(s, f): model.indices(model.finger_joints[s][f]) for s in SIDES for f in FINGERS},
        )


@dataclass(frozen=True)
class SideTargets:
    """One hand's three contacts: rows thumb, index, middle."""

    side: str
    points: np.ndarray  # (3, 3)
    normals: np.ndarray  # (3, 3) outward surface normals (the pads press against them)
