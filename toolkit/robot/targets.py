"""Reachable IK targets made by forward kinematics (for ``toolkit bench ik`` and the tests).

A target is one hand's three contact points with the surface normals their pads would
press on, taken from a configuration whose palm lies near the object's workspace
point: so a solution is known to exist.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .description import FINGERS
from .ik import _pose, _ur_frames, _wrap_into
from .kinematics import Kinematics, SideTargets


def arm_for_wrist_pose(kin: Kinematics, side: str, T_w3: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
    """Analytic UR5 solution (within limits, nearest ``ref``) for a wrist_3 pose, or None."""
    import ur_analytic_ik

    X, Y = _ur_frames(kin, side)
    arm = kin.arm_dofs[side]
    best = None
    for qa in ur_analytic_ik.ur5.inverse_kinematics(np.linalg.inv(X) @ T_w3 @ np.linalg.inv(Y)):
        qa = _wrap_into(qa, kin.lower[arm], kin.upper[arm], ref)
        if qa is not None and (best is None or np.abs(qa - ref).sum() < np.abs(best - ref).sum()):
            best = qa
    return best


def random_side_target(
    kin: Kinematics,
    side: str,
    home: np.ndarray,
    rng: np.random.Generator,
    centre: np.ndarray,
    spread_m: float = 0.06,
    valid=None,
    max_tries: int = 200,
) -> tuple[SideTargets, np.ndarray]:
    """A random configuration of one side with the palm within ``spread_m`` (std) of
    ``centre`` (any orientation), fingers at random inside their middle range, and the
    contacts it reaches.  ``valid(q) -> bool`` (e.g. collision-free) filters configurations."""
    palm, w3 = kin.palm_frames[side], kin.wrist_frames[side]
    kin.update(home)
    palm_to_w3 = np.linalg.inv(_pose(*kin.frame_pose(palm))) @ _pose(*kin.frame_pose(w3))
    for _ in range(max_tries):
        pos = np.asarray(centre, float) + rng.normal(scale=spread_m, size=3)
        R = Rotation.random(random_state=int(rng.integers(2**31 - 1))).as_matrix()
        qa = arm_for_wrist_pose(kin, side, _pose(pos, R) @ palm_to_w3, home[kin.arm_dofs[side]])
        if qa is None:
            continue
        q = home.copy()
        q[kin.arm_dofs[side]] = qa
        for f in FINGERS:
            d = kin.finger_dofs[(side, f)]
            lo, hi = kin.lower[d], kin.upper[d]
            q[d] = lo + rng.uniform(0.15, 0.65, size=len(d)) * (hi - lo)
        if valid is not None and not valid(q):
            continue
        poses = kin.contact_poses(q)
        pts = np.array([poses[(side, f)][0] for f in FINGERS])
        nrm = np.array([-poses[(side, f)][1][:, 2] for f in FINGERS])  # the pad presses on -z
        return SideTargets(side, pts, nrm), q
    raise RuntimeError(f"no reachable {side} configuration near {centre} in {max_tries} tries")
