"""The holding screen between IK and planning: can the six fingertips at the IK solution carry
the object's weight inside their friction cones with the controller's finger torque?

A linear program over the finger Jacobians (:func:`~toolkit.robot.grip.holding_torque`) gives
the least torque of the most loaded finger joint; above the controller's limit the grasp drops
whatever the controller does.  What happens to a refused solution (skipped, kept for later) is
the query's decision (:func:`toolkit.query.run_query`).
"""

from __future__ import annotations

from ..failures import Failure
from .outcome import Candidate, HoldOutcome
from .session import Session


class HoldingScreen:
    """``limit_nm``: the most torque of a finger joint; ``mu``: the friction the query assumes."""

    name = "holding"

    def __init__(self, limit_nm: float, mu: float):
        self.limit_nm = float(limit_nm)
        self.mu = float(mu)

    def __repr__(self) -> str:
        return f"HoldingScreen(limit_nm={self.limit_nm:g}, mu={self.mu:g})"

    def run(self, candidate: Candidate, session: Session) -> HoldOutcome:
        tau = session.holding_torque(candidate.ik.q, self.mu)
        if tau <= self.limit_nm:
            return HoldOutcome(torque_nm=tau, limit_nm=self.limit_nm)
        return HoldOutcome(
            failure=Failure.CANNOT_CARRY, torque_nm=tau, limit_nm=self.limit_nm,
            reason=f"the fingertips cannot carry {session.obj.mass_kg:g} kg with {self.limit_nm:g} N m per finger joint "
            f"(they need {tau:.2f} N m)",
        )
