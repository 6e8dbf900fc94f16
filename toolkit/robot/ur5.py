"""The UR5 arm's closed-form inverse kinematics (``ur-analytic-ik``) in the robot's frames.

``ur-analytic-ik`` works in the standard Denavit-Hartenberg base and flange frames;
:func:`ur_frames` fits the two fixed transforms that map them onto a side's base and
``wrist_3_link`` in the robot model, and :func:`arm_for_wrist_pose` gives the solution within
the joint limits nearest a reference.  Angles are radians; poses (4, 4) world frame.
"""

from __future__ import annotations

import numpy as np

from ..linalg import pose
from .kinematics import Kinematics

_TURNS = 2 * np.pi * np.arange(-2, 3)
_UR_FRAMES: dict = {}  # (urdf, side[, "inverse"]) -> (X, Y): fitted once per process


def wrap_into(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
    """q + 2 pi k per joint, inside [lo, hi] and nearest ``ref``; None if a joint cannot fit."""
    out = wrap_all(np.asarray(q, float)[None], lo, hi, ref)
    return out[0] if len(out) else None


def wrap_all(Q: np.ndarray, lo: np.ndarray, hi: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """:func:`wrap_into` for each row of ``Q`` (n, d) at once; the rows that fit, in order."""
    C = Q[:, :, None] + _TURNS  # (n, d, 5)
    inside = (C >= lo[:, None] - 1e-9) & (C <= hi[:, None] + 1e-9)
    cost = np.where(inside, np.abs(C - ref[:, None]), np.inf)
    fits = inside.any(axis=2).all(axis=1)
    return (Q + _TURNS[cost.argmin(axis=2)])[fits]  # (the same sums as C's entries)


def ur_frames(kin: Kinematics, side: str, inverse: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """X, Y with T_world_wrist3(q) = X @ FK_ur5_dh(q_arm) @ Y (fitted once from the model at q = 0
    and checked at q = 0.3 per joint); with ``inverse``, their inverses (kept too)."""
    if inverse:
        key = (kin.urdf, side, "inverse")
        if key not in _UR_FRAMES:
            _UR_FRAMES[key] = tuple(np.linalg.inv(T) for T in ur_frames(kin, side))
        return _UR_FRAMES[key]
    key = (kin.urdf, side)
    if key not in _UR_FRAMES:
        import ur_analytic_ik
        from scipy.spatial.transform import Rotation

        # ur_description: tool0 = wrist_3_link * (xyz 0 0.0823 0, rpy -pi/2 0 0); DH base = base_link * Rz(pi)
        Y = np.linalg.inv(pose(np.array([0.0, 0.0823, 0.0]), Rotation.from_euler("xyz", (-np.pi / 2, 0, 0)).as_matrix()))
        q = np.zeros(kin.nq)
        A = kin.pose_of(q, f"{side}_wrist_3_link")
        B = ur_analytic_ik.ur5.forward_kinematics(*q[kin.arm_dofs[side]])
        X = A @ np.linalg.inv(Y) @ np.linalg.inv(B)
        q2 = q.copy()
        q2[kin.arm_dofs[side]] = 0.3
        err = np.abs(kin.pose_of(q2, f"{side}_wrist_3_link") - X @ ur_analytic_ik.ur5.forward_kinematics(*q2[kin.arm_dofs[side]]) @ Y).max()
        if err > 1e-6:
            raise RuntimeError(f"UR5 frames of {side} arm do not match the analytic model (error {err:.2e})")
        _UR_FRAMES[key] = (X, Y)
    return _UR_FRAMES[key]


def arm_for_wrist_pose(kin: Kinematics, side: str, T_w3: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
    """Analytic UR5 solution (within limits, nearest ``ref``) for a wrist_3 pose, or None."""
    import ur_analytic_ik

    X, Y = ur_frames(kin, side)
    arm = kin.arm_dofs[side]
    best = None
    for qa in ur_analytic_ik.ur5.inverse_kinematics(np.linalg.inv(X) @ T_w3 @ np.linalg.inv(Y)):
        qa = wrap_into(qa, kin.lower[arm], kin.upper[arm], ref)
        if qa is not None and (best is None or np.abs(qa - ref).sum() < np.abs(best - ref).sum()):
            best = qa
    return best
