"""Reachable IK targets made by forward kinematics (for ``toolkit bench ik`` and the tests).

A target is one hand's three contact points with the surface normals their pads would
press on, taken from a configuration whose palm lies near the object's workspace
point: so a solution is known to exist.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..linalg import pose
from .description import FINGERS
from .kinematics import Kinematics, SideTargets
from .ur5 import arm_for_wrist_pose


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
    palm_to_w3 = np.linalg.inv(pose(*kin.frame_pose(palm))) @ pose(*kin.frame_pose(w3))
    for _ in range(max_tries):
        pos = np.asarray(centre, float) + rng.normal(scale=spread_m, size=3)
        R = Rotation.random(random_state=int(rng.integers(2**31 - 1))).as_matrix()
        qa = arm_for_wrist_pose(kin, side, pose(pos, R) @ palm_to_w3, home[kin.arm_dofs[side]])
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
