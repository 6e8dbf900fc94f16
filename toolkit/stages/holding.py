"""The holding screen between IK and planning: can the six fingertips at the IK solution carry
the object and resist a push?

The holding margin (:func:`~toolkit.robot.grip.holding_margin`, linear programs over the
friction cones and the finger Jacobians) is, per world axis direction, the largest force at
the centre of mass, in object weights, that the fingertips resist on top of the weight with
the controller's finger torque.  The solution passes when it carries the metric's
``gravity_threshold`` weights and resists its ``disturbance_threshold`` along every axis
(:func:`~toolkit.contacts.metric.holding_requirement`).  What happens to a refused solution
(never executed, or kept for later) is the query's decision (:func:`toolkit.query.run_query`).

Before IK, :meth:`HoldingScreen.bound` asks the same of the force-closure pair alone
(:func:`~toolkit.robot.grip.contact_holding_bound`): no hand configuration is known yet, so each
fingertip may press up to the finger torque over a lever (``search.contact_screen_levers_m``:
the index and middle fingers', the thumbs').  A pair that fails even then is not worth an IK
call.
"""

from __future__ import annotations

import numpy as np

from ..failures import Failure
from .outcome import Candidate, HoldOutcome
from .session import Session


class HoldingScreen:
    """``requirement``: a :class:`~toolkit.contacts.metric.HoldingRequirement`; ``limit_nm``: the
    controller's finger torque (used when the requirement names none); ``mu``: the friction
    the query assumes."""

    name = "holding"

    def __init__(self, requirement, limit_nm: float, mu: float):
        self.req = requirement
        self.limit_nm = float(requirement.torque_limit_nm or limit_nm)
        self.mu = float(mu)

    def __repr__(self) -> str:
        r = self.req
        return (f"HoldingScreen(gravity >= {r.gravity_threshold:g}, disturbance >= {r.disturbance_threshold:g}, "
                f"limit_nm={self.limit_nm:g}, mu={self.mu:g})")

    def margin(self, q, session: Session):
        return session.holding_margin(q, self.mu, self.limit_nm, self.req.min_normal_n)

    def bound(self, grasp, session: Session, levers_m: tuple[float, float]) -> HoldOutcome:
        """The holding margin of ``grasp``'s contacts with each normal force at most the finger
        torque over ``levers_m`` (index and middle, thumb), the object's face normals at the
        contacts: refused when even that fails the thresholds."""
        from ..robot.description import FINGERS
        from ..robot.grip import contact_holding_bound, inward_normals, mesh_com

        mesh, r = session.world.object_mesh, self.req
        inward = inward_normals(mesh, grasp.points, -np.asarray(grasp.normals))
        levers = np.array([levers_m[1] if f == "thumb" else levers_m[0] for f in FINGERS] * 2)
        h = contact_holding_bound(grasp.points, inward, mesh_com(mesh), session.obj.mass_kg, self.mu,
                                  self.limit_nm / levers, r.min_normal_n, self.limit_nm,
                                  need=(r.gravity_threshold, r.disturbance_threshold))
        if h.passes(r.gravity_threshold, r.disturbance_threshold):
            return HoldOutcome(margin=h)
        return HoldOutcome(failure=Failure.CANNOT_CARRY, margin=h, reason=(
            f"even with every fingertip pressing up to {self.limit_nm / levers.max():.0f}-"
            f"{self.limit_nm / levers.min():.0f} N the contacts resist {h.margin:.2f} weights along "
            f"{h.worst_direction} on top of the weight (need {r.disturbance_threshold:g}, gravity "
            f"{r.gravity_threshold:g})"))

    def run(self, candidate: Candidate, session: Session) -> HoldOutcome:
        h = self.margin(candidate.ik.q, session)
        r = self.req
        if h.passes(r.gravity_threshold, r.disturbance_threshold):
            return HoldOutcome(margin=h)
        m = session.obj.mass_kg
        if h.gravity < r.gravity_threshold:
            why = (f"the fingertips carry {h.gravity:.2f} of the {m:g} kg object's weight with {self.limit_nm:g} N m "
                   f"per finger joint (need {r.gravity_threshold:g})")
        else:
            why = (f"the fingertips resist {h.margin:.2f} weights along {h.worst_direction} on top of the weight "
                   f"(need {r.disturbance_threshold:g})")
        return HoldOutcome(failure=Failure.CANNOT_CARRY, margin=h, reason=why)
