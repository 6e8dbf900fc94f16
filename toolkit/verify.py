"""A reviewer's check of a reported grasp against the object's true mesh.

For a query on a cloud (a scan, or a cloud file) the toolkit only ever saw points; the true
surface is known only where the cloud was made from a mesh.  :func:`verify_grasp` holds the
result's JSON against that mesh, with nothing of the query's own machinery:

* each contact within ``TRUE_CONTACT_TOL_M`` of the true surface, its normal within
  ``TRUE_NORMAL_TOL_DEG`` of the true face's (:mod:`toolkit.tolerances`);
* with stage ik, the fingertip links' origins by PyBullet's own forward kinematics within the
  IK tolerance of their contacts;
* with stage plan, every configuration of the path (densified to 1 cm of link motion) clear of
  the true object and the table by PyBullet's ``getClosestPoints``, the fingertip links allowed
  to touch the object over the final approach (the last ``APPROACH_WAYPOINTS`` segments).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .tolerances import ALLOWED_DEPTH_M, FK_CHECK_TOL_M, TRUE_CONTACT_TOL_M, TRUE_NORMAL_TOL_DEG

#: the segments of a path at its end over which the fingertips may touch the object
APPROACH_WAYPOINTS = 3


@dataclass
class Verdict:
    contact_error_m: list[float] = field(default_factory=list)
    normal_error_deg: list[float] = field(default_factory=list)
    fk_error_m: float | None = None
    path_states: int = 0
    path_collisions: int = 0
    first_collision: str = ""

    @property
    def contacts_ok(self) -> bool:
        return bool(self.contact_error_m) and max(self.contact_error_m) <= TRUE_CONTACT_TOL_M

    @property
    def normals_ok(self) -> bool:
        return bool(self.normal_error_deg) and max(self.normal_error_deg) <= TRUE_NORMAL_TOL_DEG

    @property
    def ok(self) -> bool:
        return (self.contacts_ok and self.normals_ok and (self.fk_error_m is None or self.fk_error_m <= FK_CHECK_TOL_M)
                and self.path_collisions == 0)

    def why(self) -> str:
        out = []
        if not self.contacts_ok:
            out.append(f"a contact {max(self.contact_error_m, default=float('nan')) * 1e3:.1f} mm off the true surface")
        if not self.normals_ok:
            out.append(f"a normal {max(self.normal_error_deg, default=float('nan')):.0f} deg off the true face")
        if self.fk_error_m is not None and self.fk_error_m > FK_CHECK_TOL_M:
            out.append(f"a fingertip {self.fk_error_m * 1e3:.1f} mm from its contact by FK")
        if self.path_collisions:
            out.append(f"{self.path_collisions} of {self.path_states} path states collide ({self.first_collision})")
        return "; ".join(out)


def verify_grasp(doc: dict, true_mesh) -> Verdict:
    """Check the result ``doc`` (``toolkit.grasp/1`` JSON) against ``true_mesh`` (world frame)."""
    v = Verdict()
    g = doc.get("grasp")
    if g is None:
        return v
    pts = np.array([c["point"] for c in g["contacts"]], dtype=float)
    nrm = np.array([c["normal"] for c in g["contacts"]], dtype=float)
    closest, dist, tri = true_mesh.nearest.on_surface(pts)
    v.contact_error_m = [float(d) for d in dist]
    cos = np.clip(np.sum(nrm * true_mesh.face_normals[tri], axis=1), -1.0, 1.0)
    v.normal_error_deg = [float(a) for a in np.degrees(np.arccos(cos))]
    ik, plan = doc.get("ik"), doc.get("plan")
    if (ik is None or not ik.get("success")) and (plan is None or not plan.get("success")):
        return v
    from .robot.world import World

    with World() as w:
        w.load_object(true_mesh, interior=False)
        names = list(w.model.joint_names)
        if ik is not None and ik.get("success"):
            q = _ordered(ik["q"], ik["joint_names"], names)
            w.set_q(q)
            errs = []
            for i, (key, link) in enumerate(ik["fingertip_links"].items()):
                side, finger = key.split("_")
                k = next(j for j, c in enumerate(g["contacts"]) if c["hand"] == side and c["finger"] == finger)
                errs.append(float(np.linalg.norm(np.asarray(w.link_pose(link)[0]) - pts[k])))
            v.fk_error_m = max(errs)
        if plan is not None and plan.get("success"):
            wp = np.array([_ordered(q, plan["joint_names"], names) for q in plan["waypoints"]])
            _check_path(w, wp, v)
    return v


def _ordered(q, joint_names, names) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if list(joint_names) == names:
        return q
    return np.array([q[list(joint_names).index(n)] for n in names])


def _check_path(w, wp: np.ndarray, v: Verdict) -> None:
    import pybullet as p

    from .planning.path import densify
    from .robot.kinematics import RobotJoints, load_kinematics
    from .robot.motion import GraspMotion
    from .strategies import PLANNER

    gm = GraspMotion(w, RobotJoints.create(w.model, load_kinematics()), PLANNER.build("rrt_connect"))
    dense = densify(wp, gm.displacement, 0.01)
    k = {"physicsClientId": w.client}
    touch = {w.link_index(n) for n in w.touch_links}
    reach = np.linalg.norm(wp[-min(APPROACH_WAYPOINTS, len(wp))] - wp[-1]) + 1e-9
    v.path_states = len(dense)
    for i, q in enumerate(dense):
        w.set_q(q)
        near_end = np.linalg.norm(q - wp[-1]) <= reach
        for body in (w.object_id, w.support_id):
            if body is None:
                continue
            for c in p.getClosestPoints(w.robot, body, 0.0, **k):
                touching = body == w.object_id and near_end and c[3] in touch and c[8] > -ALLOWED_DEPTH_M
                if c[8] < -1e-4 and not touching:
                    v.path_collisions += 1
                    if not v.first_collision:
                        what = "object" if body == w.object_id else "table"
                        v.first_collision = f"state {i}: link {c[3]} into the {what} by {-c[8] * 1e3:.1f} mm"
                    break
